"""The Foxglove bridge speaks the Foxglove WebSocket protocol: a plain socket client (what the Foxglove app
does first) sees every bus key advertised with its schema, the maze and agent scene topics, and gets a
subscribed topic's payloads unchanged."""

import base64
import json
import os
import socket
import struct
import time

import pytest

from rig import messages
from rig.messages import AgentStatus, AgentStep, FaceExpression
from rig.recording.foxglove_bridge import FoxgloveBridge
from tests.conftest import free_port

PROTOCOLS = "foxglove.sdk.v1, foxglove.websocket.v1"


class WebSocketClient:
    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=10)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall(
            (
                f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                f"Sec-WebSocket-Protocol: {PROTOCOLS}\r\n\r\n"
            ).encode()
        )
        head = b""
        while b"\r\n\r\n" not in head:
            head += self.sock.recv(1)
        assert head.startswith(b"HTTP/1.1 101"), head

    def _read(self, n: int) -> bytes:
        data = b""
        while len(data) < n:
            chunk = self.sock.recv(n - len(data))
            assert chunk, "the server closed the connection"
            data += chunk
        return data

    def frame(self) -> tuple[int, bytes]:
        first, second = self._read(2)
        length = second & 0x7F
        if length == 126:
            length = struct.unpack(">H", self._read(2))[0]
        elif length == 127:
            length = struct.unpack(">Q", self._read(8))[0]
        return first & 0x0F, self._read(length)

    def send_json(self, value: dict) -> None:
        payload = json.dumps(value).encode()
        mask = os.urandom(4)
        header = bytes([0x81]) + (
            bytes([0x80 | len(payload)])
            if len(payload) < 126
            else bytes([0x80 | 126]) + struct.pack(">H", len(payload))
        )
        self.sock.sendall(header + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload)))

    def close(self) -> None:
        self.sock.close()


def status() -> bytes:
    return messages.encode(AgentStatus(session="s", setting="a", run=0, trial=1, state="running", paced=False))


def step(i: int) -> bytes:
    return messages.encode(
        AgentStep(
            session="s",
            setting="a",
            run=0,
            trial=1,
            step=i,
            x=1.5 + i,
            y=2.5,
            heading=3,
            cell=(1, 2),
            action=0,
            env_reward=0.0,
            social_reward=0.0,
            value=0.0,
            next_value=0.0,
            td_error=0.0,
            preferences=[0.2] * 5,
            in_social_cell=False,
            paced=False,
        )
    )


def test_bus_keys_and_scene_topics_reach_a_foxglove_client(tmp_path):
    bridge = FoxgloveBridge(port=free_port(), pose_hz=1000)
    client = None
    try:
        now = time.time_ns()
        bridge.log("agent/status", status(), now)
        bridge.log("agent/step", step(0), now)
        face = messages.encode(
            FaceExpression(
                frame=1,
                capture_time=1.0,
                latency_ms=3.0,
                face_found=True,
                intensities={"neutral": 0.1, "happy": 0.8, "fear": 0.1},
                dominant="happy",
            )
        )
        bridge.log("face/expression", face, now)
        bridge.log("camera/preview", b"\xff\xd8jpeg", now)
        client = WebSocketClient(bridge.port)
        channels = {}
        deadline = time.monotonic() + 20
        wanted = {"/agent/status", "/agent/step", "/face/expression", "/camera/preview", "/scene/maze", "/scene/agent"}
        while not wanted <= set(channels):
            assert time.monotonic() < deadline, f"advertised so far: {sorted(channels)}"
            opcode, data = client.frame()
            if opcode == 1:
                message = json.loads(data)
                if message.get("op") == "advertise":
                    channels.update({c["topic"]: c for c in message["channels"]})
        assert channels["/agent/step"]["schemaName"] == "agent.step/1"
        assert channels["/agent/step"]["encoding"] == "json"
        assert json.loads(channels["/agent/step"]["schema"])["properties"]["x"]["type"] == "number"
        assert channels["/camera/preview"]["schemaName"] == "foxglove.CompressedImage"
        assert channels["/scene/maze"]["schemaName"] == "foxglove.SceneUpdate"

        client.send_json({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": channels["/agent/step"]["id"]}]})
        sent = step(1)
        deadline = time.monotonic() + 20
        while True:  # the subscription takes effect a moment after the request: keep sending until one arrives
            assert time.monotonic() < deadline, "no message data for the subscription"
            bridge.log("agent/step", sent, time.time_ns())
            client.sock.settimeout(0.2)
            try:
                opcode, data = client.frame()
            except TimeoutError:
                continue
            if opcode == 2 and data[0] == 1:
                (subscription,) = struct.unpack("<I", data[1:5])
                assert subscription == 7 and data[13:] == sent
                break
    finally:
        if client is not None:
            client.close()
        bridge.close()


def test_a_busy_port_is_a_clear_error():
    from rig.recording.foxglove_bridge import FoxgloveError

    first = FoxgloveBridge(port=free_port())
    try:
        with pytest.raises(FoxgloveError, match="recorder.foxglove_port"):
            FoxgloveBridge(port=first.port)
    finally:
        first.close()


def handshake(port: int, offered: str) -> bytes:
    """The status line the bridge answers a WebSocket upgrade offering `offered` with."""
    with socket.create_connection(("127.0.0.1", port), timeout=10) as sock:
        key = base64.b64encode(os.urandom(16)).decode()
        sock.sendall(
            (
                f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                f"Sec-WebSocket-Protocol: {offered}\r\n\r\n"
            ).encode()
        )
        head = b""
        while b"\r\n" not in head and (byte := sock.recv(1)):
            head += byte
        return head.strip()


def test_the_bridge_speaks_the_subprotocols_docs_name():
    # docs/recording.md: foxglove-sdk 0.30 speaks foxglove.sdk.v1 (and .v1.1) and has no option to also
    # accept the older foxglove.websocket.v1; a client offering only that gets HTTP 400
    bridge = FoxgloveBridge(port=free_port(), pose_hz=10)
    try:
        answers = {
            offered: handshake(bridge.port, offered).split()[1]
            for offered in (
                "foxglove.sdk.v1",
                "foxglove.sdk.v1.1",
                "foxglove.websocket.v1",
                "foxglove.websocket.v1, foxglove.sdk.v1",
            )
        }
    finally:
        bridge.close()
    assert answers == {
        "foxglove.sdk.v1": b"101",
        "foxglove.sdk.v1.1": b"101",
        "foxglove.websocket.v1": b"400",
        "foxglove.websocket.v1, foxglove.sdk.v1": b"101",
    }

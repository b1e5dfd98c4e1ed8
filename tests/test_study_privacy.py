"""Without consent to keep face video (`rig.keep_face_video = false`) no camera frame is written to a
recording, fed to the Foxglove bridge, or sent to a remote link; with it, frames are (so the tests could fail).
Real Zenoh on loopback: the recorder in process on the test router, and the router with a remote endpoint."""

import base64
import queue
import threading
import time

import pytest

from processes.recorder import RecorderService
from processes.router import RouterService
from rig.bus import Bus
from rig.config import build_config
from rig.messages import AgentStatus, LogRecord
from rig.recording.reader import read_part
from rig.recording.writer import part_paths
from tests.conftest import free_port, wait_for

JPEG = b"\xff\xd8\xff\xe0 a participant's face \xff\xd9"


class BridgeTap:
    """Stands in for the Foxglove bridge: what the recorder would have served live."""

    def __init__(self) -> None:
        self.keys: list[str] = []

    def log(self, key: str, payload: bytes, log_ns: int) -> None:
        self.keys.append(key)

    def close(self) -> None:
        pass


@pytest.mark.parametrize("keep", [False, True])
def test_the_recorder_writes_and_bridges_no_preview_without_video_consent(bus_factory, tmp_path, keep):
    (tmp_path / "s1").mkdir()
    (tmp_path / "s1" / "session.json").write_text("{}")
    cfg = build_config(
        {
            "rig": {"session_dir": str(tmp_path), "keep_face_video": keep},
            "recorder": {"chunk_seconds": 0.1, "preview_hz": 30.0, "compression": "none"},
        }
    )
    bridge = BridgeTap()
    service = RecorderService(cfg, bus_factory("recorder"), bridge=bridge)
    stop = threading.Event()
    thread = threading.Thread(target=service.run, args=(stop,), daemon=True)
    thread.start()
    camera = bus_factory("camera")
    camera.publish("agent/status", AgentStatus(session="s1", setting="a", run=0, trial=1, state="running", paced=False))
    wait_for(lambda: service.writer is not None, what="the recorder to open s1")
    for _ in range(5):
        camera.publish_image("camera/preview", JPEG)
        time.sleep(0.05)  # the recorder keeps at most recorder.preview_hz frames a second
    camera.publish("log/camera", LogRecord(process="camera", level="INFO", message="after the frames"))
    wait_for(lambda: "log/camera" in bridge.keys, what="the log line after the frames")
    stop.set()
    thread.join(timeout=10)
    service.close()
    (part,) = part_paths(tmp_path / "s1")
    recorded = [m.key for m in read_part(part)]
    assert "log/camera" in recorded
    assert ("camera/preview" in recorded) is keep
    assert ("camera/preview" in bridge.keys) is keep
    assert (base64.b64encode(JPEG) in part.read_bytes()) is keep  # not even as bytes (stored as base64 JSON)


@pytest.fixture
def remote_rig(tmp_path):
    """A router with a loopback listener and a 'remote' one (also on loopback here), usrpwd required."""
    opened: list = []

    def start(keep: bool):
        credentials = tmp_path / "users.txt"
        credentials.write_text("rig:local-secret\nanalyst:read-secret\n")
        local, remote = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
        cfg = build_config(
            {
                "rig": {
                    "rig_id": "priv",
                    "connect": local,
                    "user": "rig",
                    "credentials_file": str(credentials),
                    "keep_face_video": keep,
                },
                "router": {"listen": local, "remote_listen": remote, "credentials_file": str(credentials)},
            }
        )
        router = RouterService(cfg)
        router.start()
        opened.append(router)

        def connect(endpoint, process, user, password):
            bus = Bus.connect(endpoint, process=process, rig_id="priv", user=user, password=password, log_to_bus=False)
            opened.append(bus)
            return bus

        return (
            connect(local, "camera", "rig", "local-secret"),
            connect(local, "dashboard", "rig", "local-secret"),
            connect(remote, "analysis", "analyst", "read-secret"),
        )

    yield start
    for thing in reversed(opened):
        thing.close()


@pytest.mark.parametrize("keep", [False, True])
def test_no_camera_frame_reaches_a_remote_link_without_video_consent(remote_rig, keep):
    camera, dashboard, analyst = remote_rig(keep)
    remote: queue.Queue = queue.Queue()
    local: queue.Queue = queue.Queue()
    analyst.subscribe_raw("**", lambda key, payload: remote.put((key, payload)))
    dashboard.subscribe_raw("camera/preview", lambda key, payload: local.put(key))
    got: list[tuple[str, bytes]] = []
    deadline = time.monotonic() + 30
    # publish until the remote analyst has the log line three times: by then frames sent before it were routed
    while sum(k == "log/camera" for k, _ in got) < 3 and time.monotonic() < deadline:
        camera.publish_image("camera/preview", JPEG)
        camera.publish("log/camera", LogRecord(process="camera", level="INFO", message="tick"))
        time.sleep(0.1)
        while not remote.empty():
            got.append(remote.get())
    assert sum(k == "log/camera" for k, _ in got) >= 3, "the remote link carried nothing at all"
    assert not local.empty()  # the experimenter's own dashboard on this machine still sees the face
    assert any(k == "camera/preview" for k, _ in got) is keep
    assert any(JPEG in p for _, p in got) is keep

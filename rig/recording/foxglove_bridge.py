"""A live view of the bus for the Foxglove app: foxglove-sdk's WebSocket server, on loopback only.

Every bus key becomes a Foxglove topic, the key with a leading slash, with its JSON schema, so the Plot,
Raw Messages, State Transitions and Table panels work on it directly (`/agent/trial.steps`,
`/face/expression.intensities.happy`, `/head/state.measured.<joint>`); `/camera/preview` is a
`foxglove.CompressedImage` for the Image panel. Two derived topics feed the 3D panel: `/scene/maze` (the
walls, food and social cell of the agent's maze, sent with each `agent/status`) and `/scene/agent` (an
arrow at the agent's pose, at most
`pose_hz` a second). Frame `maze`: x east, y north, one unit per world unit. See docs/recording.md.
"""

from __future__ import annotations

import json
import logging
import math

import foxglove
from foxglove.channels import CompressedImageChannel, SceneUpdateChannel
from foxglove.messages import (
    ArrowPrimitive,
    Color,
    CompressedImage,
    CubePrimitive,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    Timestamp,
    Vector3,
)

from rig.recording.channels import channel_spec, is_image, topic_of
from rig.world.maze import CELL_SIZE, FOOD, WALL, MazeError, load_maze

log = logging.getLogger(__name__)

FRAME = "maze"
COLORS = {
    "wall": Color(r=0.3, g=0.3, b=0.35, a=1.0),
    "food": Color(r=0.1, g=0.8, b=0.2, a=1.0),
    "social": Color(r=0.9, g=0.6, b=0.1, a=0.6),
    "agent": Color(r=0.2, g=0.5, b=1.0, a=1.0),
}


class FoxgloveError(RuntimeError):
    """The bridge's server could not start (port in use)."""


def _stamp(ns: int) -> Timestamp:
    sec, nsec = divmod(ns, 1_000_000_000)
    return Timestamp(sec=sec, nsec=nsec)


def _yaw(angle: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(angle / 2), w=math.cos(angle / 2))


def _cell_cube(i: int, j: int, color: Color, height: float) -> CubePrimitive:
    # world y grows downwards (rows); the scene's y grows upwards, so rows are mirrored
    centre = Vector3(x=(i + 0.5) * CELL_SIZE, y=-(j + 0.5) * CELL_SIZE, z=height / 2)
    return CubePrimitive(
        pose=Pose(position=centre, orientation=_yaw(0.0)), size=Vector3(x=CELL_SIZE, y=CELL_SIZE, z=height), color=color
    )


def maze_scene(name: str, log_ns: int) -> SceneUpdate:
    maze = load_maze(name)
    cubes = [
        _cell_cube(i, j, COLORS["wall"], CELL_SIZE)
        for j in range(maze.height)
        for i in range(maze.width)
        if maze.kind[j, i] == WALL
    ]
    cubes += [
        _cell_cube(i, j, COLORS["food"], CELL_SIZE * 0.1)
        for j in range(maze.height)
        for i in range(maze.width)
        if maze.kind[j, i] == FOOD
    ]
    cubes += [_cell_cube(i, j, COLORS["social"], CELL_SIZE * 0.1) for i, j in maze.social]
    return SceneUpdate(entities=[SceneEntity(timestamp=_stamp(log_ns), frame_id=FRAME, id="maze", cubes=cubes)])


def agent_scene(step: dict, log_ns: int) -> SceneUpdate:
    angle = step["heading"] * 2 * math.pi / 16  # heading 0 east, counter-clockwise
    pose = Pose(position=Vector3(x=float(step["x"]), y=-float(step["y"]), z=CELL_SIZE * 0.5), orientation=_yaw(angle))
    arrow = ArrowPrimitive(
        pose=pose,
        shaft_length=CELL_SIZE * 0.4,
        shaft_diameter=CELL_SIZE * 0.15,
        head_length=CELL_SIZE * 0.3,
        head_diameter=CELL_SIZE * 0.35,
        color=COLORS["agent"],
    )
    return SceneUpdate(entities=[SceneEntity(timestamp=_stamp(log_ns), frame_id=FRAME, id="agent", arrows=[arrow])])


class FoxgloveBridge:
    """Logs bus samples to Foxglove clients connected to ws://127.0.0.1:<port>."""

    def __init__(self, port: int = 8765, *, pose_hz: float = 30.0, host: str = "127.0.0.1") -> None:
        try:
            self.server = foxglove.start_server(name="earl", host=host, port=port)
        except Exception as e:  # the SDK raises its own RuntimeError kinds for a busy port
            raise FoxgloveError(f"recorder.foxglove_port {port}: cannot start the Foxglove bridge: {e}") from e
        self.port = self.server.port
        self._pose_interval_ns = int(1e9 / pose_hz)
        self._last_pose_ns = 0
        self._channels: dict[str, foxglove.Channel] = {}
        self._images: dict[str, CompressedImageChannel] = {}
        self._maze_channel = SceneUpdateChannel("/scene/maze")
        self._agent_channel = SceneUpdateChannel("/scene/agent")
        self._maze_name: str | None = None
        self._maze: SceneUpdate | None = None
        log.info("Foxglove bridge on ws://%s:%d", host, self.port)

    def log(self, key: str, payload: bytes, log_ns: int) -> None:
        """Forward one sample; anything wrong with it is logged by the bus, never raised here."""
        if is_image(key):
            channel = self._images.get(key) or self._images.setdefault(key, CompressedImageChannel(topic_of(key)))
            channel.log(
                CompressedImage(timestamp=_stamp(log_ns), frame_id="camera", data=payload, format="jpeg"),
                log_time=log_ns,
            )
            return
        channel = self._channels.get(key)
        if channel is None:
            spec = channel_spec(key)
            schema = (
                foxglove.Schema(name=spec.schema_name, encoding=spec.schema_encoding, data=spec.schema_data)
                if spec.schema_name
                else None
            )  # schemaless: raw bytes of a key the rig does not define
            channel = self._channels[key] = foxglove.Channel(
                topic_of(key), schema=schema, message_encoding=spec.message_encoding or "json"
            )
        channel.log(payload, log_time=log_ns)
        try:
            if key == "agent/status":
                self._send_maze(json.loads(payload).get("maze"), log_ns)
            elif key == "agent/step" and log_ns - self._last_pose_ns >= self._pose_interval_ns:
                self._last_pose_ns = log_ns
                self._agent_channel.log(agent_scene(json.loads(payload), log_ns), log_time=log_ns)
        except (ValueError, KeyError, TypeError, AttributeError):
            pass  # a malformed status or step: the raw topic above still carries it

    def _send_maze(self, name: object, log_ns: int) -> None:
        if not isinstance(name, str):
            return
        if name != self._maze_name:
            self._maze_name = name
            try:
                self._maze = maze_scene(name, log_ns)
            except (MazeError, OSError) as e:
                log.warning("Foxglove bridge: cannot draw maze %r: %s", name, e)
                self._maze = None
        if self._maze is not None:  # resent with every status, so a client that joins late gets it
            self._maze_channel.log(self._maze, log_time=log_ns)

    def close(self) -> None:
        self.server.stop()

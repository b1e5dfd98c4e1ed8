"""The head process: the agent's emotion (emotion/state) or a manual override (cmd/head) -> a head pose,
sent to the head's firmware over a serial port; head/state reports it at a few Hz.

The port is `head.port`: "emulator" means /tmp/earl-<rig_id>-head, the pty of `earl-head-emulator`
(which `earl up` starts first); anything else is a serial device path. A port that is missing or
vanishes is retried every `head.reconnect_seconds`; the process never dies for it. On stop the head is
sent to neutral in a `finally`; if this process dies instead, the firmware's watchdog does it.
"""

from __future__ import annotations

import logging
import math
import sys
import threading
from dataclasses import replace

from firmware_protocol.emulator import default_link
from rig.bus import Bus, BusError
from rig.config import RigConfig
from rig.service import Context, ServiceDefinition, run_service
from rig.head.interface import Head, SerialHead
from rig.head.link import HeadLinkError, HeadRefused, HeadTimeout
from rig.head.pad import NEUTRAL_POSE, HeadPose, pad_to_pose
from rig.messages import EmotionState, HeadCommand, HeadState
from rig.ratelimit import RateLimitedLog, cut

log = logging.getLogger("earl.head")
notes = RateLimitedLog(log)  # lines a cmd/head can cause

# A request that got no reply after every try is usually noise; this many in a row means the head is
# gone (powered off, wrong port) and the link is reopened with a fresh handshake.
TIMEOUTS_BEFORE_RECONNECT = 3


def head_port(config: RigConfig) -> str:
    if config.head.port == "emulator":
        return str(default_link(config.rig.rig_id))  # /tmp/earl-<rig_id>-head
    return config.head.port


def make_head(config: RigConfig) -> SerialHead:
    h = config.head
    return SerialHead(
        head_port(config),
        h.baudrate,
        reply_timeout=h.reply_timeout_seconds,
        tries=h.tries,
        watchdog_s=h.watchdog_seconds,
        neutral_seconds=h.move_seconds,
    )


def pose_for_override(command: HeadCommand) -> HeadPose:
    """An override's PAD pose, with any direct joint targets laid over it."""
    pose = pad_to_pose(command.pleasure, command.arousal, command.dominance)
    if not command.joints:
        return pose
    joints = dict(pose.joints)
    for name, value in command.joints.items():
        # unknown joint names (logged in on_command) and non-finite values are ignored
        if name in joints and math.isfinite(value):
            joints[name] = min(1.0, max(-1.0, float(value)))
    return replace(pose, joints=joints)


class HeadService:
    """Owns the head. Bus callbacks only store the newest input; one loop thread talks to the head."""

    def __init__(self, config: RigConfig, bus: Bus, head: Head | None = None):
        self.config = config
        self.cfg = config.head
        self.bus = bus
        self.clock = bus.clock  # command pacing and state stamps (a test may own it)
        self.head: Head = head if head is not None else make_head(config)
        self.port = getattr(self.head, "port", head_port(config))
        self._lock = threading.Lock()
        self._emotion: EmotionState | None = None
        self._override: HeadPose | None = None
        self._wake = threading.Event()
        self.sent: HeadPose | None = None  # the pose the head last acknowledged
        self.commanded: HeadPose = NEUTRAL_POSE
        self.measured: dict[str, float] = {}
        self.measured_rgb: tuple[int, int, int] | None = None
        self.faults: list[str] = []
        self.link = "connecting"
        self.published = 0
        self._next_connect = 0.0
        self._next_state = 0.0
        self._next_command = 0.0
        self._failures = 0  # connection attempts that failed in a row
        self._timeouts = 0  # requests that got no reply, in a row
        self.timeouts_total = 0
        self.connects = 0

    # --- inputs (Zenoh threads) ---------------------------------------------------------------------

    def start(self) -> None:
        self.bus.subscribe("emotion/state", self.on_emotion)
        self.bus.subscribe("cmd/head", self.on_command)

    def on_emotion(self, message: EmotionState) -> None:
        with self._lock:
            self._emotion = message
        # one state per agent step (thousands a second unpaced): wake the loop only when a command may go
        # now; otherwise its next tick, at most 1 / command_hz away, takes the newest state
        if self.clock.monotonic() >= self._next_command:
            self._wake.set()

    def on_command(self, command: HeadCommand) -> None:
        unknown = set(command.joints) - set(NEUTRAL_POSE.joints)
        if unknown:
            notes.warning(
                "unknown joints",
                "cmd/head: unknown joint(s) %s ignored; joints are %s",
                cut(sorted(unknown)),
                sorted(NEUTRAL_POSE.joints),
            )
        with self._lock:
            self._override = pose_for_override(command) if command.action == "override" else None
        notes.info("override", "head %s", "override" if command.action == "override" else "override released")
        if command.action == "override":
            detail = f"holding P {command.pleasure:+.2f} A {command.arousal:+.2f} D {command.dominance:+.2f}"
        else:
            detail = "released: the emotion model drives the head again"
        if unknown:
            detail += f"; unknown joint(s) {', '.join(sorted(unknown))} ignored"
        self.bus.acknowledge("cmd/head", command.action, detail=detail)
        self._wake.set()

    def target(self) -> HeadPose:
        with self._lock:
            if self._override is not None:
                return self._override
            emotion = self._emotion
        if emotion is None or not self.config.emotion.as_expression:
            return NEUTRAL_POSE
        return pad_to_pose(emotion.pleasure, emotion.arousal, emotion.dominance)

    # --- the loop -----------------------------------------------------------------------------------

    def run(self, stop: threading.Event) -> None:
        try:
            while not stop.is_set():
                self.step(self.clock.monotonic())
                self.clock.wait(self._wake, 1.0 / self.cfg.command_hz)
                self._wake.clear()
        finally:
            self.shutdown()

    def step(self, now: float) -> None:
        if self.link == "up" and not self.head.connected:  # the reader thread saw the port vanish
            self._lose_link(now, HeadLinkError(f"{self.port} vanished"))
        if not self.head.connected:
            if now >= self._next_connect:
                self._connect(now)
            if not self.head.connected:
                if now >= self._next_state:
                    self._next_state = now + 1.0 / self.cfg.state_hz
                    self.publish_state()
                return
        try:
            self.commanded = self.target()
            if self.commanded != self.sent and now >= self._next_command:
                self._next_command = now + 1.0 / self.cfg.command_hz
                self._send(self.commanded)
            if now >= self._next_state:
                self._next_state = now + 1.0 / self.cfg.state_hz
                reading = self.head.read()
                self.measured, self.measured_rgb, self.faults = reading.joints, reading.rgb, reading.faults
                if "watchdog_neutral" in reading.faults and self.sent is not None:
                    # we were too slow once (a stall longer than the watchdog): the head went neutral
                    # on its own, so send the pose again instead of trusting `sent`
                    log.warning("the head's watchdog fired while connected; sending the pose again")
                    self.sent = None
                self.publish_state()
        except HeadRefused as e:
            # A refusal is a host-side bug (we clamp before sending); keep running, show it, do not resend.
            log.error("%s", e)
            self.sent = self.commanded
            self.faults = [*self.faults, f"refused: {e}"]
        except HeadTimeout as e:
            self._timeouts += 1
            self.timeouts_total += 1
            if self._timeouts < TIMEOUTS_BEFORE_RECONNECT:
                log.info("%s; trying again next cycle", e)  # `sent` is unchanged, so the pose goes again
                return
            self._lose_link(now, e)
        except HeadLinkError as e:
            self._lose_link(now, e)
        else:
            self._timeouts = 0

    def _lose_link(self, now: float, e: HeadLinkError) -> None:
        log.warning("head link lost: %s; retrying every %.1f s", e, self.cfg.reconnect_seconds)
        self._timeouts = 0
        self.head.close(neutral=False)
        self.link = "down"
        self.measured, self.measured_rgb = {}, None
        self._next_connect = now + self.cfg.reconnect_seconds
        self.publish_state()

    def _connect(self, now: float) -> None:
        try:
            firmware = self.head.connect()
        except HeadLinkError as e:
            self._failures += 1
            # the first failure is worth a warning; repeating it every second would bury other logs
            (log.warning if self._failures == 1 else log.debug)(
                "head not reachable: %s (retrying every %.1f s)", e, self.cfg.reconnect_seconds
            )
            self.link = "down"
            self._next_connect = now + self.cfg.reconnect_seconds
            return
        log.info("head connected on %s: %s", self.port, firmware)
        self._failures = 0
        self.connects += 1
        self.link = "up"
        self.sent = None  # the head may have moved (watchdog, reboot): send the pose again
        self._next_state = now

    def _send(self, pose: HeadPose) -> None:
        self.head.move(pose.joints, self.cfg.move_seconds)
        if self.sent is None or pose.rgb != self.sent.rgb:
            self.head.set_eyes(pose.rgb)
        self.sent = pose

    def state(self) -> HeadState:
        with self._lock:
            override = self._override is not None
        return HeadState(
            commanded=dict(self.commanded.joints),
            measured=dict(self.measured),
            eye_rgb=self.measured_rgb or self.commanded.rgb,
            link=self.link,
            firmware=self.head.firmware,
            faults=list(self.faults),
            override=override,
            time=self.clock.time(),
        )

    def publish_state(self) -> None:
        try:
            self.bus.publish("head/state", self.state())
            self.published += 1
        except BusError as e:
            log.warning("cannot publish head/state: %s", e)

    def shutdown(self) -> None:
        """Neutral, then release the port; safe to call when the head never connected."""
        self.commanded = NEUTRAL_POSE
        if self.head.connected:
            log.info("head to neutral")
        self.head.close(neutral=True)
        self.link = "down"
        self.measured, self.measured_rgb = {}, None
        if not self.bus.closed:
            self.publish_state()


class HeadRun:
    def __init__(self, ctx: Context) -> None:
        self.service = HeadService(ctx.cfg, ctx.bus)
        log.info("head process up; port %s", self.service.port)
        self.service.start()

    def run(self, stop: threading.Event) -> None:
        self.service.run(stop)  # brings the head to neutral on the way out

    def close(self) -> None:
        pass


SERVICE = ServiceDefinition(name="head", description=__doc__.split("\n\n")[0], build=HeadRun, stop_bound_s=5.0)


def main(argv: list[str] | None = None) -> int:
    return run_service(SERVICE, argv)


if __name__ == "__main__":
    sys.exit(main())

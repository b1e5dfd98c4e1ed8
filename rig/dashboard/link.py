"""The dashboard's side of the bus: subscriptions that feed `LiveState`, and the `cmd/**` it sends."""

from __future__ import annotations

import logging

from rig.bus import Bus
from rig.dashboard.state import LiveState
from rig.messages import (
    CalibrateCommand,
    CommandAck,
    ExperimentCommand,
    FeedbackCommand,
    HeadCommand,
    LogRecord,
    Message,
    now,
)

log = logging.getLogger(__name__)


class RigLink:
    """Subscribes a `LiveState` to every key the dashboard shows; sends commands."""

    def __init__(self, bus: Bus, state: LiveState) -> None:
        self.bus = bus
        self.state = state
        # history=True: a dashboard opened mid-run still gets the curve so far and the current status
        bus.subscribe("agent/trial", state.on_trial, history=True)
        bus.subscribe("agent/status", state.on_status, history=True)
        bus.subscribe("face/calibration", state.on_calibration, history=True)
        bus.subscribe("agent/step", state.on_step)
        bus.subscribe("face/expression", state.on_expression)
        bus.subscribe("agent/reaction", state.on_reaction)
        bus.subscribe("emotion/state", state.on_emotion)
        bus.subscribe("head/state", state.on_head)
        bus.subscribe("log/*", state.on_log, kind=LogRecord, history=True)  # earl up's log/up is cached
        bus.subscribe("ack/*", state.on_ack, kind=CommandAck)
        bus.subscribe_image("camera/preview", state.on_preview)
        bus.watch_alive(state.on_alive)

    def send(self, suffix: str, message: Message) -> bool:
        """Publish a command; False (and a log line) if the bus is gone, never an exception in the UI."""
        try:
            self.bus.publish(suffix, message)
        except Exception as e:  # BusError after close, zenoh's ZError on a broken session: the UI survives
            log.error("could not send %s: %s", suffix, e)
            return False
        return True

    def experiment(self, action: str, setting: str | None = None) -> bool:
        return self.send("cmd/experiment", ExperimentCommand(action=action, setting=setting))

    def calibrate(self, action: str, user: str | None) -> bool:
        return self.send("cmd/calibrate", CalibrateCommand(action=action, user=user))

    def feedback(self, expression: str) -> bool:
        return self.send("cmd/feedback", FeedbackCommand(expression=expression, time=now()))

    def head(self, action: str, pleasure: float = 0.0, arousal: float = 0.0, dominance: float = 0.0) -> bool:
        return self.send(
            "cmd/head", HeadCommand(action=action, pleasure=pleasure, arousal=arousal, dominance=dominance)
        )

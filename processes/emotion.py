"""earl-emotion: the artificial-emotion slot as a process.

Subscribes `agent/step`, feeds each transition to the configured model (`emotion.model`, parameters in
`[emotion.params]`) and publishes `emotion/state` (cached for late joiners such as a restarted head).
The model is reset whenever a new run begins (a change of session, setting or run number); across the
trials of one run it is not reset, so the joy of reaching the food fades on the head instead of
vanishing with the jump back to the start (the models themselves forget what the agent was receiving
when a trial ends). Provisional steps (a paced step sent before the learner trained on it) are skipped:
the complete one follows. Malformed steps never get here: the bus drops them. A model that raises or returns
values out of range is logged, reset or clamped, and the process carries on.
"""

from __future__ import annotations

import logging
import math
import sys
import threading

from rig.bus import Bus
from rig.config import ConfigError, RigConfig
from rig.service import Context, ServiceDefinition, run_service
from rig.emotion import Emotion, EmotionModel, Transition, create_model
from rig.messages import AgentStep
from rig.ratelimit import RateLimitedLog, cut

log = logging.getLogger("earl.emotion")

STATE_KEY = "emotion/state"
STEP_KEY = "agent/step"
PROBLEM_LOG_INTERVAL_S = 5.0


def _clamp(value: float, low: float, high: float) -> float:
    value = float(value)
    return 0.0 if not math.isfinite(value) else min(high, max(low, value))


def sanitized(emotion: Emotion) -> tuple[Emotion, bool]:
    """The emotion with PAD clamped into [-1, 1] and intensities into [0, 1]; and whether it had to be."""
    clean = Emotion(
        _clamp(emotion.pleasure, -1.0, 1.0),
        _clamp(emotion.arousal, -1.0, 1.0),
        _clamp(emotion.dominance, -1.0, 1.0),
        {str(k): _clamp(v, 0.0, 1.0) for k, v in emotion.intensities.items()},
    )
    changed = clean.pad != emotion.pad or any(clean.intensities[str(k)] != v for k, v in emotion.intensities.items())
    return clean, changed


class EmotionService:
    """One model, fed from `agent/step`, published on `emotion/state`."""

    def __init__(self, bus: Bus, model: EmotionModel, model_name: str, *, cache: int = 1) -> None:
        self.bus = bus
        self.cache = cache  # emotion/state samples kept for late joiners and a recorder's refill
        self.model = model
        self.model_name = model_name
        self.steps = 0  # transitions appraised
        self.failures = 0  # transitions the model raised on
        self._run: tuple[str, str, int] | None = None
        self._lock = threading.Lock()  # the model is stateful; Zenoh may call from several threads
        self._notes = RateLimitedLog(log, PROBLEM_LOG_INTERVAL_S)

    def start(self) -> None:
        # one state per agent step: cached as deep as the agent's steps (agent.step_cache), so a recorder that
        # missed a burst refills it from here as it refills the steps (docs/recording.md)
        self.bus.publisher(STATE_KEY, history=max(1, self.cache))
        self.model.reset()
        # neutral until a step
        self.bus.publish(STATE_KEY, Emotion().to_message(self.model_name, time=self.bus.clock.time()))
        self.bus.subscribe(STEP_KEY, self.on_step)

    def on_step(self, step: AgentStep) -> None:
        if step.provisional:
            return  # sent before the human reacted: no TD error yet; the complete step follows
        with self._lock:
            run = (step.session, step.setting, step.run)
            if run != self._run:
                if self._run is not None:  # rate-limited: any local client can send steps of made-up runs
                    self._notes.info(
                        "new run",
                        "new run %s: resetting the %s model",
                        cut((step.session, step.setting, step.run)),
                        self.model_name,
                    )
                self.model.reset()
                self._run = run
            try:
                emotion = self.model.step(Transition.from_step(step))
            except Exception as e:  # a plug-in bug must not stop the emotion slot
                self.failures += 1
                self._problem(
                    f"model {self.model_name!r} failed on run {step.run} trial {step.trial} "
                    f"step {step.step}: {e!r}; resetting it"
                )
                self.model.reset()
                return
            emotion, clamped = sanitized(emotion)
            if clamped:
                self._problem(f"model {self.model_name!r} returned values out of range; clamped them")
            self.steps += 1
            # Published under the lock so that states leave in the order of the steps.
            self.bus.publish(
                STATE_KEY,
                emotion.to_message(
                    self.model_name, run=step.run, trial=step.trial, step=step.step, time=self.bus.clock.time()
                ),
            )

    def _problem(self, text: str) -> None:
        self._notes.warning("problem", "%s (%d failures so far)", text, self.failures)


def check(cfg: RigConfig) -> list[str]:
    try:
        create_model(cfg.emotion.model, cfg.emotion.params)
    except ConfigError as e:
        return [str(e)]
    return []


class EmotionRun:
    def __init__(self, ctx: Context) -> None:
        cfg = ctx.cfg
        self.service = EmotionService(
            ctx.bus, create_model(cfg.emotion.model, cfg.emotion.params), cfg.emotion.model, cache=cfg.agent.step_cache
        )
        self.service.start()
        log.info("emotion model %r running on %s (rig %s)", cfg.emotion.model, cfg.rig.connect, cfg.rig.rig_id)

    def run(self, stop: threading.Event) -> None:
        stop.wait()

    def close(self) -> None:
        log.info("stopping after %d steps", self.service.steps)


SERVICE = ServiceDefinition(
    name="emotion", description=__doc__.split("\n\n")[0], build=EmotionRun, check=check, stop_bound_s=5.0
)


def main(argv: list[str] | None = None) -> int:
    return run_service(SERVICE, argv)


if __name__ == "__main__":
    sys.exit(main())

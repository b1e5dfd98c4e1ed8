"""End-to-end mode: the synthetic face makes the expression the scripted observer would make.

The camera process feeds every `agent/step` here (the agent's provisional step arrives as soon as it has
moved, before it waits `agent.pace_seconds` and reads the face). While the agent stands in a social cell during its
setting's critical window, the face shows `ScriptedObserver.expression(x, y, heading)`; otherwise it is
neutral, like a person waiting. The agent then has to recognise that face through the camera like any
other, so the whole chain (render -> track -> recognise -> bus -> social reward) is exercised.
"""

from __future__ import annotations

import logging
from pathlib import Path

from rig.config import ConfigError
from rig.experiment.observer import ScriptedObserver
from rig.experiment.settings import Setting, load_settings
from rig.messages import AgentStep
from rig.recognition.sources import SyntheticFaceSource
from rig.world.maze import Maze

log = logging.getLogger(__name__)


class ObserverFace:
    def __init__(self, source: SyntheticFaceSource, maze: Maze, settings_file: str | Path | None = None) -> None:
        self.source = source
        self.observer = ScriptedObserver(maze)
        self.settings: dict[str, Setting] = load_settings(settings_file)
        self._unknown_reported: set[str] = set()
        self.shown = "neutral"
        self.paused = False  # while a calibration prompt drives the face

    def window(self, step: AgentStep) -> bool:
        setting = self.settings.get(step.setting)
        if setting is None:
            if step.setting not in self._unknown_reported:
                self._unknown_reported.add(step.setting)
                log.warning("agent setting %r is not in the camera's settings table; reacting only to paced "
                            "steps (is agent.settings_file the table the agent runs with?)", step.setting)
            return step.paced
        return setting.in_window(step.trial)

    def expression_for(self, step: AgentStep) -> str:
        if step.done or not (step.in_social_cell and self.window(step)):
            return "neutral"
        return self.observer.expression(step.x, step.y, step.heading)

    def on_step(self, step: AgentStep) -> None:
        self.shown = self.expression_for(step)
        if not self.paused:
            self.source.set_expression({self.shown: 1.0})


def check_settings_file(path: str | None) -> None:
    """Fail at start, naming the key, if agent.settings_file (whose windows the face follows) is unreadable."""
    if path is None:
        return
    try:
        load_settings(path)
    except ConfigError as e:
        raise ConfigError(f"config key agent.settings_file: {e}") from e

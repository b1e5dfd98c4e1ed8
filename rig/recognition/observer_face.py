"""End-to-end mode: the synthetic face makes the expression the scripted observer would make.

The camera process feeds every `agent/step` here (the agent's provisional step arrives as soon as it has
moved, before it waits `agent.pace_seconds` and reads the face). While the step is paced (the agent stands
in a social cell during its setting's critical window: the agent's own word, `AgentStep.paced`, so the
camera needs no settings file), the face shows `ScriptedObserver.expression(x, y, heading)`; otherwise it is
neutral, like a person waiting. The agent then has to recognise that face through the camera like any
other, so the whole chain (render -> track -> recognise -> bus -> social reward) is exercised. Each frame
of a reaction carries the move it reacts to (`Frame.move`, `FaceExpression.move`): with
`agent.pacing = "frame_per_move"` the camera renders exactly one such frame per paced move and the agent
waits for it; in real time it lets a recording tell which move each reading was a reaction to.

With `camera.participant_population` set, a virtual participant (rig.participants) stands between the
observer and the face, as `earl reproduce --population` puts one between the observer and the learner:
run k of a session is watched by participant k of that population drawn with `agent.seed`, who reacts
to each paced move once, in order (late, sometimes wrongly, sometimes not at all; docs/experiments.md,
"Virtual participants"), with an expression of some intensity, rendered as that blend with neutral.

This module imports torch (through the scripted observer); the camera imports it only when the synthetic
face follows the observer, so that a webcam's camera process starts without torch.
"""

from __future__ import annotations

from rig.messages import HUMAN_VALUE, AgentStep
from rig.participants import Population, VirtualParticipant
from rig.recognition.sources import SyntheticFaceSource
from rig.world.maze import Maze
from rig.world.scripted_observer import ScriptedObserver


class Participants:
    """Who watches each run: participant k of `population` (drawn with `seed`) for run k of a session."""

    def __init__(self, population: Population, seed: int, pace_seconds: float) -> None:
        self.population, self.seed, self.pace_seconds = population, seed, pace_seconds
        self._watching: tuple[tuple[str, int], VirtualParticipant] | None = None

    def person(self, session: str, run: int) -> VirtualParticipant:
        """The participant of this session's run: a new session (or run) gets a fresh one."""
        if self._watching is None or self._watching[0] != (session, run):
            params = self.population.participant(run, self.seed)
            self._watching = ((session, run), VirtualParticipant(params, pace_seconds=self.pace_seconds))
        return self._watching[1]


class ObserverFace:
    def __init__(self, source: SyntheticFaceSource, maze: Maze, participants: Participants | None = None) -> None:
        self.source = source
        self.observer = ScriptedObserver(maze)
        self.observer.expression(0.0, 0.0, 0)  # its table now, not in the bus thread at the first paced move
        self.participants = participants
        self.blend: dict[str, float] = {"neutral": 1.0}  # what the face shows now
        self._move: tuple[str, int, int] | None = None  # the paced move the face reacts to now
        self.paused = False  # while a calibration prompt drives the face

    def expression_for(self, step: AgentStep) -> str:
        """The ideal observer's judgement of the move: happy, fear, or neutral (also off the paced steps)."""
        if unjudged(step):
            return "neutral"
        return self.observer.expression(step.x, step.y, step.heading)

    def reaction_to(self, step: AgentStep) -> dict[str, float]:
        """The face's blend for a paced move: the observer's judgement, or a virtual participant's reaction
        to it. Call it once per paced move, in order: a participant's state moves on with every call."""
        expression = self.expression_for(step)
        if self.participants is None or unjudged(step):
            return {expression: 1.0}
        shown, intensity = self.participants.person(step.session, step.run).react(HUMAN_VALUE[expression])
        return {"neutral": 1.0} if shown == "neutral" else {shown: intensity, "neutral": 1.0 - intensity}

    def on_step(self, step: AgentStep) -> None:
        """Real time: every agent/step. A paced move's first message (its provisional step, or the complete
        one if that is all that came) sets the reaction, which the face holds through the wait; any other
        step is neutral."""
        held = self._move
        if held is not None and step.session == held[0] and (step.trial, step.step) < held[1:]:
            return  # a step from before the move the face reacts to, overtaken by it on the way: it holds
        if not unjudged(step):
            move = (step.session, step.trial, step.step)
            if move == held:
                return  # the same move's complete step: the reaction stands
            self.blend = self.reaction_to(step)
        else:
            self.blend, move = {"neutral": 1.0}, None
        self._move = move
        if not self.paused:
            self.source.set_expression(self.blend, move=move)


def unjudged(step: AgentStep) -> bool:
    """Off the paced steps nobody judges the move (the face is neutral, a participant sees nothing)."""
    return step.done or not (step.in_social_cell and step.paced)

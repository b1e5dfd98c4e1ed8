"""The parent: a trained agent's value function judging another agent's moves (docs/teaching.md).

`load_parent(path, maze)` reads a finished run's checkpoint, either a live agent's session (its directory or
its `checkpoint.bin`, kind "agent session") or a `LiveRun.save` file (kind "LiveRun"), and refuses, with a
`CheckpointError` naming the file and the reason, one that is corrupt, of another kind, trained on another
maze, or that does not load into a learner. The `Parent` then evaluates its own V on any pose of the child:

    parent = load_parent("sessions/20261222T...-non-social-run0", maze)
    judgement = parent.judge(before=(x0, y0, h0), after=(x1, y1, h1), env_reward=0.0, done=False)
    judgement.td_error, judgement.next_value      # the parent's delta on the child's move, and V_parent(s')

The TD error is the learner's own (docs/design.md section 3): v' = 0 when s' ends the trial, the target
topped into [min(r, v'), max(r, v')], delta = T - V(s). It is what the parent's TDRL emotion model reads.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rig import checkpoint
from rig.agent import core
from rig.checkpoint import CheckpointError
from rig.world.gridworld import PERCEPT_SIZE, SENSOR_DX, SENSOR_DY, bilinear, feature_grid
from rig.world.maze import Maze

SESSION_KIND = "agent session"
LIVE_RUN_KIND = "LiveRun"


@dataclass(frozen=True)
class Judgement:
    value: float  # V_parent(s)
    next_value: float  # V_parent(s') as the target uses it (0 when s' ends the trial)
    td_error: float  # topped target - V_parent(s)


def _read_any(path: Path) -> tuple[str, dict]:
    """(kind, state) of a session or LiveRun checkpoint; CheckpointError for anything else."""
    source = f"parent checkpoint {path}"
    try:
        data = path.read_bytes()
    except FileNotFoundError as e:
        raise CheckpointError(f"{source} does not exist") from e
    except OSError as e:
        raise CheckpointError(f"{source} cannot be read: {e}") from e
    for kind in (SESSION_KIND, LIVE_RUN_KIND):
        try:
            return kind, checkpoint.decode(data, kind, source=source)
        except CheckpointError as e:
            if "checkpoint, not a" not in str(e):  # corrupt, altered, not EARL: say so at once
                raise
    found, _ = checkpoint._decode_any(data, source)
    raise CheckpointError(
        f"{source} holds a {found!r} checkpoint; a parent is a trained agent: a live agent's "
        f"session (kind {SESSION_KIND!r}) or a LiveRun file (kind {LIVE_RUN_KIND!r})"
    )


class Parent:
    """The value net of a trained run, evaluated on poses of the same maze (float64, no learning)."""

    def __init__(
        self, weights: dict[str, np.ndarray], maze: Maze, centre_inputs: bool, source: str, trials_done: int
    ) -> None:
        self.maze = maze
        self.source = source
        self.trials_done = trials_done
        self.w1 = np.asarray(weights["w1"][core.V], dtype=np.float64)  # (24 hidden, 24 inputs)
        self.b1 = np.asarray(weights["b1"][core.V], dtype=np.float64)
        self.w2 = np.asarray(weights["w2"][core.V], dtype=np.float64)
        self.b2 = float(weights["b2"][core.V])
        self.scale, self.shift = (2.0, -1.0) if centre_inputs else (1.0, 0.0)
        self._grid = feature_grid(maze)

    def values(self, poses: np.ndarray) -> np.ndarray:
        """V_parent at (n, 3) poses (x, y, heading)."""
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
        heading = poses[:, 2].astype(np.int64)
        px = poses[:, :1] + SENSOR_DX[heading]  # (n, 8) sensor points, as rig.world.gridworld.World.percept
        py = poses[:, 1:2] + SENSOR_DY[heading]
        percepts = bilinear(self._grid, px, py).transpose(1, 0, 2).reshape(len(poses), PERCEPT_SIZE)
        return self.values_of_percepts(percepts)

    def values_of_percepts(self, percepts) -> np.ndarray:
        """V_parent of (n, 24) raw percepts (in [0, 1], before any variant's input centring); a numpy array
        or a CPU torch tensor (the offline teacher's engine)."""
        s = np.asarray(percepts, dtype=np.float64) * self.scale + self.shift
        hidden = 1.0 / (1.0 + np.exp(-(s @ self.w1.T + self.b1)))
        return hidden @ self.w2 + self.b2

    def judge(
        self, before: tuple[float, float, int], after: tuple[float, float, int], env_reward: float, done: bool
    ) -> Judgement:
        v, v_next = self.values(np.array([before, after], dtype=np.float64))
        return judgement(float(v), float(v_next), env_reward, done)


def judgement(v: float, v_next: float, r: float, done: bool) -> Judgement:
    """The learner's topped TD error for one transition (docs/design.md section 3)."""
    bootstrap = 0.0 if done else v_next
    target = r + core.GAMMA * bootstrap
    target = min(max(target, min(r, bootstrap)), max(r, bootstrap))
    return Judgement(v, bootstrap, target - v)


def load_parent(path: str | Path, maze: Maze) -> Parent:
    """The parent in `path` (a session directory, its checkpoint.bin, or a LiveRun file) for `maze`."""
    from rig.agent.live import KERNEL_FORMAT, LiveRun
    from rig.agent.variants import Variant
    from rig.checkpoint_validation import check_live_state
    from rig.settings import Setting

    path = Path(path).expanduser()
    if path.is_dir():
        path = path / "checkpoint.bin"
    kind, state = _read_any(path)
    source = f"parent checkpoint {path}"
    live_state = state.get("live") if kind == SESSION_KIND else state
    try:  # a CPU-kernel LiveRun's state, or a torch engine's (sessions from before the kernel)
        engine = live_state["kernel" if live_state.get("format") == KERNEL_FORMAT else "engine"]
        stored_maze = engine["config"]["maze"]
        trials = int(engine["config"]["trials"])
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as e:
        raise CheckpointError(f"{source} does not hold a learner's state ({e!r} missing or malformed)") from e
    if stored_maze != maze.render():
        raise CheckpointError(
            f"{source} was trained on another maze than the child's (agent.maze = "
            f"{maze.name!r}); a parent judges moves only in the maze it learned"
        )
    try:
        live = LiveRun(
            maze,
            Setting.from_dict(live_state["setting"]),
            variant=Variant(**live_state["variant"]),
            trials=trials,
            cap=int(engine["config"]["cap"]),
            seed=int(live_state["seed"]),
        )
        check_live_state(live_state, live)
        live.load_state_dict(live_state)
    except CheckpointError as e:
        raise CheckpointError(f"{source}: {e}") from e
    except (KeyError, TypeError, ValueError, RuntimeError) as e:
        raise CheckpointError(f"{source} does not load into a learner: {e!r}") from e
    if not live.finished:
        raise CheckpointError(
            f"{source} is an unfinished run (at trial {live.trial} of {trials}); a parent must be a finished run"
        )
    return Parent(live.weights(), maze, live.variant.centre_inputs, str(path), trials)

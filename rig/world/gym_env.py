"""The single-agent world as a Gymnasium env: `gymnasium.make("EARL/ContinuousGridworld-v0")`.

Observation: the 24-value percept (path[0..7], wall[0..7], food[0..7]) in [0, 1], float32. Action:
Discrete(5): forward, left, right, left+forward, right+forward. Reward 10 on entering food, which
terminates the episode; `max_steps` (default 5000, the trial cap) truncates it. The world is
deterministic; `seed` only seeds the action space's sampler. `options={"maze": name_or_path}` on reset
switches maze; `render_mode="ansi"` returns the maze text with the agent's cell marked by its heading.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from rig.world.gridworld import ACTIONS, PERCEPT_SIZE, World
from rig.world.maze import Maze, load_maze

_ARROWS = "→↗↗↑↑↖↖←←↙↙↓↓↘↘→"  # nearest arrow for each of the 16 headings (h=0 east, counter-clockwise)


class ContinuousGridworldEnv(gym.Env):
    metadata = {"render_modes": ["ansi"], "render_fps": 30}

    def __init__(self, maze: str | Maze = "reference", max_steps: int = 5000, render_mode: str | None = None):
        if render_mode not in (None, "ansi"):
            raise ValueError(f"render_mode must be None or 'ansi', got {render_mode!r}")
        self.maze = maze if isinstance(maze, Maze) else load_maze(maze)
        self.max_steps = max_steps
        self.render_mode = render_mode
        self.observation_space = spaces.Box(0.0, 1.0, (PERCEPT_SIZE,), dtype=np.float32)
        self.action_space = spaces.Discrete(len(ACTIONS))
        self.world = World(self.maze)
        self.steps = 0

    def _observation(self) -> np.ndarray:
        # Bilinear weights can round a hair outside [0, 1]; the space promises the closed interval.
        return np.clip(self.world.percept(), 0.0, 1.0).astype(np.float32)

    def _info(self) -> dict[str, Any]:
        x, y, heading = self.world.pose
        return {"x": x, "y": y, "heading": heading, "cell": self.world.cell, "steps": self.steps}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.action_space.seed(seed)
        if options and "maze" in options:
            self.maze = load_maze(options["maze"])
            self.world = World(self.maze)
        self.world.reset()
        self.steps = 0
        return self._observation(), self._info()

    def step(self, action):
        if not self.action_space.contains(action):
            raise ValueError(f"action must be an integer in 0..{len(ACTIONS) - 1}, got {action!r}")
        reward, reached_food = self.world.step(int(action))
        self.steps += 1
        truncated = not reached_food and self.steps >= self.max_steps
        return self._observation(), float(reward), bool(reached_food), bool(truncated), self._info()

    def render(self):
        if self.render_mode != "ansi":
            return None
        lines = [list(row) for row in self.maze.render()]
        i, j = self.world.cell
        lines[j][i] = _ARROWS[self.world.heading]
        return "\n".join("".join(row) for row in lines)

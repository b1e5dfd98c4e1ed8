"""R agents of `rig.world.gridworld` at once, as torch tensors (the torch engine's world).

Physics and perception are `gridworld.World`'s, from the same float64 tables, so both move agents to
bit-identical places; kept apart from gridworld.py so that the numpy world imports no torch.
"""

from __future__ import annotations

import numpy as np
import torch

from rig.world.gridworld import (
    FOOD_REWARD,
    HEADINGS,
    MOVES,
    PAD,
    PERCEPT_SIZE,
    SENSOR_DX,
    SENSOR_DY,
    START_HEADING,
    STEP_DX,
    STEP_DY,
    TURN,
    feature_grid,
)
from rig.world.maze import CELL_SIZE, FOOD, WALL, Maze


class BatchedWorld:
    """R independent agents in one maze, as torch tensors: position (R, 2) float64 and heading (R,) long.

    Each agent is reset by the caller (`reset(mask)`) when its own trial ends. Few, large ops a step: the
    batched learner runs at the speed of its op count for small R.
    """

    def __init__(self, maze: Maze, runs: int, device: str | torch.device = "cpu"):
        self.maze = maze
        self.runs = runs
        self.device = torch.device(device)
        f64 = dict(dtype=torch.float64, device=self.device)
        grid = feature_grid(maze)  # (3, H, W)
        self.grid_h, self.grid_w = grid.shape[1:]
        # For each cell as the top-left node of a bilinear patch: the features of its 4 nodes, (H*W, 4, 3).
        # The last row/column never serve as top-left (a sensor stays inside the padding), so wrap is harmless.
        nodes = [np.roll(grid, (-dj, -di), axis=(1, 2)) for dj, di in ((0, 0), (0, 1), (1, 0), (1, 1))]
        self.patches = torch.tensor(np.stack(nodes).transpose(2, 3, 0, 1).reshape(-1, 4, 3), **f64)
        self.kind = torch.tensor(
            np.pad(maze.kind, PAD, constant_values=WALL), dtype=torch.long, device=self.device
        ).reshape(-1)
        self.step_offsets = torch.tensor(np.stack([STEP_DX, STEP_DY], axis=1), **f64)  # (16, 2)
        self.sensor_offsets = torch.tensor(np.stack([SENSOR_DX, SENSOR_DY], axis=1), **f64)  # (16, 2, 8)
        self.turn = torch.tensor(TURN, device=self.device)
        self.moves = torch.tensor(MOVES, device=self.device)
        self.start = torch.tensor(maze.start_pose(), **f64)
        self.position = self.start.expand(runs, 2).clone()
        self.heading = torch.full((runs,), START_HEADING, dtype=torch.long, device=self.device)

    @property
    def x(self) -> torch.Tensor:
        return self.position[:, 0]

    @property
    def y(self) -> torch.Tensor:
        return self.position[:, 1]

    def reset(self, mask: torch.Tensor | None = None) -> None:
        """Put the agents where `mask` (R,) bool is true (all when None) back at the start, heading west."""
        if mask is None:
            mask = torch.ones(self.runs, dtype=torch.bool, device=self.device)
        self.position = torch.where(mask[:, None], self.start, self.position)
        self.heading = torch.where(mask, START_HEADING, self.heading)

    def _padded_index(self, position: torch.Tensor) -> torch.Tensor:
        # A move ends at most one cell outside the grid, inside the padding; the clamp only guards the index.
        cell = torch.floor(position / CELL_SIZE).long() + PAD
        i = cell[..., 0].clamp(0, self.grid_w - 1)
        j = cell[..., 1].clamp(0, self.grid_h - 1)
        return j * self.grid_w + i

    def cells(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(i, j) cell of each agent, (R,) long each."""
        cell = torch.floor(self.position / CELL_SIZE).long()
        return cell[:, 0], cell[:, 1]

    def padded_cell_index(self) -> torch.Tensor:
        """Each agent's cell as a flat index into a grid padded by PAD, (R,) long."""
        return self._padded_index(self.position)

    def step(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Apply one action (R,) long per agent; returns (reward (R,) float64, reached_food (R,) bool)."""
        self.heading = (self.heading + self.turn[actions]) % HEADINGS
        target = self.position + self.step_offsets[self.heading]
        kind = self.kind[self._padded_index(target)]
        moved = self.moves[actions] & (kind != WALL)
        self.position = torch.where(moved[:, None], target, self.position)
        food = moved & (kind == FOOD)
        return food.to(torch.float64) * FOOD_REWARD, food

    def percept(self, dtype: torch.dtype = torch.float64) -> torch.Tensor:
        """(R, 24) path, wall, food at the 8 sensor points of each agent."""
        return self._percept_at(self.position, self.heading).to(dtype)

    def look_ahead(self, dtype: torch.dtype = torch.float64) -> torch.Tensor:
        """(R, 5, 24): each agent's percept after each action from its current pose (nobody moves)."""
        heading = (self.heading[:, None] + self.turn[None, :]) % HEADINGS  # (R, 5)
        target = self.position[:, None, :] + self.step_offsets[heading]  # (R, 5, 2)
        moved = self.moves[None, :] & (self.kind[self._padded_index(target)] != WALL)
        position = torch.where(moved[..., None], target, self.position[:, None, :])
        percept = self._percept_at(position.reshape(-1, 2), heading.reshape(-1))
        return percept.reshape(self.runs, len(TURN), PERCEPT_SIZE).to(dtype)

    def _percept_at(self, position: torch.Tensor, heading: torch.Tensor) -> torch.Tensor:
        points = position[:, :, None] + self.sensor_offsets[heading]  # (N, 2, 8)
        uv = points / CELL_SIZE + (PAD - 0.5)
        node = torch.floor(uv)
        a, b = (uv - node).unbind(1)  # (N, 8) each: the fractions along x and y
        node = node.long()
        patch = self.patches[node[:, 1] * self.grid_w + node[:, 0]]  # (N, 8, 4, 3)
        weights = torch.stack(((1 - a) * (1 - b), a * (1 - b), (1 - a) * b, a * b), dim=2)  # (N, 8, 4)
        return torch.einsum("rkc,rkcf->rfk", weights, patch).reshape(len(position), PERCEPT_SIZE)

"""The continuous grid world of docs/design.md section 2: physics and perception, for one agent and for R at once.

Heading h points at angle 2*pi*h/16, counter-clockwise on screen, and y grows downwards, so a step along h
moves by (cos, -sin) of that angle. Actions: 0 forward, 1 left, 2 right, 3 left+forward, 4 right+forward;
the turn happens first, then the move along the new heading, which is not made when its end point lies in
a wall cell (the turn still is). Entering food gives 10 and ends the trial.

Perception: 8 points at distance 20, at the heading's angle + k*pi/4 (k=0 ahead, counter-clockwise); at
each point the bilinear interpolation of the one-hot (path, wall, food) grid sampled at cell centres,
outside the grid = wall. The percept is path[0..7], wall[0..7], food[0..7].

`World` is the single agent (plain numpy floats, used by the reference learner and the Gymnasium env);
`BatchedWorld` steps R agents held in torch tensors. Both take positions and trigonometry from the same
float64 tables, so they move agents to bit-identical places.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from rig.world.maze import CELL_SIZE, FOOD, PATH, WALL, Maze

HEADINGS = 16
START_HEADING = 8  # west
STEP_LENGTH = 3.0
SENSOR_DISTANCE = 20.0
SENSORS = 8
PERCEPT_SIZE = 3 * SENSORS
FOOD_REWARD = 10.0
ACTIONS = ("forward", "left", "right", "left+forward", "right+forward")
TURN = np.array([0, 1, -1, 1, -1], dtype=np.int64)
MOVES = np.array([True, False, False, True, True])

_ANGLES = 2.0 * np.pi * np.arange(HEADINGS) / HEADINGS
STEP_DX = STEP_LENGTH * np.cos(_ANGLES)  # (16,) float64: the move along each heading
STEP_DY = -STEP_LENGTH * np.sin(_ANGLES)
# (16, 8): where sensor k sits relative to the agent for each heading; k*pi/4 is 2k headings.
_SENSOR_ANGLES = 2.0 * np.pi * (np.arange(HEADINGS)[:, None] + 2 * np.arange(SENSORS)[None, :]) / HEADINGS
SENSOR_DX = SENSOR_DISTANCE * np.cos(_SENSOR_ANGLES)
SENSOR_DY = -SENSOR_DISTANCE * np.sin(_SENSOR_ANGLES)
PAD = 2  # wall cells around the grid: a sensor is at most one cell outside, its bilinear corner one more

# Index of each percept feature in the padded one-hot grid: percept order is path, wall, food.
_FEATURE_ORDER = (PATH, WALL, FOOD)


def feature_grid(maze: Maze) -> np.ndarray:
    """(3, height + 2*PAD, width + 2*PAD) one-hot (path, wall, food) per cell, padded with wall."""
    kind = np.full((maze.height + 2 * PAD, maze.width + 2 * PAD), WALL, dtype=np.int8)
    kind[PAD:PAD + maze.height, PAD:PAD + maze.width] = maze.kind
    return np.stack([(kind == k).astype(np.float64) for k in _FEATURE_ORDER])


def cell_of(x: float, y: float) -> tuple[int, int]:
    return (math.floor(x / CELL_SIZE), math.floor(y / CELL_SIZE))


class World:
    """One agent in a maze: pose, one step of physics, and the 24-value percept."""

    def __init__(self, maze: Maze):
        self.maze = maze
        self.grid = feature_grid(maze)
        self.reset()

    def reset(self) -> None:
        self.x, self.y = self.maze.start_pose()
        self.heading = START_HEADING

    @property
    def pose(self) -> tuple[float, float, int]:
        return (self.x, self.y, self.heading)

    @property
    def cell(self) -> tuple[int, int]:
        return cell_of(self.x, self.y)

    def step(self, action: int) -> tuple[float, bool]:
        """Apply `action`; returns (reward, reached_food)."""
        self.heading = int((self.heading + TURN[action]) % HEADINGS)
        if not MOVES[action]:
            return 0.0, False
        x = self.x + STEP_DX[self.heading]
        y = self.y + STEP_DY[self.heading]
        kind = self.maze.cell_kind(*cell_of(x, y))
        if kind == WALL:
            return 0.0, False
        self.x, self.y = float(x), float(y)
        if kind == FOOD:
            return FOOD_REWARD, True
        return 0.0, False

    def percept(self) -> np.ndarray:
        """(24,) float64: path, wall and food read at the 8 sensor points."""
        px = self.x + SENSOR_DX[self.heading]
        py = self.y + SENSOR_DY[self.heading]
        return bilinear(self.grid, px, py).reshape(-1)


def bilinear(grid: np.ndarray, px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """Sample the padded (3, H, W) grid at points (px, py) with cell centres as the sample nodes; (3, n)."""
    u = px / CELL_SIZE - 0.5 + PAD
    v = py / CELL_SIZE - 0.5 + PAD
    i0 = np.floor(u).astype(np.int64)
    j0 = np.floor(v).astype(np.int64)
    a = u - i0
    b = v - j0
    return ((1 - a) * (1 - b) * grid[:, j0, i0] + a * (1 - b) * grid[:, j0, i0 + 1]
            + (1 - a) * b * grid[:, j0 + 1, i0] + a * b * grid[:, j0 + 1, i0 + 1])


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
        self.kind = torch.tensor(np.pad(maze.kind, PAD, constant_values=WALL), dtype=torch.long,
                                 device=self.device).reshape(-1)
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
        cell = (torch.floor(position / CELL_SIZE).long() + PAD)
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

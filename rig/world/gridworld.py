"""The continuous grid world of docs/design.md section 2: physics and perception, for one agent and for R at once.

Heading h points at angle 2*pi*h/16, counter-clockwise on screen, and y grows downwards, so a step along h
moves by (cos, -sin) of that angle. Actions: 0 forward, 1 left, 2 right, 3 left+forward, 4 right+forward;
the turn happens first, then the move along the new heading, which is not made when its end point lies in
a wall cell (the turn still is). Entering food gives 10 and ends the trial.

Perception: 8 points at distance 20, at the heading's angle + k*pi/4 (k=0 ahead, counter-clockwise); at
each point the bilinear interpolation of the one-hot (path, wall, food) grid sampled at cell centres,
outside the grid = wall. The percept is path[0..7], wall[0..7], food[0..7].

`World` is the single agent (plain numpy floats, used by the reference learner and the Gymnasium env);
`rig.world.batched_world.BatchedWorld` steps R agents held in torch tensors (a module of its own, so that
numpy-only users never import torch). Both take positions and trigonometry from the same float64 tables
here, so they move agents to bit-identical places.
"""

from __future__ import annotations

import math

import numpy as np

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
    kind[PAD : PAD + maze.height, PAD : PAD + maze.width] = maze.kind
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
    return (
        (1 - a) * (1 - b) * grid[:, j0, i0]
        + a * (1 - b) * grid[:, j0, i0 + 1]
        + (1 - a) * b * grid[:, j0 + 1, i0]
        + a * b * grid[:, j0 + 1, i0 + 1]
    )

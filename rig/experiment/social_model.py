"""How well a learned R_social learned the human's reward: its error at `e` and a map over the maze.

R_social (setting c and the arms that learn a model) is trained on s' during the window toward
r_human = m * human, which is non-zero only in `e`; after the window it is frozen, so its weights at the
end of a run are its weights at the end of the window. Here each run's R_social is evaluated on the
percept at every free cell's centre for all 16 headings:

- at `e`, per heading, against what the scripted observer gives there (+m happy, -m fear, 0 neutral):
  mean value for the happy, fear and neutral headings and the root-mean-square error over all 16;
- over the maze, the mean over headings per cell (the map), and its mean over the free cells.
"""

from __future__ import annotations

import math

import numpy as np

from rig.world.scripted_observer import ScriptedObserver
from rig.world.gridworld import HEADINGS, World
from rig.world.maze import CELL_SIZE, WALL, Maze


def free_cells(maze: Maze) -> list[tuple[int, int]]:
    return [(i, j) for j in range(maze.height) for i in range(maze.width) if maze.cell_kind(i, j) != WALL]


def percepts_at(maze: Maze, cells: list[tuple[int, int]], centre_inputs: bool) -> np.ndarray:
    """(cells, 16, 24) the nets' inputs at each cell's centre, heading 0..15."""
    world = World(maze)  # numpy: the batch tools' CPU path imports no torch
    percept = np.empty((len(cells), HEADINGS, 3 * 8))
    for row, (i, j) in enumerate(cells):
        for heading in range(HEADINGS):
            world.x, world.y, world.heading = (i + 0.5) * CELL_SIZE, (j + 0.5) * CELL_SIZE, heading
            percept[row, heading] = world.percept()
    return 2.0 * percept - 1.0 if centre_inputs else percept


def evaluate(weights: dict[str, np.ndarray], inputs: np.ndarray) -> np.ndarray:
    """R_social (one run's net: w1 (24, 24), b1, w2, b2) on inputs (..., 24), as `MLP.__call__` computes it."""
    hidden = 1.0 / (1.0 + np.exp(-(inputs @ weights["w1"].T + weights["b1"])))
    return hidden @ weights["w2"] + float(weights["b2"])


def quality(maze: Maze, runs: list[dict[str, np.ndarray]], magnitude: float, centre_inputs: bool) -> dict:
    """Summary of several runs' R_social (JSON-able); see the module docstring."""
    cells = free_cells(maze)
    inputs = percepts_at(maze, cells, centre_inputs)
    values = np.stack([evaluate(w, inputs) for w in runs])  # (runs, cells, 16)
    observer = ScriptedObserver(maze)
    table, resolution = observer.reaction_table(), observer.resolution  # e is social: the table is its answer
    e_rows = [cells.index(c) for c in sorted(maze.social)]
    e_values, e_targets = [], []
    for row in e_rows:
        i, j = cells[row]
        col, raster_row = (math.floor((k + 0.5) * CELL_SIZE / resolution) for k in (i, j))
        human = table[raster_row, col].astype(np.float64)
        e_values.append(values[:, row])
        e_targets.append(np.broadcast_to(magnitude * human, values[:, row].shape))
    at_e, target = np.concatenate(e_values, axis=1), np.concatenate(e_targets, axis=1)  # (runs, 16 * |e|)

    def mean_where(mask):
        return float(at_e[mask].mean()) if mask.any() else float("nan")

    per_cell = values.mean(axis=(0, 2))
    grid = [[None] * maze.width for _ in range(maze.height)]
    for (i, j), v in zip(cells, per_cell):
        grid[j][i] = float(v)
    text = ["".join("   #" if v is None else f"{round(100 * v):+4d}" for v in row) for row in grid]
    per_run = values.mean(axis=(1, 2))
    return {
        "runs": len(runs),
        "maze_mean": float(per_cell.mean()),
        "maze_mean_per_run_min": float(per_run.min()),
        "maze_mean_per_run_max": float(per_run.max()),
        "e_happy": mean_where(target > 0),
        "e_fear": mean_where(target < 0),
        "e_neutral": mean_where(target == 0),
        "e_rmse": float(np.sqrt(np.mean((at_e - target) ** 2))),
        "map": grid,
        "map_text": text,
    }

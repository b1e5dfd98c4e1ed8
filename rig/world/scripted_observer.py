"""The scripted observer (docs/design.md section 4): a stand-in for the human, for automated runs and tests.

In a social cell `e` it looks happy when the agent heads within 45 degrees of the shortest path to the
food, fearful when it heads more than 90 degrees away from it, and neutral otherwise; outside `e` it stays
neutral. Whether its reaction counts (the critical window) is the learner's business, as it is with a
person. Results produced with it are always labelled "scripted", never presented as human data.
"""

from __future__ import annotations

import math
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from rig.messages import HUMAN_VALUE
from rig.world.geodesic import geodesic_field
from rig.world.maze import CELL_SIZE, Maze

if TYPE_CHECKING:
    import torch

LABEL = "scripted"  # what every result driven by this observer is labelled with
HEADINGS = 16
HAPPY_WITHIN = math.pi / 4  # inclusive: a heading exactly 45 degrees off still counts as "on the way"
FEAR_BEYOND = math.pi / 2  # exclusive: exactly 90 degrees off is neutral
_TOLERANCE = 1e-5  # radians; headings are multiples of 22.5 degrees and the field is float32
EXPRESSION_OF = {value: name for name, value in HUMAN_VALUE.items()}  # human -> expression


class ScriptedObserver:
    """human(x, y, heading) in {-1 fear, 0 neutral, +1 happy}, batched, from the maze's geodesic field."""

    label = LABEL

    def __init__(self, maze: Maze, resolution: float = 1.0) -> None:
        self.maze = maze
        self.resolution = float(resolution)  # the raster's, in world units
        social = np.zeros((maze.height, maze.width), dtype=np.bool_)
        for i, j in maze.social:
            social[j, i] = True
        self._social = social  # numpy: the CPU engine and the table need no torch (a torch copy per call)
        self._table: np.ndarray | None = None  # reaction_table(), once `expression` needs it

    @cached_property
    def field(self):
        """The maze's geodesic field, built on first use (about a second): a protocol without social runs
        never asks the observer anything."""
        return geodesic_field(self.maze, self.resolution)

    def __call__(self, x: torch.Tensor, y: torch.Tensor, heading: torch.Tensor) -> torch.Tensor:
        """Reactions (long tensor like `heading`) for agents at (x, y) with headings 0..15."""
        import torch  # the batched (torch engine) path only

        x = torch.as_tensor(x, dtype=torch.float32)
        y = torch.as_tensor(y, dtype=torch.float32)
        heading = torch.as_tensor(heading)
        return self._reaction(self.angle_off_path(x, y, heading), self.in_social_cell(x, y))

    @staticmethod
    def _reaction(off: torch.Tensor, social: torch.Tensor) -> torch.Tensor:
        import torch

        defined = ~torch.isnan(off) & social
        human = torch.zeros(off.shape, dtype=torch.long, device=off.device)
        human = torch.where(defined & (off <= HAPPY_WITHIN + _TOLERANCE), torch.ones_like(human), human)
        human = torch.where(defined & (off > FEAR_BEYOND + _TOLERANCE), -torch.ones_like(human), human)
        return human

    def reaction_table(self) -> np.ndarray:
        """(rows, cols, 16) int8: the reaction at each cell of the field's raster and each heading, as if
        every point were in a social cell (the CPU engine checks the cell itself, as `__call__` does). The
        field's direction is constant over a raster cell, so the table answers exactly as `__call__`: in
        numpy, with `angle_off_path`'s float32 operations in its order (a test holds the two equal)."""
        rows, cols = self._raster_shape()
        f32 = np.float32
        res = self.field.resolution
        row, col, heading = np.meshgrid(np.arange(rows), np.arange(cols), np.arange(HEADINGS), indexing="ij")
        x = (col.astype(f32) + f32(0.5)) * f32(res)
        y = (row.astype(f32) + f32(0.5)) * f32(res)
        table = self.field.direction_table
        c, r = np.floor(x / f32(res)).astype(np.int64), np.floor(y / f32(res)).astype(np.int64)
        inside = (c >= 0) & (c < table.shape[1]) & (r >= 0) & (r < table.shape[0])
        direction = np.where(inside, table[r.clip(0, table.shape[0] - 1), c.clip(0, table.shape[1] - 1)], f32(np.nan))
        facing = heading.astype(f32) * f32(2 * math.pi / HEADINGS)
        with np.errstate(invalid="ignore"):
            off = np.abs(np.remainder(facing - direction + f32(math.pi), f32(2 * math.pi)) - f32(math.pi))
            defined = ~np.isnan(off)
            human = np.where(defined & (off <= HAPPY_WITHIN + _TOLERANCE), 1, 0)
            human = np.where(defined & (off > FEAR_BEYOND + _TOLERANCE), -1, human)
        return human.astype(np.int8)

    def _raster_shape(self) -> tuple[int, int]:
        per_cell = int(round(CELL_SIZE / self.field.resolution))
        return self.maze.height * per_cell, self.maze.width * per_cell

    def expression(self, x: float, y: float, heading: int) -> str:
        """ "neutral", "happy" or "fear" for one agent (drives the synthetic face in end-to-end mode): the
        reaction table read as the CPU kernel reads it (`cpu_kernel._human_at`: `__call__` for one agent),
        in numpy. The table is built on the first call (a camera builds it at start, not on its first move)."""
        if self._table is None:
            self._table = self.reaction_table()
        table, f32 = self._table, np.float32
        xf, yf = f32(x), f32(y)
        col, row = math.floor(xf / f32(self.field.resolution)), math.floor(yf / f32(self.field.resolution))
        i, j = math.floor(xf / f32(CELL_SIZE)), math.floor(yf / f32(CELL_SIZE))
        if not (
            0 <= row < table.shape[0]
            and 0 <= col < table.shape[1]
            and 0 <= j < self._social.shape[0]
            and 0 <= i < self._social.shape[1]
            and self._social[j, i]
        ):
            return "neutral"
        return EXPRESSION_OF[int(table[row, col, int(heading)])]

    def angle_off_path(self, x: torch.Tensor, y: torch.Tensor, heading: torch.Tensor) -> torch.Tensor:
        """Absolute angle (radians, 0..pi) between each heading and the shortest-path direction; NaN where
        the direction is undefined (in food or wall)."""
        import torch

        direction = self.field.direction(x, y)
        facing = heading.to(torch.float32) * (2 * math.pi / HEADINGS)
        return torch.remainder(facing - direction + math.pi, 2 * math.pi).sub(math.pi).abs()

    def in_social_cell(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        import torch

        i = torch.floor(x / CELL_SIZE).long()
        j = torch.floor(y / CELL_SIZE).long()
        inside = (i >= 0) & (i < self.maze.width) & (j >= 0) & (j < self.maze.height)
        social = torch.from_numpy(self._social).to(x.device)[
            j.clamp(0, self.maze.height - 1), i.clamp(0, self.maze.width - 1)
        ]
        return inside & social

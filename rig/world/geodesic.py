"""Shortest-path distance and direction to the food through the maze's free space (not through walls).

Method: the exact Euclidean geodesic in the maze's free space (path, start, social and food cells).
A shortest path around square walls bends only at wall corners, so the graph's vertices are the grid's
lattice points that touch both a wall and a free cell; its edges join vertices that see each other (the
segment between them crosses no wall cell's open interior). The target is the nearest point of a food
cell, which ends a trial as soon as the agent enters it. Passing exactly through a corner or along a wall
edge counts as free: the world checks only where a move ends, so an agent can graze a corner too.

The field is then precomputed once on a fine raster (default 1 unit, a third of a forward move) so that
batch lookups are one gather: distance to the food and the direction of the first leg of the shortest
path, as an angle in the world's convention (h=0 east, counter-clockwise on screen, y grows downwards,
so angle = atan2(-dy, dx)). Inside a food cell the distance is 0 and the direction undefined (NaN);
in a wall cell or outside the grid the distance is inf and the direction NaN.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import torch

from rig.world.maze import CELL_SIZE, FOOD, WALL, Maze

_CHUNK = 4096  # query points per visibility block: bounds memory at (chunk x vertices x walls) booleans


class GeodesicField:
    """Distance and shortest-path direction to the nearest food, anywhere in a maze."""

    def __init__(self, maze: Maze, resolution: float = 1.0) -> None:
        if not (resolution > 0 and CELL_SIZE / resolution == int(CELL_SIZE / resolution)):
            raise ValueError(f"resolution must divide the cell size {CELL_SIZE}; got {resolution!r}")
        self.maze = maze
        self.resolution = float(resolution)
        self._walls = _blocking_rectangles(maze)
        self._foods = np.array([(i * CELL_SIZE, j * CELL_SIZE) for i, j in maze.food], dtype=np.float64)
        self.vertices = _corner_vertices(maze)
        self.vertex_distance = self._vertex_distances()
        distance, direction = self._raster()
        # float32 rasters (rows, cols): numpy here; torch copies per device on the first torch lookup there
        self.distance_table, self.direction_table = distance.astype(np.float32), direction.astype(np.float32)
        self._tables: dict = {}

    # --- lookups ------------------------------------------------------------------------------------

    def distance(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """Geodesic distance (world units) from each (x, y) to the nearest food cell."""
        return self._lookup(0, x, y, math.inf)

    def direction(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """Angle (radians, in (-pi, pi]) of the shortest path's first leg at each (x, y); NaN where undefined."""
        return self._lookup(1, x, y, math.nan)

    def exact(self, x: float, y: float) -> tuple[float, float]:
        """(distance, direction) computed at exactly (x, y), without the raster (for checks and one-offs)."""
        d, a = self.solve(np.array([[x, y]], dtype=np.float64))
        return float(d[0]), float(a[0])

    def solve(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(distances, directions) computed exactly at each row (x, y) of `points`, without the raster."""
        return self._solve(np.asarray(points, dtype=np.float64).reshape(-1, 2))

    def _lookup(self, which: int, x: torch.Tensor, y: torch.Tensor, outside: float) -> torch.Tensor:
        import torch  # only torch callers get here: the numpy tables serve the rest without it

        x = torch.as_tensor(x, dtype=torch.float32)
        y = torch.as_tensor(y, dtype=torch.float32, device=x.device)
        if x.device not in self._tables:  # one copy per device, so batched lookups never leave the GPU
            self._tables[x.device] = tuple(
                torch.from_numpy(t).to(x.device) for t in (self.distance_table, self.direction_table)
            )
        table = self._tables[x.device][which]
        col = torch.floor(x / self.resolution).long()
        row = torch.floor(y / self.resolution).long()
        rows, cols = table.shape
        inside = (col >= 0) & (col < cols) & (row >= 0) & (row < rows)
        values = table[row.clamp(0, rows - 1), col.clamp(0, cols - 1)]
        return torch.where(inside, values, torch.full_like(values, outside))

    # --- construction -------------------------------------------------------------------------------

    def _vertex_distances(self) -> np.ndarray:
        """Geodesic distance from each corner vertex to the food (dense Bellman-Ford: the graph is small)."""
        v = self.vertices
        direct, _ = self._food_leg(v)
        sees = _visible(v, v, self._walls)
        legs = np.where(sees, np.linalg.norm(v[:, None, :] - v[None, :, :], axis=2), np.inf)
        dist = direct
        for _ in range(len(v) + 1):
            relaxed = np.minimum(dist, (legs + dist[None, :]).min(axis=1))
            if np.array_equal(relaxed, dist):
                break
            dist = relaxed
        return dist

    def _food_leg(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Straight-line distance to the nearest visible food point, and that point (inf / NaN if none)."""
        best = np.full(len(points), np.inf)
        target = np.full((len(points), 2), np.nan)
        for fx, fy in self._foods:
            nearest = np.stack(
                [np.clip(points[:, 0], fx, fx + CELL_SIZE), np.clip(points[:, 1], fy, fy + CELL_SIZE)], axis=1
            )
            d = np.linalg.norm(nearest - points, axis=1)
            seen = _visible_pairs(points, nearest, self._walls)
            better = seen & (d < best)
            best[better] = d[better]
            target[better] = nearest[better]
        return best, target

    def _solve(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance and first-leg angle for arbitrary points (rows of x, y)."""
        direct, food_point = self._food_leg(points)
        v = self.vertices
        legs = np.linalg.norm(points[:, None, :] - v[None, :, :], axis=2)
        via = np.where(_visible(points, v, self._walls), legs + self.vertex_distance[None, :], np.inf)
        best_vertex = via.argmin(axis=1)
        via_best = via[np.arange(len(points)), best_vertex]
        use_vertex = via_best < direct
        distance = np.where(use_vertex, via_best, direct)
        target = np.where(use_vertex[:, None], v[best_vertex], food_point)
        delta = target - points
        angle = np.arctan2(-delta[:, 1], delta[:, 0])
        in_food = self._kind_at(points) == FOOD
        in_wall = self._kind_at(points) == WALL
        distance[in_food] = 0.0
        angle[in_food | in_wall | ~np.isfinite(distance)] = np.nan
        distance[in_wall] = np.inf
        return distance, angle

    def _kind_at(self, points: np.ndarray) -> np.ndarray:
        i = np.floor(points[:, 0] / CELL_SIZE).astype(int)
        j = np.floor(points[:, 1] / CELL_SIZE).astype(int)
        inside = (i >= 0) & (i < self.maze.width) & (j >= 0) & (j < self.maze.height)
        kind = np.full(len(points), WALL, dtype=np.int8)
        kind[inside] = self.maze.kind[j[inside], i[inside]]
        return kind

    def _raster(self) -> tuple[np.ndarray, np.ndarray]:
        per_cell = int(round(CELL_SIZE / self.resolution))
        rows, cols = self.maze.height * per_cell, self.maze.width * per_cell
        distance = np.full((rows, cols), np.inf)
        direction = np.full((rows, cols), np.nan)
        rr, cc = np.nonzero(np.repeat(np.repeat(self.maze.kind != WALL, per_cell, 0), per_cell, 1))
        centres = np.stack([(cc + 0.5) * self.resolution, (rr + 0.5) * self.resolution], axis=1)
        for start in range(0, len(centres), _CHUNK):
            block = slice(start, start + _CHUNK)
            d, a = self._solve(centres[block])
            distance[rr[block], cc[block]] = d
            direction[rr[block], cc[block]] = a
        return distance, direction


_FIELDS: dict[tuple[tuple[str, ...], float], GeodesicField] = {}


def geodesic_field(maze: Maze, resolution: float = 1.0) -> GeodesicField:
    """A field for `maze`, built once per maze layout (construction takes a moment; lookups are cheap)."""
    key = (tuple(maze.render()), float(resolution))
    if key not in _FIELDS:
        _FIELDS[key] = GeodesicField(maze, resolution)
    return _FIELDS[key]


# --- geometry helpers ---------------------------------------------------------------------------------


def _blocking_rectangles(maze: Maze) -> np.ndarray:
    """Rectangles (x0, y0, x1, y1) whose open interiors together make the wall region's interior.

    Each wall cell 8-adjacent to a free cell (a segment between free points that enters the wall region
    must cross one of these first), counting one ring of cells outside the grid as wall; plus, for two
    such walls side by side, a cell-sized rectangle centred on their shared edge: that seam lies inside
    the wall region, but in neither cell's open interior."""
    wall = np.pad(maze.kind == WALL, 1, constant_values=True)
    padded_free = np.pad(~wall, 1)
    near_free = np.zeros_like(wall)
    for dj in (-1, 0, 1):
        for di in (-1, 0, 1):
            near_free |= padded_free[1 + dj : 1 + dj + wall.shape[0], 1 + di : 1 + di + wall.shape[1]]
    boundary = wall & near_free
    rects = []
    for j, i in zip(*np.nonzero(boundary)):
        x0, y0 = (i - 1) * CELL_SIZE, (j - 1) * CELL_SIZE  # back to grid coordinates (the ring is -1)
        rects.append((x0, y0, x0 + CELL_SIZE, y0 + CELL_SIZE))
        if i + 1 < wall.shape[1] and wall[j, i + 1]:
            rects.append((x0 + CELL_SIZE / 2, y0, x0 + 1.5 * CELL_SIZE, y0 + CELL_SIZE))
        if j + 1 < wall.shape[0] and wall[j + 1, i]:
            rects.append((x0, y0 + CELL_SIZE / 2, x0 + CELL_SIZE, y0 + 1.5 * CELL_SIZE))
        if i > 0 and wall[j, i - 1] and not boundary[j, i - 1]:
            rects.append((x0 - CELL_SIZE / 2, y0, x0 + CELL_SIZE / 2, y0 + CELL_SIZE))
        if j > 0 and wall[j - 1, i] and not boundary[j - 1, i]:
            rects.append((x0, y0 - CELL_SIZE / 2, x0 + CELL_SIZE, y0 + CELL_SIZE / 2))
    return np.array(rects, dtype=np.float64).reshape(-1, 4)


def _corner_vertices(maze: Maze) -> np.ndarray:
    """Lattice points with at least one wall and one free cell among the four cells around them."""
    wall = np.pad(maze.kind == WALL, 1, constant_values=True)  # outside the grid is wall
    # Lattice point (i, j) touches cells (i-1..i, j-1..j); in padded coordinates those are rows j..j+1.
    around = np.stack([wall[:-1, :-1], wall[:-1, 1:], wall[1:, :-1], wall[1:, 1:]])
    walls_around = around.sum(axis=0)
    rows, cols = np.nonzero((walls_around >= 1) & (walls_around <= 3))
    return np.stack([cols * CELL_SIZE, rows * CELL_SIZE], axis=1).astype(np.float64)


def _segment_hits(p: np.ndarray, q: np.ndarray, walls: np.ndarray) -> np.ndarray:
    """Whether each segment p->q (broadcast shapes (..., 2)) crosses the open interior of any rectangle.

    Liang-Barsky clipping with strict inequalities, so touching an edge or a corner is not a hit."""
    hit = np.zeros(np.broadcast_shapes(p.shape, q.shape)[:-1], dtype=bool)
    d = q - p
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
    for box in walls:
        enter = np.zeros(hit.shape)
        leave = np.ones(hit.shape)
        possible = np.ones(hit.shape, dtype=bool)
        for axis in (0, 1):
            lo, hi = box[axis], box[axis + 2]
            start, step, inv_step = p[..., axis], d[..., axis], inv[..., axis]
            parallel = step == 0
            possible &= ~parallel | ((start > lo) & (start < hi))
            with np.errstate(invalid="ignore"):
                t1 = (lo - start) * inv_step
                t2 = (hi - start) * inv_step
            enter = np.where(parallel, enter, np.maximum(enter, np.minimum(t1, t2)))
            leave = np.where(parallel, leave, np.minimum(leave, np.maximum(t1, t2)))
        hit |= possible & (enter < leave - 1e-9)
    return hit


def _visible(points: np.ndarray, targets: np.ndarray, walls: np.ndarray) -> np.ndarray:
    """(N, M) visibility between every point and every target."""
    return ~_segment_hits(points[:, None, :], targets[None, :, :], walls)


def _visible_pairs(points: np.ndarray, targets: np.ndarray, walls: np.ndarray) -> np.ndarray:
    """(N,) visibility between points[k] and targets[k]."""
    return ~_segment_hits(points, targets, walls)

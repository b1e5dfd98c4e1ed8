"""The geodesic field on the reference maze, checked against distances worked out by hand.

Reference maze (columns i across, rows j down, 20 units a cell):
    ##########
    ###.....##
    ###.###.##
    ###e...b##
    ###.######
    ##..######
    #F....####
    ##########
From the start (150, 70) the shortest path hugs the wall corners (80, 80) and (60, 100) and enters the
food cell (1, 6) at its corner (40, 120).
"""

import heapq
import math

import numpy as np
import pytest
import torch

from rig.world.geodesic import GeodesicField, geodesic_field
from rig.world.maze import CELL_SIZE, FOOD, WALL, load_maze, parse_maze

R2 = math.sqrt(2)


@pytest.fixture(scope="module")
def field() -> GeodesicField:
    return geodesic_field(load_maze("reference"))


def angle_gap(a: float, b: float) -> float:
    return abs((a - b + math.pi) % (2 * math.pi) - math.pi)


@pytest.mark.parametrize(
    "point, distance, first_corner",
    [
        ((150, 70), math.hypot(70, 10) + 2 * 20 * R2, (80, 80)),  # start: west, a little down to the corner
        ((70, 70), math.hypot(10, 30) + 20 * R2, (60, 100)),  # social cell: down the corridor
        ((110, 30), math.hypot(30, 10) + math.hypot(20, 60) + 20 * R2, (80, 40)),  # top corridor, left way round
        ((110, 130), 70.0, (40, 130)),  # bottom corridor: straight west to the food cell's edge
        ((50, 130), 10.0, (40, 130)),
    ],
)
def test_exact_distance_and_direction_match_hand_computed_paths(field, point, distance, first_corner):
    d, a = field.exact(*point)
    assert d == pytest.approx(distance, abs=1e-9)
    expected = math.atan2(-(first_corner[1] - point[1]), first_corner[0] - point[0])
    assert angle_gap(a, expected) < 1e-9


def test_raster_lookup_agrees_with_exact_values_at_hand_checked_points(field):
    xs = torch.tensor([150.0, 70.0, 110.0, 110.0])
    ys = torch.tensor([70.0, 70.0, 30.0, 130.0])
    d = field.distance(xs, ys)
    a = field.direction(xs, ys)
    for k in range(4):
        exact_d, exact_a = field.exact(float(xs[k]), float(ys[k]))
        assert float(d[k]) == pytest.approx(exact_d, abs=1.0)  # the raster samples 0.5 units away
        assert angle_gap(float(a[k]), exact_a) < math.radians(4)


def test_food_wall_and_outside_have_defined_sentinels(field):
    xs = torch.tensor([30.0, 10.0, 90.0, -5.0, 250.0])  # food, wall, wall, outside, outside
    ys = torch.tensor([130.0, 10.0, 50.0, 70.0, 70.0])
    d = field.distance(xs, ys)
    a = field.direction(xs, ys)
    assert d[0] == 0 and torch.isnan(a[0])
    assert torch.isinf(d[1:]).all() and torch.isnan(a[1:]).all()


def test_following_the_direction_shortens_the_distance_by_the_step(field):
    # Moving 1 unit along the first leg shortens the geodesic distance by 1 unit (the path just got shorter
    # by that much); the field is also 1-Lipschitz, so no unit move shortens it by more than 1 unit.
    maze = field.maze
    rng = np.random.default_rng(3)
    points = rng.uniform([0, 0], [maze.width * CELL_SIZE, maze.height * CELL_SIZE], (2000, 2))
    cells = (points // CELL_SIZE).astype(int)
    points = points[maze.kind[cells[:, 1], cells[:, 0]] == 1]
    d, a = field.solve(points)
    unit = np.stack([np.cos(a), -np.sin(a)], axis=1)
    d_along, _ = field.solve(points + unit)
    moved = (d > 2) & np.isfinite(d_along)
    assert moved.sum() > 200
    np.testing.assert_allclose(d_along[moved], d[moved] - 1, atol=1e-6)
    for turn in np.linspace(0, 2 * math.pi, 8, endpoint=False):
        d_other, _ = field.solve(points + [math.cos(turn), -math.sin(turn)])
        assert (d_other >= d - 1 - 1e-9).all()


def test_distance_lies_between_straight_line_and_grid_path_lengths(field):
    # From every path cell centre: at least the straight-line distance to the food cell, at most the
    # 8-neighbour cell path (no wall corners cut) to the food cell's centre.
    maze = field.maze
    grid = _grid_path_lengths(maze)
    fi, fj = maze.food[0]
    for (i, j), cells in grid.items():
        if maze.cell_kind(i, j) == FOOD:
            continue
        cx, cy = (i + 0.5) * CELL_SIZE, (j + 0.5) * CELL_SIZE
        nearest = (
            min(max(cx, fi * CELL_SIZE), (fi + 1) * CELL_SIZE),
            min(max(cy, fj * CELL_SIZE), (fj + 1) * CELL_SIZE),
        )
        d, _ = field.exact(cx, cy)
        assert math.dist((cx, cy), nearest) - 1e-9 <= d <= cells * CELL_SIZE + 1e-9


def _grid_path_lengths(maze):
    """Dijkstra over cells, 8 neighbours, a diagonal only where both side cells are free (in cells)."""
    dist = {cell: 0.0 for cell in maze.food}
    heap = [(0.0, cell) for cell in maze.food]
    while heap:
        d, (i, j) = heapq.heappop(heap)
        if d > dist[(i, j)]:
            continue
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                n = (i + di, j + dj)
                if (di, dj) == (0, 0) or maze.cell_kind(*n) == WALL:
                    continue
                if di and dj and (maze.cell_kind(i + di, j) == WALL or maze.cell_kind(i, j + dj) == WALL):
                    continue
                nd = d + (R2 if di and dj else 1.0)
                if nd < dist.get(n, math.inf):
                    dist[n] = nd
                    heapq.heappush(heap, (nd, n))
    return dist


def test_walls_block_even_along_the_seam_between_two_wall_cells():
    # Row 1 is a corridor over a solid wall block; from its far end the food is reached only round the
    # block, never along the seam between the wall cells of rows 2 and 3.
    maze = parse_maze("#####\n#b..#\n#.###\n#.###\n#F..#\n#####\n", name="seam")
    field = GeodesicField(maze)
    d, a = field.exact(70, 30)  # corridor's east end
    # Around the corner (40, 40), then down the column-1 corridor (x in [20, 40]) to the food's top edge.
    assert d == pytest.approx(math.hypot(30, 10) + math.hypot(0, 40), abs=1e-9)
    assert angle_gap(a, math.atan2(-10, -30)) < 1e-9


def test_field_is_built_once_per_layout():
    a = geodesic_field(load_maze("reference"))
    b = geodesic_field(load_maze("reference"))
    assert a is b


def test_resolution_must_divide_the_cell():
    with pytest.raises(ValueError, match="resolution"):
        GeodesicField(load_maze("reference"), resolution=3.0)

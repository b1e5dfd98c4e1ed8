"""World physics and perception (docs/design.md section 2), single-agent and batched."""

import math

import numpy as np
import pytest
import torch

from rig.world.batched_world import BatchedWorld
from rig.world.gridworld import FOOD_REWARD, START_HEADING, World, feature_grid
from rig.world.maze import load_maze, parse_maze

FORWARD, LEFT, RIGHT, LEFT_FORWARD, RIGHT_FORWARD = range(5)


@pytest.fixture
def maze():
    return load_maze("reference")


def test_starts_at_centre_of_start_cell_heading_west(maze):
    world = World(maze)
    assert world.pose == (150.0, 70.0, START_HEADING) and START_HEADING == 8
    assert world.cell == maze.start == (7, 3)


def test_forward_moves_three_units_along_cos_minus_sin(maze):
    world = World(maze)
    world.step(FORWARD)  # west
    assert world.pose == pytest.approx((147.0, 70.0, 8))
    world.x, world.y, world.heading = 150.0, 70.0, 3
    world.step(LEFT_FORWARD)  # heading 4 = north: y decreases (y grows downwards)
    assert (world.x, world.y, world.heading) == pytest.approx((150.0, 67.0, 4))
    world.x, world.y, world.heading = 150.0, 70.0, 7
    world.step(RIGHT_FORWARD)  # heading 6 = north-west
    assert (world.x, world.y) == pytest.approx((150 - 3 / math.sqrt(2), 70 - 3 / math.sqrt(2)))


def test_turns_alone_do_not_move_and_wrap(maze):
    world = World(maze)
    world.heading = 15
    world.step(LEFT)
    assert world.pose == (150.0, 70.0, 0)
    world.step(RIGHT)
    assert world.pose == (150.0, 70.0, 15)


def test_move_into_wall_is_not_made_but_turn_is(maze):
    world = World(maze)
    world.x, world.heading = 158.0, 1  # the cell east, (8, 3), is wall
    reward, done = world.step(RIGHT_FORWARD)  # turns to east, then would end at x=161
    assert (world.x, world.y, world.heading) == (158.0, 70.0, 0)
    assert (reward, done) == (0.0, False)


def test_entering_food_rewards_ten_and_ends(maze):
    world = World(maze)
    world.x, world.y, world.heading = 41.0, 130.0, 8  # cell (2, 6) path, food at (1, 6) to the west
    assert world.step(FORWARD) == (FOOD_REWARD, True)
    assert world.cell == (1, 6)


def test_percept_at_start_reads_cell_centres(maze):
    world = World(maze)
    path, wall, food = world.percept().reshape(3, 8)
    # Sensors sit on cell centres for k even: ahead (west) path, left (south) wall, behind (east) wall,
    # right (north) path.
    assert (path[0], wall[2], wall[4], path[6]) == (1.0, 1.0, 1.0, 1.0)
    assert (wall[0], path[2], path[4], wall[6]) == (0.0, 0.0, 0.0, 0.0)
    np.testing.assert_allclose(path + wall + food, 1.0)


def test_percept_is_bilinear_between_centres(maze):
    world = World(maze)
    world.x, world.y, world.heading = 140.0, 70.0, 8  # ahead: x=120, halfway between (6,3) path and (5,3) path
    path, wall, _ = world.percept().reshape(3, 8)
    assert path[0] == pytest.approx(1.0)
    world.x, world.heading = 150.0, 0  # ahead at x=170, y=70: centre of wall (8, 3)
    assert world.percept()[8] == pytest.approx(1.0)
    world.x, world.y, world.heading = 150.0, 60.0, 0  # ahead (170, 60): between centres of rows 2 and 3
    path, wall, _ = world.percept().reshape(3, 8)
    assert wall[0] == pytest.approx(1.0)  # (8, 2) and (8, 3) are both wall
    world.x, world.y, world.heading = 150.0, 70.0, 6  # k=0 at 135 deg: (135.86, 55.86)
    path, wall, _ = world.percept().reshape(3, 8)
    u, v = 135.857864 / 20 - 0.5, 55.857864 / 20 - 0.5  # nodes (6,2) wall (6,3) path (7,2) path (7,3) path
    a, b = u - 6, v - 2
    assert wall[0] == pytest.approx((1 - a) * (1 - b), abs=1e-6)


def test_food_seen_and_outside_counts_as_wall():
    maze = parse_maze("bF\n", "strip")
    world = World(maze)
    world.heading = 0  # east: ahead is (30, 10), the food cell's centre
    path, wall, food = world.percept().reshape(3, 8)
    assert food[0] == 1.0
    assert wall[2] == 1.0 and wall[6] == 1.0  # above and below the one-row grid: outside = wall
    assert wall[4] == 1.0  # behind, west of column 0
    grid = feature_grid(maze)
    assert grid.shape == (3, 5, 6) and grid[1, 0, 0] == 1.0


def test_batched_world_matches_single_agents(maze):
    rng = np.random.default_rng(0)
    runs = 16
    batched = BatchedWorld(maze, runs)
    worlds = [World(maze) for _ in range(runs)]
    for _ in range(600):
        actions = rng.integers(0, 5, runs)
        results = [w.step(int(a)) for w, a in zip(worlds, actions)]
        reward, food = batched.step(torch.tensor(actions))
        percepts = batched.percept().numpy()
        for k, w in enumerate(worlds):
            assert (w.x, w.y, w.heading) == (batched.x[k].item(), batched.y[k].item(), batched.heading[k].item())
            assert results[k] == (reward[k].item(), food[k].item())
            np.testing.assert_allclose(percepts[k], w.percept(), atol=1e-12)
        if food.any():  # reset those that reached food, each on its own
            batched.reset(food)
            for k in np.nonzero(food.numpy())[0]:
                worlds[k].reset()


def test_batched_reset_only_masked_agents(maze):
    batched = BatchedWorld(maze, 3)
    batched.step(torch.tensor([0, 0, 0]))
    batched.reset(torch.tensor([False, True, False]))
    assert batched.x.tolist() == [147.0, 150.0, 147.0]

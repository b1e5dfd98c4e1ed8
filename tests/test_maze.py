"""Maze loading: the reference maze, and every refusal with its line and column."""

import logging
from pathlib import Path

import pytest

from rig.world.maze import FOOD, PATH, WALL, MazeError, load_maze, parse_maze

# the reference maze as the design first gave it: a `2` on the path at line 7, column 4 (docs/decisions.md)
VERBATIM_REFERENCE = (
    (Path(__file__).parents[1] / "rig/world/mazes/reference.txt").read_text().replace("#F....####", "#F.2..####")
)


def test_reference_maze_loads():
    maze = load_maze("reference")
    assert (maze.width, maze.height) == (10, 8)
    assert maze.start == (7, 3) and maze.social == frozenset({(3, 3)}) and maze.food == [(1, 6)]
    assert maze.cell_kind(0, 0) == WALL and maze.cell_kind(3, 6) == PATH and maze.cell_kind(1, 6) == FOOD
    assert maze.cell_kind(-1, 3) == WALL and maze.cell_kind(10, 3) == WALL  # outside is wall
    assert maze.start_pose() == (150.0, 70.0)
    assert load_maze(Path("rig/world/mazes/reference.txt")).render() == maze.render()


def test_verbatim_reference_is_refused_at_the_2():
    assert "2" in VERBATIM_REFERENCE
    with pytest.raises(MazeError, match=r"line 7, column 4: unknown character '2'"):
        parse_maze(VERBATIM_REFERENCE)


@pytest.mark.parametrize(
    "text,message",
    [
        ("#####\n#b.F#\n#.x.#\n#####\n", r"line 3, column 3: unknown character 'x'; allowed: '#' wall"),
        ("", r"the maze is empty"),
        ("\n\n  \n", r"the maze is empty"),
        ("#####\n#..F#\n#####\n", r"no start cell 'b'"),
        ("#####\n#b.F#\n#..b#\n", r"2 start cells 'b' \(line 2, column 2, line 3, column 4\); exactly one"),
        ("#####\n#b..#\n#####\n", r"no food cell 'F'"),
        ("######\n#b.#e#\n#F.###\n", r"line 2, column 5: social cell 'e' is not reachable"),
        ("######\n#b.#F#\n#..###\n", r"line 2, column 5: no food cell is reachable"),
    ],
)
def test_refusals_name_the_place(text, message):
    with pytest.raises(MazeError, match=message):
        parse_maze(text, "m")


def test_food_behind_food_does_not_count_as_reachable():
    # The walk from the start stops at food: a second food cell only reachable through the first is
    # unreachable, but one reachable food is enough.
    maze = parse_maze("#####\n#bFF#\n#####\n")
    assert len(maze.food) == 2


def test_ragged_lines_are_padded_with_wall_and_noted(caplog):
    with caplog.at_level(logging.WARNING):
        maze = parse_maze("#####\n#b.F#\n##\n", "ragged")
    assert maze.kind.shape == (3, 5) and maze.cell_kind(3, 2) == WALL
    assert maze.notes == ("ragged: line 3 has 2 cells, not 5; padded with wall",)
    assert "padded with wall" in caplog.text


def test_unknown_name_lists_known_mazes(tmp_path):
    with pytest.raises(MazeError, match=r"no maze named 'nosuch'; known: .*reference"):
        load_maze("nosuch")
    with pytest.raises(MazeError, match=r"cannot read maze file"):
        load_maze(tmp_path / "missing.txt")


def test_render_round_trips():
    text = "######\n#b.e.#\n#.##F#\n######"
    assert parse_maze(text).render() == text.splitlines()

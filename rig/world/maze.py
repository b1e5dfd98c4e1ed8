"""Maze files (docs/design.md section 2): one character a cell, rows are lines, y grows downwards.

`#` wall, `.` path, `F` food, `b` start (a path cell), `e` social cell (a path cell). Outside the grid
counts as wall. Cell (i, j) is column i, row j. Loading checks everything a run depends on and fails
with a `MazeError` naming the line and column (both from 1, as an editor shows them).
"""

from __future__ import annotations

import logging
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

CELL_SIZE = 20.0
WALL, PATH, FOOD = 0, 1, 2  # feature index of a cell: the order of the percept (path, wall, food) differs
LEGEND = {"#": "wall", ".": "path", "F": "food", "b": "start", "e": "social cell"}
MAZE_DIR = Path(__file__).with_name("mazes")


class MazeError(ValueError):
    """A maze file that cannot be used, with the place (line, column) it went wrong."""


@dataclass(frozen=True, eq=False)
class Maze:
    kind: np.ndarray  # (height, width) int8: WALL, PATH or FOOD
    start: tuple[int, int]  # (i, j)
    social: frozenset[tuple[int, int]]
    name: str = "maze"
    notes: tuple[str, ...] = field(default=())  # repairs made while loading (padding), for logs

    @property
    def height(self) -> int:
        return self.kind.shape[0]

    @property
    def width(self) -> int:
        return self.kind.shape[1]

    @property
    def food(self) -> list[tuple[int, int]]:
        rows, cols = np.nonzero(self.kind == FOOD)
        return [(int(i), int(j)) for j, i in zip(rows, cols)]

    def cell_kind(self, i: int, j: int) -> int:
        """Kind of cell (i, j); outside the grid is wall."""
        if 0 <= i < self.width and 0 <= j < self.height:
            return int(self.kind[j, i])
        return WALL

    def start_pose(self) -> tuple[float, float]:
        i, j = self.start
        return ((i + 0.5) * CELL_SIZE, (j + 0.5) * CELL_SIZE)

    def render(self) -> list[str]:
        """The maze as text lines again (start and social cells marked)."""
        chars = {WALL: "#", PATH: ".", FOOD: "F"}
        lines = [[chars[int(k)] for k in row] for row in self.kind]
        for i, j in self.social:
            lines[j][i] = "e"
        lines[self.start[1]][self.start[0]] = "b"
        return ["".join(row) for row in lines]


def parse_maze(text: str, name: str = "maze") -> Maze:
    lines = text.splitlines()
    while lines and not lines[-1].strip():
        lines.pop()
    if not lines:
        raise MazeError(f"{name}: the maze is empty")
    width = max(len(line) for line in lines)
    notes = []
    kind = np.full((len(lines), width), WALL, dtype=np.int8)
    starts, social = [], set()
    for j, line in enumerate(lines):
        if len(line) < width:
            notes.append(f"{name}: line {j + 1} has {len(line)} cells, not {width}; padded with wall")
        for i, ch in enumerate(line):
            if ch not in LEGEND:
                raise MazeError(
                    f"{name}: line {j + 1}, column {i + 1}: unknown character {ch!r}; "
                    f"allowed: {', '.join(f'{c!r} {w}' for c, w in LEGEND.items())}"
                )
            if ch == "#":
                continue
            kind[j, i] = FOOD if ch == "F" else PATH
            if ch == "b":
                starts.append((i, j))
            elif ch == "e":
                social.add((i, j))
    if not starts:
        raise MazeError(f"{name}: no start cell 'b'")
    if len(starts) > 1:
        places = ", ".join(f"line {j + 1}, column {i + 1}" for i, j in starts)
        raise MazeError(f"{name}: {len(starts)} start cells 'b' ({places}); exactly one is allowed")
    if not (kind == FOOD).any():
        raise MazeError(f"{name}: no food cell 'F'")
    maze = Maze(kind, starts[0], frozenset(social), name, tuple(notes))
    reachable = reachable_cells(maze)
    for i, j in sorted(social):
        if (i, j) not in reachable:
            raise MazeError(f"{name}: line {j + 1}, column {i + 1}: social cell 'e' is not reachable from the start")
    if not any(cell in reachable for cell in maze.food):
        i, j = maze.food[0]
        raise MazeError(f"{name}: line {j + 1}, column {i + 1}: no food cell is reachable from the start")
    for note in notes:
        log.warning(note)
    return maze


def reachable_cells(maze: Maze) -> set[tuple[int, int]]:
    """Non-wall cells 4-connected to the start (food cells end the walk but are included)."""
    seen = {maze.start}
    queue = deque([maze.start])
    while queue:
        i, j = queue.popleft()
        if maze.cell_kind(i, j) == FOOD:
            continue
        for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            n = (i + di, j + dj)
            if n not in seen and maze.cell_kind(*n) != WALL:
                seen.add(n)
                queue.append(n)
    return seen


def load_maze(name_or_path: str | Path = "reference") -> Maze:
    """A maze by name (a file under rig/world/mazes, without .txt) or by path."""
    p = Path(name_or_path)
    if not p.suffix and not p.exists():
        p = MAZE_DIR / f"{name_or_path}.txt"
        if not p.is_file():
            known = sorted(f.stem for f in MAZE_DIR.glob("*.txt"))
            raise MazeError(f"no maze named {name_or_path!r}; known: {', '.join(known)} (or give a file path)")
    try:
        text = p.read_text()
    except OSError as e:
        raise MazeError(f"cannot read maze file {p}: {e}") from e
    except UnicodeDecodeError as e:
        raise MazeError(f"maze file {p} is not a text file ({e.reason} at byte {e.start})") from e
    return parse_maze(text, name=p.stem if p.parent == MAZE_DIR else str(p))

"""The maze as coloured text with the agent drawn as a heading arrow at its position.

Each 20 x 20 cell is CELL_COLUMNS characters wide and CELL_ROWS lines tall, so the arrow moves inside a
cell as the agent's real-valued position does (4 x 2 sub-positions per cell). A small terminal draws the
maze at SMALL_CELL (2 x 1) instead, so that the curve and the process list still fit beside it.
"""

from __future__ import annotations

from rich.style import Style
from rich.text import Text

from rig.messages import AgentStep
from rig.world.maze import CELL_SIZE, FOOD, WALL, Maze

CELL_COLUMNS, CELL_ROWS = 4, 2
SMALL_CELL = (2, 1)
# heading h points at 2*pi*h/16 counter-clockwise with y growing downwards: h=0 east, h=4 north
ARROWS = ("→", "↗", "↑", "↖", "←", "↙", "↓", "↘")

WALL_STYLE = Style(color="grey35", bgcolor="grey35")
PATH_STYLE = Style(bgcolor="grey11")
FOOD_STYLE = Style(color="black", bgcolor="green4", bold=True)
SOCIAL_STYLE = Style(color="black", bgcolor="dark_goldenrod")
SOCIAL_PACED_STYLE = Style(color="black", bgcolor="bright_yellow", bold=True)
START_STYLE = Style(color="grey50", bgcolor="grey11")
AGENT_STYLE = Style(color="bright_red", bold=True)


def arrow(heading: int) -> str:
    return ARROWS[round((heading % 16) / 2) % 8]


def agent_place(step: AgentStep, cell: tuple[int, int] = (CELL_COLUMNS, CELL_ROWS)) -> tuple[int, int]:
    """(column, line) of the agent in the rendered text."""
    column = int(step.x / CELL_SIZE * cell[0])
    line = int(step.y / CELL_SIZE * cell[1])
    return column, line


def render_maze(
    maze: Maze, step: AgentStep | None, *, stale: bool = False, cell: tuple[int, int] = (CELL_COLUMNS, CELL_ROWS)
) -> Text:
    """The maze, the social cell highlighted (brighter while the agent is paced), the agent if known.

    `cell` is (characters, lines) per maze cell."""
    columns, rows = cell
    paced = step is not None and step.paced and not stale
    place = agent_place(step, cell) if step is not None else None
    text = Text(no_wrap=True, overflow="crop")
    for line in range(maze.height * rows):
        j = line // rows
        for column in range(maze.width * columns):
            i = column // columns
            char, style = _cell_char(maze, i, j, column % columns, line % rows, paced)
            if place == (column, line):
                char = arrow(step.heading)
                style = style + (AGENT_STYLE if not stale else Style(color="grey50"))
            text.append(char, style)
        if line + 1 < maze.height * rows:
            text.append("\n")
    return text


def _cell_char(maze: Maze, i: int, j: int, sub_column: int, sub_line: int, paced: bool) -> tuple[str, Style]:
    kind = maze.cell_kind(i, j)
    label = sub_line == 0 and sub_column == 0
    if kind == WALL:
        return "█", WALL_STYLE
    if kind == FOOD:
        return ("F" if label else " "), FOOD_STYLE
    if (i, j) in maze.social:
        return ("e" if label else " "), SOCIAL_PACED_STYLE if paced else SOCIAL_STYLE
    if (i, j) == maze.start:
        return ("b" if label else " "), START_STYLE
    return " ", PATH_STYLE

"""Which conditions a participant does, in which order.

A study's schedule is a list of slots; each slot is the conditions one participant does, in order:

- within: the rows of a balanced Latin square (Williams 1949), repeated: each condition comes first
  equally often and, over a complete square, each condition follows every other equally often (first-order
  carry-over balanced). k even: k rows; k odd: 2k rows (the square and its mirror).
- between: permuted blocks: each block of k slots is the k conditions in a random order (seeded by
  study.seed and the block), so after every complete block each condition has the same number of people.

A new participant takes the first slot no active participant holds: a withdrawn participant's slot is
given to the next one enrolled, which keeps the design balanced.
"""

from __future__ import annotations

import random


def williams_rows(k: int) -> list[list[int]]:
    """A balanced Latin square of k conditions (0..k-1) as rows of orders."""
    if k < 1:
        return []
    first, low, high = [0], 1, k - 1
    for j in range(1, k):  # 0, 1, k-1, 2, k-2, ...
        if j % 2:
            first.append(low)
            low += 1
        else:
            first.append(high)
            high -= 1
    rows = [[(c + r) % k for c in first] for r in range(k)]
    if k % 2:
        rows += [list(reversed(row)) for row in rows]
    return rows


def schedule(design: str, conditions: tuple[str, ...], seed: int, slots: int) -> list[tuple[str, ...]]:
    """The first `slots` slots of a study's schedule (see the module doc)."""
    k = len(conditions)
    out: list[tuple[str, ...]] = []
    if design == "within":
        rows = williams_rows(k)
        while len(out) < slots:
            out += [tuple(conditions[i] for i in row) for row in rows]
    else:
        block = 0
        while len(out) < slots:
            order = list(conditions)
            random.Random(f"{seed}-block-{block}").shuffle(order)  # a string seed: stable across versions
            out += [(c,) for c in order]
            block += 1
    return out[:slots]


def complete_unit(design: str, k: int) -> int:
    """Participants per complete counterbalancing unit (a Latin square, or a block)."""
    return len(williams_rows(k)) if design == "within" else k


def next_slot(held: set[int]) -> int:
    """The first slot no active participant holds."""
    slot = 0
    while slot in held:
        slot += 1
    return slot

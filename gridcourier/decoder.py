"""Direction array -> robot moves, from the robot's heading (the paper's Algorithm 1, corrected).

With ``D = previous - next`` (direction codes 0 LEFT, 1 UP, 2 RIGHT, 3 DOWN)::

    D          move                       prev \\ next   LEFT   UP     RIGHT  DOWN
    0          FORWARD                    LEFT          F      R+F    U+F    L+F
    -1 or 3    RIGHT, then FORWARD        UP            L+F    F      R+F    U+F
    1 or -3    LEFT, then FORWARD         RIGHT         U+F    L+F    F      R+F
    +2 or -2   U-TURN, then FORWARD       DOWN          R+F    U+F    L+F    F

The paper's loop compared each direction with the one after it, so it never emitted a move for
the first direction and read one past the end of the array. Here the first comparison is with the
robot's current heading, and each direction yields exactly its own moves.
"""

from __future__ import annotations

import enum
from collections.abc import Iterable
from dataclasses import dataclass

from gridcourier.grid import Direction


class Move(enum.Enum):
    """What the robot does: a quarter turn, a half turn, or one cell forward."""

    FORWARD = "FORWARD"
    RIGHT = "RIGHT"
    LEFT = "LEFT"
    U_TURN = "U-TURN"


def turn_for(previous: Direction, nxt: Direction) -> Move | None:
    """The turn that takes heading ``previous`` to ``nxt``, None when no turn is needed."""
    d = int(previous) - int(nxt)
    if d == 0:
        return None
    if d in (-1, 3):
        return Move.RIGHT
    if d in (1, -3):
        return Move.LEFT
    return Move.U_TURN


def heading_after(heading: Direction, move: Move) -> Direction:
    """The heading after ``move`` (a right turn goes LEFT -> UP -> RIGHT -> DOWN -> LEFT)."""
    if move is Move.RIGHT:
        return Direction((int(heading) + 1) % 4)
    if move is Move.LEFT:
        return Direction((int(heading) - 1) % 4)
    if move is Move.U_TURN:
        return Direction((int(heading) + 2) % 4)
    return heading


@dataclass(frozen=True)
class Step:
    """One decoded move and the index of the plan direction it belongs to."""

    move: Move
    index: int


def decode_steps(directions: Iterable[int], heading: Direction) -> list[Step]:
    """Decode ``directions`` from ``heading`` into moves tagged with their direction's index."""
    steps: list[Step] = []
    current = heading
    for i, code in enumerate(directions):
        nxt = Direction(code)
        turn = turn_for(current, nxt)
        if turn is not None:
            steps.append(Step(turn, i))
        steps.append(Step(Move.FORWARD, i))
        current = nxt
    return steps


def decode(directions: Iterable[int], heading: Direction) -> list[Move]:
    """Decode ``directions`` from ``heading`` into FORWARD / RIGHT / LEFT / U-TURN moves."""
    return [s.move for s in decode_steps(directions, heading)]

"""A light robot for fleet simulation, the occupancy check, and the delay model, all tick by tick.

A :class:`KinematicRobot` drives what it was released, one action a tick: a quarter turn
(``quarter_turn_ticks`` ticks), a move (``move_start`` and, ``move_ticks`` later, ``move_done``),
or nothing while it is delayed or has nothing released. Delays come the League of Robot Runners'
way: each tick, a robot not already delayed is delayed with probability ``p`` for 1 to
``max_ticks`` ticks.

:class:`Occupancy` is the check, rebuilt from the move events alone: a robot holds its cell, and
from ``move_start`` to ``move_done`` both cells of its move; no two robots may hold one cell.
"""

from __future__ import annotations

import random
from collections import deque
from dataclasses import dataclass

from gridcourier.errors import FleetError

#: What a robot reports: ("move_start", move, src, dst) or ("move_done", move, cell, cell).
Event = tuple[str, int, int, int]


@dataclass(frozen=True, kw_only=True)
class Delays:
    """Random delays, the League of Robot Runners 2026 way."""

    p: float = 0.0
    """each tick, the chance a robot not delayed already is delayed"""
    max_ticks: int = 1
    """a delay lasts 1 to this many ticks, uniformly"""

    def __post_init__(self) -> None:
        if not 0.0 <= self.p <= 1.0:
            raise FleetError(f"delay probability must be in [0, 1], got {self.p}")
        if not 1 <= self.max_ticks <= 1_000_000:
            raise FleetError(f"the longest delay must be 1 to 1,000,000 ticks, got {self.max_ticks}")


class KinematicRobot:
    """A robot that drives its released moves, a tick at a time (pure: events come back)."""

    def __init__(self, cell: int, heading: int, *, heading_of: dict[tuple[int, int], int],
                 quarter_turn_ticks: int = 1, move_ticks: int = 1) -> None:
        self.cell = cell
        self.heading = heading
        self.heading_of = heading_of
        """(src, dst) -> the heading that move needs"""
        self.quarter_turn_ticks = quarter_turn_ticks
        self.move_ticks = move_ticks
        self.released: deque[tuple[int, int]] = deque()
        """(move number, target cell) released and not yet started"""
        self.next_seq = 0
        self.delay_left = 0
        self.busy_left = 0
        self.moving: tuple[int, int, int] | None = None
        self.halted = False
        """stopped for good (a failure the simulation injects)"""

    def release(self, first: int, cells: list[int]) -> int:
        """Moves ``first``, ``first + 1``, ... go to ``cells``; a repeat of known ones is ignored,
        and so is a move that does not lead on from the last (the robot drives only a path it
        can). How many moves were new."""
        known = self.next_seq + len(self.released) + (1 if self.moving else 0)
        end = self.released[-1][1] if self.released else self.moving[2] if self.moving else self.cell
        added = 0
        for seq, cell in enumerate(cells, start=first):
            if seq < known:
                continue
            if seq > known or (end, cell) not in self.heading_of:
                break
            self.released.append((seq, cell))
            known, end, added = known + 1, cell, added + 1
        return added

    def tick(self, delays: Delays, rng: random.Random) -> list[Event]:
        """One tick: the events it produced, in order."""
        if self.halted:
            return []
        if self.delay_left > 0:
            self.delay_left -= 1
            return []
        if delays.p > 0 and rng.random() < delays.p:
            self.delay_left = rng.randint(1, delays.max_ticks) - 1
            return []
        events: list[Event] = []
        if self.moving is None and self.busy_left == 0:
            if not self.released:
                return []
            seq, dst = self.released[0]
            want = self.heading_of[(self.cell, dst)]
            if want != self.heading:
                diff = (want - self.heading) % 4
                self.heading = (self.heading + (3 if diff == 3 else 1)) % 4
                self.busy_left = self.quarter_turn_ticks
            else:
                self.released.popleft()
                self.moving = (seq, self.cell, dst)
                self.busy_left = self.move_ticks
                events.append(("move_start", seq, self.cell, dst))
        if self.busy_left > 0:
            self.busy_left -= 1
        if self.busy_left == 0 and self.moving is not None:
            seq, _, dst = self.moving
            self.moving = None
            self.cell = dst
            self.next_seq = seq + 1
            events.append(("move_done", seq, dst, dst))
        return events


class Occupancy:
    """Who holds which cell, rebuilt from move events; counts every breach of the rule."""

    def __init__(self) -> None:
        self.holder: dict[int, str] = {}
        self.moving: dict[str, tuple[int, int]] = {}
        self.at: dict[str, int] = {}
        self.collisions: list[str] = []

    def place(self, robot: str, cell: int) -> None:
        """``robot`` stands on ``cell`` (from its state, as it joins)."""
        self._take(robot, cell)
        self.at[robot] = cell

    def start(self, robot: str, src: int, dst: int) -> None:
        if self.at.get(robot) != src:
            self.collisions.append(f"{robot} started from {src}, but stands on {self.at.get(robot)}")
        self.moving[robot] = (src, dst)
        self._take(robot, dst)

    def done(self, robot: str, cell: int) -> None:
        move = self.moving.pop(robot, None)
        if move is None or move[1] != cell:
            self.collisions.append(f"{robot} finished at {cell} without starting there")
            return
        if self.holder.get(move[0]) == robot:
            del self.holder[move[0]]
        self.at[robot] = cell

    def _take(self, robot: str, cell: int) -> None:
        other = self.holder.get(cell)
        if other is not None and other != robot:
            self.collisions.append(f"{robot} and {other} both hold cell {cell}")
        self.holder[cell] = robot

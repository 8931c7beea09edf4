"""The robot's pose: a position in cells and a heading, and the headings of the four directions.

The robot reports its estimate of it (:mod:`runtime.motion.fusion`), not the truth (the simulator knows
the truth, the controller does not). Units: cells for position, radians for heading, with the same
frame as :mod:`runtime.hardware.sim` (x = column, y = row, 0 rad facing RIGHT, a right turn increases it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from gridcourier.grid import Cell, Direction

HEADING_RAD = {Direction.RIGHT: 0.0, Direction.DOWN: math.pi / 2, Direction.LEFT: math.pi,
               Direction.UP: -math.pi / 2}


@dataclass(frozen=True)
class Pose:
    """A position in cells and a heading in radians."""

    x: float
    y: float
    heading_rad: float

    @classmethod
    def at(cls, cell: Cell, heading: Direction) -> Pose:
        """The pose at the centre of ``cell`` facing ``heading``."""
        return cls(cell[1] + 0.5, cell[0] + 0.5, HEADING_RAD[heading])

    def cell(self) -> Cell:
        """The cell the pose lies in."""
        return (math.floor(self.y), math.floor(self.x))

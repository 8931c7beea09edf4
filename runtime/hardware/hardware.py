"""The one small interface between the controller and a robot, real or simulated.

Duties are signed fractions of full PWM: ``+1`` full forward, ``-1`` full reverse. Encoders are
single-channel slotted disks, so they count edges but cannot tell direction; the controller
knows the sign it commanded.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass
from typing import Protocol

from gridcourier.errors import GridcourierError


class HardwareError(GridcourierError, RuntimeError):
    """The robot's hardware (or its daemon) failed; motors must be considered unsafe."""


@dataclass(frozen=True)
class EncoderReading:
    """Cumulative edge counts of both wheels and the time of each side's latest edge."""

    left_ticks: int
    right_ticks: int
    left_edge_s: float | None
    """Clock time of the last left edge, None before the first."""
    right_edge_s: float | None
    """Clock time of the last right edge, None before the first."""


@dataclass(frozen=True)
class LineEdge:
    """One edge of a grid-line sensor's output, stamped on the control clock."""

    sensor: int
    """0: the left sensor, 1: the right one."""
    level: int
    """1: the sensor now sees a line (tape), 0: plain floor again."""
    t: float
    """Clock time of the edge."""


@dataclass(frozen=True)
class RangeReading:
    """A range sensor's newest distance, stamped on the control clock."""

    sensor: int
    """0: the front sensor, 1: the left one, 2: the right one."""
    metres: float
    """From the sensor to what it sees; ``math.inf`` when nothing is within its range."""
    t: float
    """Clock time of the ranging."""


class Clock(Protocol):
    """Time for the control loop: real, or simulated so tests run faster than real time."""

    def now(self) -> float:
        """Seconds on this clock."""
        ...

    async def sleep_until(self, deadline: float) -> None:
        """Return once the clock reads ``deadline`` or later."""
        ...


async def sleep_or_wake(clock: Clock, deadline: float, wake: asyncio.Event) -> None:
    """Until ``deadline`` on ``clock``, or until ``wake`` is set, whichever comes first."""
    sleeper = asyncio.ensure_future(clock.sleep_until(deadline))
    waker = asyncio.ensure_future(wake.wait())
    try:
        await asyncio.wait({sleeper, waker}, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for task in (sleeper, waker):
            task.cancel()
        await asyncio.gather(sleeper, waker, return_exceptions=True)


class Hardware(Protocol):
    """Motors, encoders and the optional heading and line sensors of a skid-steer robot."""

    def set_duty(self, left: float, right: float) -> None:
        """Drive each side at a signed duty in [-1, 1]."""
        ...

    def stop(self) -> None:
        """Zero both sides' duty now (safe to call at any time, repeatedly)."""
        ...

    def read_encoders(self) -> EncoderReading:
        """The encoders' counts so far."""
        ...

    def read_gyro(self) -> float | None:
        """The yaw rate in rad/s, clockwise positive (the heading's sense), bias included: the
        robot estimates the bias itself. None when no gyro is configured."""
        ...

    def read_lines(self) -> list[LineEdge]:
        """The grid-line sensors' edges since the last call, oldest first ([] when none wired)."""
        ...

    def read_ranges(self) -> list[RangeReading]:
        """Each range sensor's newest reading ([] when none are wired); a reading repeats until
        the sensor's next ranging (its ``t`` says when it was taken)."""
        ...

    def estop_pressed(self) -> bool:
        """Whether the hardware e-stop input reads pressed (a cut wire reads pressed too); False
        when none is wired. Cheap: the control loop asks every period."""
        ...

    def close(self) -> None:
        """Stop the motors and release the hardware."""
        ...

"""Calibration from the encoders: the deadband, the top speed, ticks per cell and per turn.

::

    deadband,    each side alone at 35, 50, 65 and 80% duty: the speeds lie on a line, which
    top speed    crosses zero speed at the deadband and reaches full duty at the top speed
    cell         the robot's own controller drives 3 cells straight; ticks against the distance
                 the observer measured (a tape on the floor; the simulator's true pose)
    turn         8 quarter turns in place (two whole turns); ticks against the angle measured
    gyro         (where one is configured) its offset standing still, then its rate integrated
                 over those turns: the angle it saw against the angle measured is its sensitivity

Nothing here is believed from the configuration but the first guess the controller drives with;
what the observer measures is what counts. Time comes from the clock passed in, so on the
simulator the whole procedure runs in simulated time.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Protocol

from gridcourier.decoder import Move, heading_after
from gridcourier.grid import Direction, step
from gridcourier.runtime.config import DriveConfig
from gridcourier.runtime.hardware.hardware import Clock, Hardware, HardwareError
from gridcourier.runtime.motion.control import DriveController
from gridcourier.runtime.motion.odometry import Pose


class Observer(Protocol):
    """Whoever watches the robot: the operator (prompted), or the simulator's true pose."""

    def mark(self) -> None:
        """Remember where the robot is now."""
        ...

    def distance_cells(self) -> float | None:
        """How far it went since the mark, in cells (None: not measured)."""
        ...

    def turned_degrees(self) -> float | None:
        """How far it turned since the mark, degrees, right turns positive (None: not measured)."""
        ...

    def wheel_direction(self, side: int) -> str | None:
        """``forward``, ``backward`` or ``still`` for wheel ``side`` since the mark (None: not seen)."""
        ...


Say = Callable[[str], None]


@dataclass(frozen=True)
class Calibration:
    """What was measured, per side where the sides differ."""

    deadband: tuple[float, float]
    full_duty_ticks_s: tuple[float, float]
    ticks_per_cell: float | None
    ticks_per_turn: float | None
    gyro_scale: float | None = None
    """``[sensors] gyro_scale``: the gyro's sensitivity correction, where a gyro was measured."""

    def sensor_values(self) -> dict[str, float]:
        """The ``[sensors]`` keys to write."""
        return {} if self.gyro_scale is None else {"gyro_scale": round(self.gyro_scale, 5)}

    def drive_values(self) -> dict[str, float]:
        """The ``[drive]`` keys to write: a right-side value only where it differs by over 3%."""
        values: dict[str, float] = {
            "deadband": round(self.deadband[0], 3),
            "full_duty_ticks_s": round(self.full_duty_ticks_s[0], 1),
        }
        if abs(self.deadband[1] - self.deadband[0]) > 0.03 * max(self.deadband[0], 0.01):
            values["deadband_right"] = round(self.deadband[1], 3)
        if abs(self.full_duty_ticks_s[1] - self.full_duty_ticks_s[0]) > 0.03 * self.full_duty_ticks_s[0]:
            values["full_duty_ticks_s_right"] = round(self.full_duty_ticks_s[1], 1)
        if self.ticks_per_cell is not None:
            values["ticks_per_cell"] = round(self.ticks_per_cell, 2)
        if self.ticks_per_turn is not None:
            values["ticks_per_turn"] = round(self.ticks_per_turn, 2)
        return values


def ticks_of(hw: Hardware) -> tuple[int, int]:
    """Both encoders' counts now."""
    r = hw.read_encoders()
    return r.left_ticks, r.right_ticks


async def hold(clock: Clock, seconds: float, step_s: float = 0.01) -> None:
    """Let ``seconds`` pass on ``clock`` (in small steps, so a simulated robot keeps up)."""
    end = clock.now() + seconds
    while clock.now() < end:
        await clock.sleep_until(min(end, clock.now() + step_s))


async def measure_side(hw: Hardware, clock: Clock, side: int,
                       duties: tuple[float, ...] = (0.35, 0.5, 0.65, 0.8), *, settle_s: float = 0.4,
                       window_s: float = 0.6) -> tuple[float, float]:
    """``(deadband, ticks/s at full duty)`` of one side, from its steady speed at a few duties.

    The speed is near linear in the duty above the deadband, so a straight line through the
    measured points crosses zero speed at the deadband and reaches full duty at the top speed.
    (Ramping up until the first tick would read the deadband late: at a duty just above it the
    wheel turns too slowly to tick within a step.) The other side stays still: the robot pivots.
    """
    points: list[tuple[float, float]] = []
    try:
        for duty in duties:
            hw.set_duty(*((duty, 0.0) if side == 0 else (0.0, duty)))
            await hold(clock, settle_s)
            before, t0 = ticks_of(hw)[side], clock.now()
            await hold(clock, window_s)
            points.append((duty, (ticks_of(hw)[side] - before) / (clock.now() - t0)))
    finally:
        hw.stop()
        await hold(clock, 0.8)  # let the wheel stop before the next measurement
    n = len(points)
    mean_d = sum(d for d, _ in points) / n
    mean_v = sum(v for _, v in points) / n
    spread = sum((d - mean_d) ** 2 for d, _ in points)
    slope = sum((d - mean_d) * (v - mean_v) for d, v in points) / spread
    if slope <= 0:
        return 1.0, 0.0  # the wheel did not turn faster with more duty: nothing turns it
    deadband = mean_d - mean_v / slope
    return min(max(deadband, 0.0), 0.95), slope * (1.0 - max(deadband, 0.0))


async def _run(controller: DriveController, moves: list[Move], heading: Direction) -> None:
    """Run ``moves`` through the controller's own loop; the motors stop however it ends."""
    loop_task = asyncio.create_task(controller.run())
    try:
        cell, facing = (0, 0), heading  # cells of a grid of the controller's own, from its start
        for move in moves:
            if move is Move.FORWARD:
                cell = step(cell, facing)
            else:
                facing = heading_after(facing, move)
            await controller.execute(move, Pose.at(cell, facing))
    finally:
        loop_task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await loop_task
        controller.hw.stop()


async def _mean_ticks(hw: Hardware, clock: Clock, config: DriveConfig, observer: Observer,
                      moves: list[Move]) -> float:
    """Drive ``moves`` with the robot's own controller from an observer's mark; the mean of the
    two wheels' ticks, counted once the wheels have stopped."""
    observer.mark()
    before = ticks_of(hw)
    await _run(DriveController(hw, clock, config), moves, Direction.RIGHT)
    await hold(clock, 0.5)
    after = ticks_of(hw)
    return ((after[0] - before[0]) + (after[1] - before[1])) / 2


async def measure_cell(hw: Hardware, clock: Clock, config: DriveConfig, observer: Observer,
                       cells: int = 3) -> float | None:
    """Ticks per cell: the controller drives ``cells`` cells straight; the observer measures."""
    ticks = await _mean_ticks(hw, clock, config, observer, [Move.FORWARD] * cells)
    travelled = observer.distance_cells()
    if travelled is None or travelled <= 0.1:
        return None
    return ticks / travelled


async def measure_turn(hw: Hardware, clock: Clock, config: DriveConfig, observer: Observer, quarters: int = 8,
                       gyro_scale: float | None = None) -> tuple[float | None, float | None]:
    """Ticks per 90 degrees: ``quarters`` right spins in place; the observer measures the angle.
    With ``gyro_scale`` (the configured correction) the gyro is integrated meanwhile, and the
    corrected ``gyro_scale`` comes back too (else None)."""
    spin = replace(config, turn_mode="spin")
    if gyro_scale is None:
        ticks = await _mean_ticks(hw, clock, spin, observer, [Move.RIGHT] * quarters)
        seen = None
    else:
        offset = await gyro_offset(hw, clock, 3.0, 1.0 / config.loop_hz)
        integral = [0.0]
        reader = asyncio.create_task(integrate_gyro(hw, clock, offset, 1.0 / config.loop_hz, integral))
        try:
            ticks = await _mean_ticks(hw, clock, spin, observer, [Move.RIGHT] * quarters)
        finally:
            reader.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await reader
        seen = math.degrees(integral[0])
    turned = observer.turned_degrees()
    if turned is None or abs(turned) < 45:
        return None, None
    scale = None
    if gyro_scale is not None and seen is not None and abs(seen) >= 45:
        scale = gyro_scale * turned / seen
    return ticks * 90.0 / abs(turned), scale


async def gyro_offset(hw: Hardware, clock: Clock, seconds: float, period_s: float) -> float:
    """The gyro's mean reading standing still for ``seconds`` (its zero-rate offset), rad/s."""
    readings = []
    end = clock.now() + seconds
    while clock.now() < end:
        await clock.sleep_until(clock.now() + period_s)
        rate = hw.read_gyro()
        if rate is None:
            raise HardwareError("no gyro answers: [sensors] gyro is set, but the backend has none")
        readings.append(rate)
    return sum(readings) / len(readings)


async def integrate_gyro(hw: Hardware, clock: Clock, offset: float, period_s: float,
                          integral: list[float]) -> None:
    """Add the gyro's rate, less ``offset``, times the time between readings into ``integral[0]``."""
    last = clock.now()
    while True:
        await clock.sleep_until(last + period_s)
        now = clock.now()
        rate = hw.read_gyro()
        if rate is not None:
            integral[0] += (rate - offset) * (now - last)
        last = now


async def calibrate(hw: Hardware, clock: Clock, config: DriveConfig, observer: Observer | None,
                    say: Say = lambda _: None, gyro_scale: float | None = None) -> Calibration:
    """The whole procedure; the cell and turn need an observer (else they stay unmeasured).
    ``gyro_scale``: the configured gyro's sensitivity correction, to measure it too (None: no gyro)."""
    say("left side alone at 35-80% duty (the robot pivots on its right wheel)")
    left = await measure_side(hw, clock, 0)
    say("right side alone")
    right = await measure_side(hw, clock, 1)
    for name, (_, top) in (("left", left), ("right", right)):
        if top <= 0:
            raise HardwareError(f"the {name} wheel's encoder gave no edges at 35-80% duty: nothing to "
                                "calibrate from (check the wiring: gridcourier doctor)")
    # the controller drives the rest with what was just measured (a far better feedforward)
    measured = replace(config, deadband=left[0], deadband_right=right[0], full_duty_ticks_s=left[1],
                       full_duty_ticks_s_right=right[1])
    cell = turn = scale = None
    if observer is not None:
        say("straight: 3 cells forward")
        cell = await measure_cell(hw, clock, measured, observer)
        if cell is not None:
            measured = replace(measured, ticks_per_cell=cell)
        if gyro_scale is not None:
            say("the gyro: standing still for its offset (3 s)")
        say("turns: 8 quarter turns to the right, in place (two whole turns)")
        turn, scale = await measure_turn(hw, clock, measured, observer, gyro_scale=gyro_scale)
    return Calibration((left[0], right[0]), (left[1], right[1]), cell, turn, scale)


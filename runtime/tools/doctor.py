"""The wiring self-test: each motor briefly each way, and what the encoders (and an observer) saw.

::

    left motor forward (0.5 s)   expected: the left wheel turns forward, the left encoder ticks,
    left motor reverse           the right encoder stays still
    right motor forward, reverse the same for the right side
    e-stop input                 reads released (a pressed button or a cut wire reads pressed)
    gyro (where configured)      answers standing still within its datasheet's offset, and sees
                                 the left motor's pulse turn the robot clockwise (a right turn)
    range sensors (configured)   each gives fresh distances standing still (half a second)

The encoders are single-channel: they count edges in either direction, so a wheel turning the
wrong way is seen by the observer (the operator, asked; the simulator's true wheels), not by the
encoders. The checks read together name the fault:

    | the wheel      | its encoder | the other encoder | fault                              |
    |----------------|-------------|-------------------|------------------------------------|
    | turns backward | ticks       | still             | that motor's leads are swapped     |
    | turns          | still       | ticks             | the encoders are swapped           |
    | turns          | still       | still             | that encoder is dead or unwired    |
    | still          | still       | still             | that motor is disconnected         |
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import statistics
from dataclasses import dataclass

from gridcourier.runtime.config import RANGE_NAMES
from gridcourier.runtime.hardware.hardware import Clock, Hardware, HardwareError
from gridcourier.runtime.tools.calibrate import Observer, Say, gyro_offset, hold, integrate_gyro, ticks_of

SIDES = ("left", "right")

#: Edges a turning wheel gives in the test's half second, at least.
MIN_TICKS = 5
#: The largest zero-rate offset a working MPU-6050 reads standing still (its datasheet: 20), deg/s.
MAX_OFFSET_DPS = 25.0
#: A turn the gyro must see in the left motor's pulse to call its sense, degrees.
MIN_TURN_DEG = 2.0
#: Fresh readings each range sensor must give in the half second it is watched (it ranges at
#: the control loop's 50 Hz on a Pi, 30 Hz in the simulator).
MIN_RANGINGS = 5


@dataclass(frozen=True)
class Check:
    """One line of the report."""

    check: str
    expected: str
    seen: str
    ok: bool

    def to_dict(self) -> dict[str, object]:
        """As ``doctor --json`` prints it."""
        return {"check": self.check, "expected": self.expected, "seen": self.seen, "ok": self.ok}


@dataclass(frozen=True)
class Report:
    """Every check, and what the failures mean."""

    checks: list[Check]
    diagnosis: list[str]

    @property
    def ok(self) -> bool:
        """Whether every check passed."""
        return all(c.ok for c in self.checks)


async def _pulse(hw: Hardware, clock: Clock, side: int, duty: float, observer: Observer | None,
                 seconds: float, gyro_offset_rad_s: float | None = None
                 ) -> tuple[tuple[int, int], str | None, float | None]:
    """Run one side at ``duty`` for ``seconds``; the edges each encoder gave, the wheel's way,
    and (with the gyro's offset) the degrees the gyro saw the robot turn, clockwise positive."""
    if observer is not None:
        observer.mark()
    before = ticks_of(hw)
    integral = [0.0]
    reader = None
    if gyro_offset_rad_s is not None:
        reader = asyncio.create_task(integrate_gyro(hw, clock, gyro_offset_rad_s, 0.02, integral))
    try:
        hw.set_duty(*((duty, 0.0) if side == 0 else (0.0, duty)))
        await hold(clock, seconds)
    finally:
        hw.stop()
        try:
            await hold(clock, 0.4)
        finally:
            if reader is not None:
                reader.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await reader
    after = ticks_of(hw)
    way = observer.wheel_direction(side) if observer is not None else None
    turned = math.degrees(integral[0]) if reader is not None else None
    return (after[0] - before[0], after[1] - before[1]), way, turned


async def doctor(hw: Hardware, clock: Clock, observer: Observer | None, *, estop_wired: bool,
                 say: Say = lambda _: None, duty: float = 0.6, seconds: float = 0.5,
                 gyro: bool = False, ranges: bool = False) -> Report:
    """Run the self-test; the motors are stopped after each pulse and however it ends. ``gyro``,
    ``ranges``: they are configured, and are checked too."""
    checks: list[Check] = []
    diagnosis: list[str] = []
    if ranges:
        say("the range sensors, standing still (0.5 s)")
        for name, check in zip(RANGE_NAMES, await _ranges_still(hw, clock), strict=True):
            checks.append(check)
            if not check.ok:
                diagnosis.append(f"the {name} range sensor gives no fresh distances: "
                                 "its lens covered, or it stopped ranging (power it off and on)")
    offset = None
    if gyro:
        say("the gyro, standing still (1 s)")
        offset, check = await _gyro_still(hw, clock)
        checks.append(check)
        if not check.ok:
            diagnosis.append("the gyro reads a turn while the robot stands still: not an MPU-6050's "
                             "offset (a damaged chip, or the robot was moving)")
    for side, name in enumerate(SIDES):
        other = 1 - side
        for sign, way_name in ((1, "forward"), (-1, "reverse")):
            say(f"{name} motor {way_name} for {seconds:g} s")
            sense = offset if (side, sign) == (0, 1) else None  # the left pulse turns it right
            ticks, way, turned = await _pulse(hw, clock, side, sign * duty, observer, seconds, sense)
            if turned is not None:
                # a wheel seen turning backward (swapped leads) turns the robot left: that is right
                backward = way == "backward"
                checks.append(_gyro_sense(-turned if backward else turned))
                if turned <= -MIN_TURN_DEG and way == "forward":
                    diagnosis.append("the gyro reads a right turn as a left one: it is mounted upside down "
                                     "(set [sensors] gyro_z_up = false)")
                elif turned <= -MIN_TURN_DEG and way is None:
                    diagnosis.append("the gyro saw a left turn where the left motor should turn the robot "
                                     "right: the gyro is upside down (gyro_z_up = false) or that motor's "
                                     "leads are swapped (run without --yes to tell)")
            expected_way = "forward" if sign > 0 else "backward"
            if observer is not None:
                checks.append(Check(f"{name} wheel turns {way_name}", expected_way, way or "not seen",
                                    way == expected_way))
            checks.append(Check(f"{name} encoder ticks ({name} motor {way_name})", f">= {MIN_TICKS} edges",
                                f"{ticks[side]} edges", ticks[side] >= MIN_TICKS))
            checks.append(Check(f"{SIDES[other]} encoder still ({name} motor {way_name})", "< 2 edges",
                                f"{ticks[other]} edges", ticks[other] < 2))
            if sign > 0:
                diagnosis.extend(_diagnose(name, SIDES[other], way, expected_way, ticks[side], ticks[other]))
    estop = _estop_check(hw, estop_wired)
    checks.append(estop)
    if not estop.ok:
        diagnosis.append("the e-stop input reads pressed: release the button, or check its wiring "
                         "(normally closed, to ground)")
    return Report(checks, sorted(set(diagnosis), key=diagnosis.index))


async def _gyro_still(hw: Hardware, clock: Clock) -> tuple[float, Check]:
    """The gyro standing still for a second: its offset, and whether it is a working one's."""
    offset = await gyro_offset(hw, clock, 1.0, 0.02)
    readings = []
    for _ in range(10):
        await hold(clock, 0.02)
        rate = hw.read_gyro()
        if rate is None:
            raise HardwareError("no gyro answers: [sensors] gyro is set, but the backend has none")
        readings.append(math.degrees(rate))
    spread = statistics.pstdev(readings)
    mean = math.degrees(offset)
    ok = abs(mean) <= MAX_OFFSET_DPS and spread <= 1.0
    return offset, Check("gyro answers, standing still", f"offset within {MAX_OFFSET_DPS:g} deg/s, steady",
                         f"{mean:+.2f} deg/s, spread {spread:.2f}", ok)


async def _ranges_still(hw: Hardware, clock: Clock) -> list[Check]:
    """Each range sensor watched for half a second at 50 Hz: how many fresh readings it gave,
    and its last distance."""
    seen: dict[int, set[float]] = {n: set() for n in range(len(RANGE_NAMES))}
    last: dict[int, float] = {}
    for _ in range(25):
        for reading in hw.read_ranges():
            if reading.sensor in seen:
                seen[reading.sensor].add(reading.t)
                last[reading.sensor] = reading.metres
        await hold(clock, 0.02)
    checks = []
    for n, name in enumerate(RANGE_NAMES):
        metres = last.get(n)
        where = ("no reading" if metres is None else "nothing in range" if math.isinf(metres)
                 else f"{metres:.2f} m")
        checks.append(Check(f"{name} range sensor ranges", f">= {MIN_RANGINGS} readings in 0.5 s",
                            f"{len(seen[n])}, {where}", len(seen[n]) >= MIN_RANGINGS))
    return checks


def _gyro_sense(turned: float) -> Check:
    """The gyro's sense, from the left motor's forward pulse (the robot turns right, clockwise)."""
    seen = f"{turned:+.1f} deg"
    if abs(turned) < MIN_TURN_DEG:  # lifted, or on a slippery floor: no verdict on the sense
        seen += " (too little to tell: on the floor?)"
    return Check("gyro sees the left motor turn the robot right", f"> +{MIN_TURN_DEG:g} deg (clockwise)",
                 seen, turned > -MIN_TURN_DEG)


def _diagnose(name: str, other: str, way: str | None, expected: str, mine: int,
              theirs: int) -> list[str]:
    """What a failed forward pulse of motor ``name`` means (the module's table)."""
    turned = way != "still" if way is not None else (mine >= MIN_TICKS or theirs >= MIN_TICKS)
    if way == "backward" and expected == "forward":
        return [f"the {name} motor's leads are swapped: it turns backward when driven forward "
                f"(swap its two wires at the L298N)"]
    if theirs >= MIN_TICKS and mine < 2:
        return ["the encoders are swapped: each motor ticks the other side's encoder "
                "(swap encoder_left and encoder_right in [pins], or their wires)"]
    if mine < MIN_TICKS and turned:
        return [f"the {name} encoder is dead or unwired: the {name} wheel turns but its encoder "
                "does not tick"]
    if mine < MIN_TICKS and not turned:
        return [f"the {name} motor does not turn: disconnected, no power, or its enable pin unwired"]
    return []


def _estop_check(hw: Hardware, wired: bool) -> Check:
    if not wired:
        return Check("e-stop input reads released", "released (or not wired)", "not wired", True)
    pressed = hw.estop_pressed()
    return Check("e-stop input reads released", "released", "pressed" if pressed else "released", not pressed)

"""The wiring self-test: each motor briefly each way, and what the encoders (and an observer) saw.

::

    left motor forward (0.5 s)   expected: the left wheel turns forward, the left encoder ticks,
    left motor reverse           the right encoder stays still
    right motor forward, reverse the same for the right side
    e-stop input                 reads released (a pressed button or a cut wire reads pressed)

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

from dataclasses import dataclass

from gridcourier.runtime.calibrate import Observer, Say, hold, ticks_of
from gridcourier.runtime.hardware import Clock, Hardware

SIDES = ("left", "right")

#: Edges a turning wheel gives in the test's half second, at least.
MIN_TICKS = 5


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
                 seconds: float) -> tuple[tuple[int, int], str | None]:
    """Run one side at ``duty`` for ``seconds``; the edges each encoder gave and the wheel's way."""
    if observer is not None:
        observer.mark()
    before = ticks_of(hw)
    try:
        hw.set_duty(*((duty, 0.0) if side == 0 else (0.0, duty)))
        await hold(clock, seconds)
    finally:
        hw.stop()
    await hold(clock, 0.4)
    after = ticks_of(hw)
    way = observer.wheel_direction(side) if observer is not None else None
    return (after[0] - before[0], after[1] - before[1]), way


async def doctor(hw: Hardware, clock: Clock, observer: Observer | None, *, estop_wired: bool,
                 say: Say = lambda _: None, duty: float = 0.6, seconds: float = 0.5) -> Report:
    """Run the self-test; the motors are stopped after each pulse and however it ends."""
    checks: list[Check] = []
    diagnosis: list[str] = []
    for side, name in enumerate(SIDES):
        other = 1 - side
        for sign, way_name in ((1, "forward"), (-1, "reverse")):
            say(f"{name} motor {way_name} for {seconds:g} s")
            ticks, way = await _pulse(hw, clock, side, sign * duty, observer, seconds)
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
    checks.append(_estop_check(hw, estop_wired))
    checks.append(Check("heading sensor answers", "not configured", "not configured", True))
    if not checks[-2].ok:
        diagnosis.append("the e-stop input reads pressed: release the button, or check its wiring "
                         "(normally closed, to ground)")
    return Report(checks, sorted(set(diagnosis), key=diagnosis.index))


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

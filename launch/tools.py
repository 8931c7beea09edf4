"""``gridcourier calibrate``, ``doctor`` and ``range-address``: the robot on its backend, measured,
tested and set up.

On the simulator both run in simulated time, and the simulator is the observer (its true pose is
the tape measure); on a Pi the operator is, asked at the keyboard (over SSH), unless ``--yes``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from collections.abc import Callable
from dataclasses import replace
from typing import Any

from gridcourier.errors import ConfigError
from gridcourier.grid import Direction
from gridcourier.launch.robot import build_hardware
from gridcourier.runtime.config import RuntimeConfig, load_runtime_config
from gridcourier.runtime.hardware.backends import resolved
from gridcourier.runtime.hardware.hardware import Clock, Hardware
from gridcourier.runtime.motion.clock import MonotonicClock, SimulatedClock
from gridcourier.runtime.tools.calibrate import Observer, calibrate
from gridcourier.runtime.tools.doctor import doctor

Ask = Callable[[str], str]


class PromptObserver:
    """The operator, asked at the keyboard what the robot did."""

    def __init__(self, ask: Ask, cell_m: float | None) -> None:
        self.ask = ask
        self.cell_m = cell_m

    def mark(self) -> None:
        """Nothing to remember: the operator marks the floor."""

    def _number(self, question: str) -> float | None:
        for _ in range(3):
            answer = self.ask(question).strip().lower()
            if not answer:
                return None
            try:
                if answer.endswith("m") and not answer.endswith("cm"):
                    if self.cell_m is None:
                        print("give the distance in cells, or start again with --cell-m", file=sys.stderr)
                        continue
                    return float(answer[:-1]) / self.cell_m
                return float(answer)
            except ValueError:
                print(f"not a number: {answer!r}", file=sys.stderr)
        return None

    def distance_cells(self) -> float | None:
        """Asked: the distance from the start mark."""
        return self._number("How far did it go? Measure from the start mark to the same point of the "
                            "robot: cells (2.95), or metres with m (0.89m); enter to skip: ")

    def turned_degrees(self) -> float | None:
        """Asked: the angle turned."""
        return self._number("How many degrees did it turn, in all? (720 if it faces exactly as it "
                            "began; 725 if 5 degrees past); enter to skip: ")

    def wheel_direction(self, side: int) -> str | None:
        """Asked: which way the wheel turned."""
        name = ("LEFT", "RIGHT")[side]
        answer = self.ask(f"Did the {name} wheel turn forward, backward, or not at all? [f/b/n] ")
        answer = answer.strip().lower()
        return {"f": "forward", "b": "backward", "n": "still"}.get(answer[:1])


def _ask(question: str) -> str:
    """A line from the operator; ConfigError (one line, status 2) when there is no terminal to ask."""
    try:
        return input(question)
    except EOFError:
        raise ConfigError("nobody to ask: standard input is closed (give --yes to ask nothing)") from None


def _rig(args: argparse.Namespace
         ) -> tuple[RuntimeConfig, Clock, Callable[[], Hardware], Observer | None, bool]:
    """The configuration, the clock, how to open the hardware (in the running loop: a real
    backend's clock is the loop's) and the observer ``args`` name, and whether it is simulated."""
    config = resolved(load_runtime_config(args.config, backend=args.backend))
    fault = getattr(args, "sim_fault", None)
    if fault and config.backend != "sim":
        raise ConfigError("--sim-fault needs --backend sim")
    if fault and fault.startswith("gyro") and not config.sensors.gyro:
        raise ConfigError(f"--sim-fault {fault} needs a gyro: [sensors] gyro = true in the --config file")
    if config.backend == "sim":
        from gridcourier.runtime.hardware.sim import MiswiredRobot, SimObserver, SimRobot, sim_params_for
        from gridcourier.runtime.hardware.sim_world import SimWorld

        clock: Clock = SimulatedClock()
        # with range sensors it stands on its course, among the walls they see
        world = SimWorld.of_course(config.course) if config.sensors.range and config.course else None
        sim = SimRobot(clock, seed=args.seed, params=sim_params_for(config.sensors), cell=config.start_cell,
                       heading=Direction(config.start_heading), world=world, sensors=config.sensors)
        hardware: Hardware = MiswiredRobot(sim, fault) if fault else sim
        return config, clock, lambda: hardware, SimObserver(sim), True
    clock = MonotonicClock()
    observer = None if args.yes else PromptObserver(_ask, getattr(args, "cell_m", None))
    return config, clock, lambda: build_hardware(config, clock, None), observer, False


def _confirm(args: argparse.Namespace, simulated: bool, text: str) -> None:
    if args.yes or simulated:
        return
    answer = _ask(f"{text} Press enter to go on, or q then enter to stop: ")
    if answer.strip().lower().startswith("q"):
        raise KeyboardInterrupt


def _say(args: argparse.Namespace) -> Callable[[str], None]:
    def say(text: str) -> None:
        if not args.json:
            print(f"  {text}", file=sys.stderr, flush=True)

    return say


def cmd_calibrate(args: argparse.Namespace) -> int:
    """``gridcourier calibrate``: measure the drive's calibration; ``--write`` saves it."""
    from gridcourier.runtime.config_file import write_keys

    if args.write and not args.config:
        raise ConfigError("--write needs --config FILE: the file to save the calibration in")
    config, clock, open_hardware, observer, simulated = _rig(args)
    _confirm(args, simulated, "The robot will pivot on each wheel, drive 3 cells straight and spin twice "
                              "in place: give it room, and mark where it starts.")

    async def run() -> Any:
        hardware = open_hardware()
        try:
            gyro = config.sensors.gyro_scale if config.sensors.gyro else None
            return await calibrate(hardware, clock, config.drive, observer, _say(args), gyro_scale=gyro)
        finally:
            hardware.stop()
            hardware.close()

    result = asyncio.run(run())
    new: dict[str, float] = result.drive_values()
    old: dict[str, float | None] = {key: getattr(config.drive, key) for key in new}
    sensors = result.sensor_values()
    old |= {key: getattr(config.sensors, key) for key in sensors}
    written = None
    if args.write:
        write_keys(args.config, "drive", dict(new))
        if sensors:
            write_keys(args.config, "sensors", dict(sensors))
        written = args.config
    new |= sensors
    if args.json:
        print(json.dumps({"backend": config.backend, "old": old, "new": new, "written": written}))
        return 0
    print(f"{'key':<26}{'old':>12}{'new':>12}")
    for key, value in new.items():
        print(f"{key:<26}{_shown(old[key]):>12}{_shown(value):>12}")
    if observer is None:
        print("ticks_per_cell and ticks_per_turn need a measured distance and angle: run without --yes")
    print(f"saved to {written}" if written else "not saved (--write --config FILE saves it)")
    return 0


def _shown(value: object) -> str:
    return "-" if value is None else f"{value:g}" if isinstance(value, float) else str(value)


def cmd_doctor(args: argparse.Namespace) -> int:
    """``gridcourier doctor``: the wiring self-test; exit status 1 on any failure."""
    config, clock, open_hardware, observer, simulated = _rig(args)
    _confirm(args, simulated, "Each motor will turn briefly each way: lift the robot or give it room.")

    async def run() -> Any:
        hardware = open_hardware()
        try:
            wired = config.pins.estop is not None or simulated
            return await doctor(hardware, clock, observer, estop_wired=wired, say=_say(args),
                                gyro=config.sensors.gyro, ranges=config.sensors.range)
        finally:
            hardware.stop()
            hardware.close()

    report = asyncio.run(run())
    if args.json:
        print(json.dumps({"ok": report.ok, "backend": config.backend,
                          "checks": [c.to_dict() for c in report.checks], "diagnosis": report.diagnosis}))
    else:
        print(f"{'check':<44}{'expected':<24}{'seen':<16}ok")
        for c in report.checks:
            print(f"{c.check:<44}{c.expected:<24}{c.seen:<16}{'yes' if c.ok else 'NO'}")
        for line in report.diagnosis:
            print(f"fault: {line}")
        print("all checks passed" if report.ok else "some checks FAILED")
    return 0 if report.ok else 1


def _address(text: str, what: str) -> int:
    try:
        value = int(text, 0)
    except ValueError:
        raise ConfigError(f"{what} must be an I2C address such as 0x11, got {text!r:.20}") from None
    if not 0x08 <= value <= 0x77:
        raise ConfigError(f"{what} must be an I2C address 0x08-0x77, got {text!r:.20}")
    return value


def cmd_range_address(args: argparse.Namespace) -> int:
    """``gridcourier range-address``: give the TF-Luna at ``--from`` (a new one: 0x10) the address
    ``--to`` for good; one sensor on the bus at a time, as they all come at 0x10."""
    old = _address(args.old, "--from")
    new = _address(args.to, "--to")
    config = resolved(load_runtime_config(args.config, backend=args.backend))
    if config.backend == "sim":
        raise ConfigError("range-address sets a TF-Luna's address on the robot's I2C bus: it needs "
                          "--backend pigpio or lgpio (or auto on the Pi)")
    bus = config.sensors.range_bus if args.bus is None else args.bus
    # open the backend without the range sensors: they are not at their addresses yet
    bare = replace(config, sensors=replace(config.sensors, range=False))

    async def run() -> None:  # a real backend's clock is the running loop's
        hardware = build_hardware(bare, MonotonicClock(), None)
        try:
            hardware.set_range_address(bus, old, new)  # type: ignore[attr-defined]
        finally:
            hardware.close()

    asyncio.run(run())
    if args.json:
        print(json.dumps({"backend": config.backend, "bus": bus, "from": old, "to": new, "ok": True}))
    else:
        print(f"the TF-Luna on I2C bus {bus} at {old:#04x} answers at {new:#04x} now, for good")
    return 0

"""A simulated four-wheel skid-steer robot, honest enough to make the PID earn its keep.

What it models, per side (the two wheels of a side share one L298N channel):

- motors: a deadband, a per-side gain imbalance, first-order lag towards the speed the duty
  asks for, and a little speed noise;
- slotted-disk encoders: edges at fixed wheel angles (quantisation), stamped with the time they
  happen, now and then a missed edge or a contact bounce that counts twice;
- kinematics: skid-steer turning, whose effective track is wider than the wheels' spacing, differs
  on this floor from the one the robot was calibrated on and wanders from turn to turn (slip),
  on a floor (:mod:`runtime.hardware.sim_sensors`) that also changes the rolling distance a little;
- the optional sensors: a gyro and two grid-line sensors (:mod:`runtime.hardware.sim_sensors`);
- a true pose the controller never sees: it reads only ticks and the sensors.

Positions are in cells (x = column, y = row, cell centres at .5), the heading is in radians with
0 facing RIGHT and pi/2 facing DOWN (y grows downward, so a right turn increases it).
"""

from __future__ import annotations

import math
import random
from collections import deque
from dataclasses import dataclass, field, replace
from typing import Any

from gridcourier.grid import Cell, Direction
from gridcourier.runtime.config import SensorConfig
from gridcourier.runtime.hardware.hardware import Clock, EncoderReading, LineEdge, RangeReading
from gridcourier.runtime.hardware.sim_sensors import (
    FLOORS,
    GyroSpec,
    LineSpec,
    RangeSpec,
    SimFloor,
    SimGyro,
    SimLines,
    SimRanges,
)
from gridcourier.runtime.hardware.sim_world import Appearances, SimWorld
from gridcourier.runtime.motion.odometry import HEADING_RAD

#: How soon after an edge a contact bounce repeats it.
_BOUNCE_S = 20e-6


DATASHEET_GYRO = GyroSpec()
LINE_SENSORS = LineSpec()
RANGE_SENSORS = RangeSpec()

#: Points of the true trail kept (one every 0.02 cell: about 400 cells).
TRAIL_POINTS = 20_000


@dataclass(frozen=True, kw_only=True)
class SimParams:
    """Physical parameters of the simulated robot."""

    cell_m: float = 0.30
    """Side of a grid cell, metres."""
    wheel_radius_m: float = 0.0325
    """Wheel radius, metres."""
    track_m: float = 0.16
    """Distance between the left and right wheels, metres."""
    skid_factor: float = 1.3
    """Effective track / geometric track when turning (skid-steer scrubbing), on the floor the
    robot was calibrated on."""
    ticks_per_rev: int = 40
    """Encoder edges per wheel revolution (20-slot disk, both edges counted)."""
    max_rev_s: float = 3.0
    """Wheel speed at full duty, revolutions per second."""
    deadband: float = 0.12
    """Duty below which a motor does not turn."""
    motor_lag_s: float = 0.08
    """Time constant of the motors' response."""
    imbalance: float = 0.10
    """Each side's gain is drawn uniformly within 1 +- this."""
    speed_noise: float = 0.02
    """Relative noise on the wheel speed."""
    floor: SimFloor = FLOORS["default"]
    """The floor: turn slip (systematic and random), rolling distance, the lines' tape."""
    gyro: GyroSpec = DATASHEET_GYRO
    """The gyro's datasheet figures."""
    lines: LineSpec = LINE_SENSORS
    """Where the line sensors sit and how they fail."""
    ranges: RangeSpec = RANGE_SENSORS
    """How the range sensors range (where they sit is the robot's ``[sensors]``)."""
    body_radius_m: float = 0.13
    """The robot's body as a disc around its centre, metres: what touches a wall or a person."""
    missed_edge_prob: float = 0.0002
    """Chance that an encoder edge is not counted (nothing can see it: the error stays)."""
    bounce_prob: float = 0.002
    """Chance that an edge bounces: a second edge 20 microseconds after it."""
    glitch_filter_s: float = 100e-6
    """Edges closer than this to the previous one are dropped (pigpio's glitch filter); 0 = off."""
    physics_dt_s: float = 0.001
    """Integration step."""


def sim_params_for(sensors: SensorConfig, **changes: Any) -> SimParams:
    """The simulated robot with its line sensors where ``sensors`` says they are."""
    lines = LineSpec(ahead_m=sensors.line_ahead_m, spacing_m=sensors.line_spacing_m,
                     latency_s=sensors.line_latency_s)
    ranges = replace(RangeSpec(), max_m=sensors.range_max_m)
    return replace(SimParams(), lines=lines, ranges=ranges, **changes)


@dataclass
class TruePose:
    """Where the robot really is, in cell units."""

    x: float
    y: float
    heading_rad: float
    trail: deque[tuple[float, float]] = field(default_factory=lambda: deque(maxlen=TRAIL_POINTS))
    """The most recent points driven (bounded: a demo robot may drive for days)."""


class SimRobot:
    """A simulated robot implementing :class:`runtime.hardware.hardware.Hardware`, advanced by its clock."""

    def __init__(self, clock: Clock, *, cell: Cell = (0, 0), heading: Direction = Direction.RIGHT,
                 params: SimParams | None = None, seed: int = 0, trail_points: int = TRAIL_POINTS,
                 world: SimWorld | None = None, sensors: SensorConfig | None = None) -> None:
        """``trail_points``: how much of the true trail to keep (a measured drive keeps all of it);
        ``world``: the walls and movers around it (its range sensors, where ``sensors`` has them,
        range in it, and its body's clearance is measured against it)."""
        self.params = p = params or SimParams()
        self.clock = clock
        self._rng = random.Random(seed)
        self.gain = (1.0 + self._rng.uniform(-p.imbalance, p.imbalance),
                     1.0 + self._rng.uniform(-p.imbalance, p.imbalance))
        self._duty = [0.0, 0.0]
        self.button_pressed = False
        self.held = False
        """The robot is held where it is (by a hand, or against something): the wheels do not turn,
        whatever the motors are told, as a test that must act before the robot moves on needs."""
        """The hardware e-stop button, as a normally-closed one reads: True when pressed."""
        self._omega = [0.0, 0.0]  # wheel speed, rad/s
        self._phase = [0.0, 0.0]  # signed wheel angle in edge units; an edge at each integer
        self._ticks = [0, 0]
        self._edge_at: list[float | None] = [None, None]
        self._skid = p.skid_factor
        self._skid_redraw_s = 0.0
        self._t = clock.now()
        # the sensors' own streams: the motors' noise is the same whichever sensors are read
        self.gyro = SimGyro(p.gyro, random.Random(f"gyro-{seed}"))
        self.lines = SimLines(p.lines, p.floor, p.cell_m, random.Random(f"lines-{seed}"))
        self.world = world
        wired = sensors is not None and sensors.range and world is not None
        self.ranges = SimRanges(p.ranges, sensors.range_mounts if wired and sensors else (), p.cell_m,
                                random.Random(f"ranges-{seed}"))
        self.min_clearance_m = math.inf
        """The closest the body has come to a wall or a mover (from the true pose)."""
        self.contacts = 0
        """How many times the body touched one."""
        self.contacts_standing = 0
        """Of those, how many while the robot stood (a person walking into it)."""
        self._touching = False
        self._next_clearance_s = 0.0
        self.appearances: Appearances | None = None
        """Who steps into the robot's way (``drive --sim-obstacles``), set by the caller."""
        self.walkers: Appearances | None = None
        """Who walks across it (``drive --sim-people``), set by the caller."""
        self.speed_m_s = 0.0
        """The robot's true speed along its heading."""
        self.first_moved_s: float | None = None
        """When it first moved."""
        self.pose = TruePose(cell[1] + 0.5, cell[0] + 0.5, HEADING_RAD[heading])
        self.pose.trail = deque(maxlen=trail_points)
        self.pose.trail.append((self.pose.x, self.pose.y))
        self.closed = False

    # -- Hardware ----------------------------------------------------------------------------
    def set_duty(self, left: float, right: float) -> None:
        """Drive each side at a signed duty in [-1, 1]."""
        self._advance(self.clock.now())
        self._duty = [max(-1.0, min(1.0, left)), max(-1.0, min(1.0, right))]

    def stop(self) -> None:
        """Zero both duties."""
        self.set_duty(0.0, 0.0)

    def estop_pressed(self) -> bool:
        """The simulated e-stop button (``button_pressed``; a test presses it)."""
        return self.button_pressed

    def read_encoders(self) -> EncoderReading:
        """Edge counts so far."""
        self._advance(self.clock.now())
        return EncoderReading(self._ticks[0], self._ticks[1], self._edge_at[0], self._edge_at[1])

    def read_gyro(self) -> float:
        """The gyro's yaw rate, clockwise rad/s (the chip reads counter-clockwise: negated)."""
        self._advance(self.clock.now())
        return -math.radians(self.gyro.read_dps())

    def read_lines(self) -> list[LineEdge]:
        """The line sensors' edges since the last call."""
        self._advance(self.clock.now())
        return self.lines.take()

    def read_ranges(self) -> list[RangeReading]:
        """Each range sensor's newest distance ([] without a world or range sensors)."""
        self._advance(self.clock.now())
        return [RangeReading(n, latest[0], latest[1]) for n, latest in enumerate(self.ranges.latest)
                if latest is not None]

    def _measure(self, t: float) -> None:
        """The body's clearance now (every 5 ms of simulated time: 2 mm at 0.45 m/s)."""
        if self.world is None or t < self._next_clearance_s:
            return
        self._next_clearance_s = t + 0.005
        pose, p = self.pose, self.params
        gap = self.world.clearance(pose.x, pose.y, t) * p.cell_m - p.body_radius_m
        self.min_clearance_m = min(self.min_clearance_m, gap)
        for mover in self.world.movers:
            if mover.present(t):
                mx, my = mover.at(t)
                apart = math.hypot(pose.x - mx, pose.y - my) - mover.radius
                near = apart * p.cell_m - p.body_radius_m
                mover.closest_m = min(mover.closest_m, near)
        touching = gap <= 0.0
        if touching and not self._touching:
            self.contacts += 1
            if self.speed_m_s < 0.02:
                self.contacts_standing += 1  # walked into while it stood (a person from the side)
        self._touching = touching

    def close(self) -> None:
        """Stop; the simulator keeps its pose for inspection."""
        self.stop()
        self.closed = True

    # -- physics -----------------------------------------------------------------------------
    @property
    def duty(self) -> tuple[float, float]:
        """The duties last set."""
        return (self._duty[0], self._duty[1])

    @property
    def moving(self) -> bool:
        """Whether either wheel still turns noticeably."""
        return max(abs(w) for w in self._omega) > 0.05

    def _target_omega(self, side: int) -> float:
        p = self.params
        duty = self._duty[side]
        mag = abs(duty)
        if mag <= p.deadband or self.held:
            return 0.0
        frac = (mag - p.deadband) / (1.0 - p.deadband)
        return math.copysign(frac * p.max_rev_s * 2 * math.pi * self.gain[side], duty)

    def _advance(self, until: float) -> None:
        p = self.params
        dt = p.physics_dt_s
        per_edge = 2 * math.pi / p.ticks_per_rev
        cell_per_m = 1.0 / p.cell_m
        rolling = 1.0 + p.floor.roll_bias
        while self._t + dt <= until + 1e-12:
            self._t += dt
            if self._t >= self._skid_redraw_s:
                floor = p.floor
                self._skid = (p.skid_factor * (1.0 + floor.turn_slip_bias)
                              * (1.0 + self._rng.gauss(0.0, floor.turn_slip_noise)))
                self._skid_redraw_s = self._t + 0.5
            for side in (0, 1):
                target = self._target_omega(side)
                if target:
                    target *= 1.0 + self._rng.gauss(0.0, p.speed_noise)
                self._omega[side] += (target - self._omega[side]) * dt / p.motor_lag_s
                if abs(self._omega[side]) < 1e-3 and target == 0.0:
                    self._omega[side] = 0.0
                # A slotted disk gives an edge wherever a slot boundary passes the sensor, in either
                # direction: reversing re-crosses the boundary it last passed.
                before = math.floor(self._phase[side])
                self._phase[side] += self._omega[side] * dt / per_edge
                for _ in range(abs(math.floor(self._phase[side]) - before)):
                    roll = self._rng.random()
                    if roll < p.missed_edge_prob:
                        continue
                    self._ticks[side] += 1
                    self._edge_at[side] = self._t
                    if roll > 1.0 - p.bounce_prob and p.glitch_filter_s <= _BOUNCE_S:
                        self._ticks[side] += 1
                        self._edge_at[side] = self._t + _BOUNCE_S
            v_l = self._omega[0] * p.wheel_radius_m
            v_r = self._omega[1] * p.wheel_radius_m
            v = (v_l + v_r) / 2 * cell_per_m * rolling
            yaw = (v_l - v_r) / (p.track_m * self._skid)
            pose = self.pose
            pose.heading_rad += yaw * dt
            pose.x += v * math.cos(pose.heading_rad) * dt
            pose.y += v * math.sin(pose.heading_rad) * dt
            self.gyro.advance(yaw * dt, dt)
            moving = bool(v or yaw)
            if moving or self.lines.busy:
                self.lines.advance(self._t, pose.x, pose.y, pose.heading_rad, dt, moving)
            self.speed_m_s = v * p.cell_m
            if self.first_moved_s is None and (v or yaw):
                self.first_moved_s = self._t
            if self.world is not None:
                for appearing in (self.appearances, self.walkers):
                    if appearing is not None:
                        appearing.tick(self._t, pose.x, pose.y, pose.heading_rad, self.speed_m_s)
                if self.ranges.mounts:
                    self.ranges.advance(self._t, pose.x, pose.y, pose.heading_rad, self.world)
                if moving:
                    self._measure(self._t)
            if v:
                last = pose.trail[-1]
                if abs(pose.x - last[0]) + abs(pose.y - last[1]) > 0.02:
                    pose.trail.append((pose.x, pose.y))
        # Keep sub-step remainders: time catches up at the next call.


#: Wiring faults the simulator can be built with, for the self-test (``doctor --sim-fault``).
WIRING_FAULTS = ("swapped-motor-left", "swapped-motor-right", "swapped-encoders", "dead-encoder-left",
                 "dead-encoder-right", "disconnected-motor-left", "disconnected-motor-right",
                 "gyro-upside-down")


class MiswiredRobot:
    """A simulated robot wired wrong, as a builder might: what reaches the motors and what comes
    back from the encoders is changed; the physics (and so the simulator's observer) is not."""

    def __init__(self, sim: SimRobot, fault: str) -> None:
        if fault not in WIRING_FAULTS:
            raise ValueError(f"unknown wiring fault {fault!r}; the faults are {', '.join(WIRING_FAULTS)}")
        self.sim = sim
        self.fault = fault

    def set_duty(self, left: float, right: float) -> None:
        """The duty as the miswired motors get it."""
        f = self.fault
        if f == "swapped-motor-left":
            left = -left
        elif f == "swapped-motor-right":
            right = -right
        elif f == "disconnected-motor-left":
            left = 0.0
        elif f == "disconnected-motor-right":
            right = 0.0
        self.sim.set_duty(left, right)

    def stop(self) -> None:
        """Zero both duties."""
        self.sim.stop()

    def read_encoders(self) -> EncoderReading:
        """The counts as the miswired encoders report them."""
        r = self.sim.read_encoders()
        if self.fault == "swapped-encoders":
            return EncoderReading(r.right_ticks, r.left_ticks, r.right_edge_s, r.left_edge_s)
        if self.fault == "dead-encoder-left":
            return EncoderReading(0, r.right_ticks, None, r.right_edge_s)
        if self.fault == "dead-encoder-right":
            return EncoderReading(r.left_ticks, 0, r.left_edge_s, None)
        return r

    def read_gyro(self) -> float | None:
        """The gyro, as mounted (upside down: it reads every turn the other way)."""
        rate = self.sim.read_gyro()
        return -rate if self.fault == "gyro-upside-down" else rate

    def read_lines(self) -> list[LineEdge]:
        """The line sensors, as wired right."""
        return self.sim.read_lines()

    def read_ranges(self) -> list[RangeReading]:
        """The range sensors, as wired right."""
        return self.sim.read_ranges()

    def estop_pressed(self) -> bool:
        """The simulated e-stop button."""
        return self.sim.estop_pressed()

    def close(self) -> None:
        """Stop."""
        self.sim.close()


class SimObserver:
    """The simulator as the operator with a tape measure: what the robot really did."""

    def __init__(self, sim: SimRobot) -> None:
        self.sim = sim
        self._mark = (0.0, 0.0, 0.0)
        self._phase = (0.0, 0.0)

    def mark(self) -> None:
        """Remember where the robot is now."""
        self.sim.read_encoders()  # bring the physics up to the clock
        pose = self.sim.pose
        self._mark = (pose.x, pose.y, pose.heading_rad)
        self._phase = (self.sim._phase[0], self.sim._phase[1])

    def distance_cells(self) -> float | None:
        """How far the robot moved since the mark, in cells (a straight-line measurement)."""
        self.sim.read_encoders()
        return math.hypot(self.sim.pose.x - self._mark[0], self.sim.pose.y - self._mark[1])

    def turned_degrees(self) -> float | None:
        """How far the robot turned since the mark, degrees (clockwise, as the robot turns right)."""
        self.sim.read_encoders()
        return math.degrees(self.sim.pose.heading_rad - self._mark[2])

    def wheel_direction(self, side: int) -> str | None:
        """Which way wheel ``side`` turned since the mark: forward, backward or still."""
        self.sim.read_encoders()
        moved = self.sim._phase[side] - self._phase[side]
        return "forward" if moved > 2 else "backward" if moved < -2 else "still"

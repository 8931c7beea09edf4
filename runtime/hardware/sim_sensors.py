"""The simulated floor and sensors: turn slip, an MPU-6050-class gyro and two grid-line sensors.

Each model is what a datasheet or a real floor gives, so the fusion has to earn its keep:

- **Floor** (:class:`SimFloor`): a skid-steer robot's effective track on a floor is not the one
  it was calibrated on (the systematic part) and wanders from turn to turn (the random part);
  the wheels' rolling distance differs a little too. The floor is marked with lines of tape at
  every cell boundary, both ways (the paper's courses are grids on the floor).
- **Gyro** (:class:`GyroSpec`, the MPU-6050's datasheet): zero-rate offset up to +-20 deg/s
  (estimated by the robot while it stands still), rate noise 0.005 deg/s/sqrt(Hz), a bias that
  wanders (rate random walk), and a residual sensitivity error once calibrated.
- **Line sensors** (:class:`LineSpec`): two downward IR reflectance sensors ahead of the axle,
  left and right; a sensor reads the line while its spot is over the tape, its output comes
  ``latency_s`` later, a crossing is now and then missed, and now and then a speck of dirt gives
  a short false pulse::

        sensor over the tape   ____/^^^^^^^^\\____      (width / speed)
        output                 ______/^^^^^^^^\\__      (latency later)
        fix                           ^ mid-pulse: the sensor was on the line's centre

Positions are in cells, as in :mod:`runtime.hardware.sim`.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

from gridcourier.runtime.hardware.hardware import LineEdge


@dataclass(frozen=True, kw_only=True)
class SimFloor:
    """How a floor treats the wheels, and whether it is marked with lines."""

    turn_slip_bias: float = 0.03
    """This floor's effective track over the calibrated one, minus 1 (3%: a spin turns 3% short)."""
    turn_slip_noise: float = 0.02
    """Relative wander of the effective track, redrawn every half second of driving (1 sigma)."""
    roll_bias: float = 0.005
    """This floor's distance per wheel turn over the calibrated one, minus 1."""
    line_width_m: float = 0.019
    """Width of the tape marking the cell boundaries (19 mm electrical tape); 0: no lines."""


#: Floors for the simulator (``drive --floor``): ``default`` is at least as hard as a real floor;
#: ``calibrated`` is the floor the robot was calibrated on, with the small slip of earlier releases.
FLOORS = {
    "default": SimFloor(),
    "calibrated": SimFloor(turn_slip_bias=0.0, turn_slip_noise=0.005, roll_bias=0.0),
    "carpet": SimFloor(turn_slip_bias=0.06, turn_slip_noise=0.04, roll_bias=0.01),
}


@dataclass(frozen=True, kw_only=True)
class GyroSpec:
    """An MPU-6050's yaw axis at +-250 deg/s full scale (131 LSB per deg/s)."""

    bias_dps: float = 20.0
    """The zero-rate offset is drawn within +- this (the datasheet's initial tolerance)."""
    noise_dps_rthz: float = 0.005
    """Rate noise spectral density, deg/s/sqrt(Hz)."""
    bandwidth_hz: float = 21.0
    """The digital low-pass filter's bandwidth (DLPF_CFG 4), read every control period: the
    noise of one reading."""
    bias_instability_dps: float = 0.003
    """How far the bias wanders in a run (warming), deg/s: a Gauss-Markov process of this
    sigma..."""
    bias_tau_s: float = 300.0
    """...and this correlation time: an in-run bias stability of about 10 deg/h, as the part is
    measured to have once warm (its datasheet gives no figure; warming from cold moves the offset
    far more, so the robot measures it standing, and again whenever it stands)."""
    scale_error: float = 0.0005
    """Residual sensitivity error once calibrated (1 sigma; the datasheet's +-3% before)."""
    lsb_per_dps: float = 131.0
    """Sensitivity: the register counts one deg/s as this many."""


@dataclass(frozen=True, kw_only=True)
class LineSpec:
    """Where the two line sensors sit and how they fail."""

    ahead_m: float = 0.07
    """How far ahead of the axle the sensors are."""
    spacing_m: float = 0.14
    """Distance between the left and the right sensor."""
    latency_s: float = 0.001
    """Delay of the output after the spot reaches the line (comparator and filter)."""
    edge_jitter_m: float = 0.001
    """Where along the tape's edge the output switches varies by this much (1 sigma): a ragged
    edge, the spot's size, the comparator's noise."""
    miss_prob: float = 0.02
    """Chance that a crossing gives no pulse."""
    false_per_s: float = 0.02
    """Rate of false pulses (a speck, a seam) while the robot drives, per second and sensor."""


class SimGyro:
    """The gyro's z axis as its registers read: the true yaw rate, scaled, offset and noisy."""

    def __init__(self, spec: GyroSpec, rng: random.Random) -> None:
        self.spec = spec
        self._rng = rng
        self.offset_dps = rng.uniform(-spec.bias_dps, spec.bias_dps)
        self.wander_dps = 0.0
        self.scale = 1.0 + rng.gauss(0.0, spec.scale_error)
        self._sample_sigma = spec.noise_dps_rthz * math.sqrt(spec.bandwidth_hz)
        self._yaw = 0.0  # true heading change since the last read, rad
        self._elapsed = 0.0

    def advance(self, yaw_rad: float, dt: float) -> None:
        """The robot turned by ``yaw_rad`` in ``dt`` seconds; the bias wanders meanwhile."""
        self._yaw += yaw_rad
        self._elapsed += dt
        spec = self.spec
        if spec.bias_instability_dps > 0:  # first-order Gauss-Markov, stationary at its sigma
            decay = dt / spec.bias_tau_s
            self.wander_dps += (-self.wander_dps * decay
                                + self._rng.gauss(0.0, spec.bias_instability_dps * math.sqrt(2 * decay)))

    @property
    def bias_dps(self) -> float:
        """The zero-rate offset now."""
        return self.offset_dps + self.wander_dps

    def read_dps(self) -> float:
        """The rate the chip reports now, deg/s, as a chip mounted z-up does: counter-clockwise
        seen from above is positive (the robot's heading grows clockwise: the backends negate)."""
        rate = math.degrees(self._yaw / self._elapsed) if self._elapsed > 0 else 0.0
        self._yaw = 0.0
        self._elapsed = 0.0
        return -rate * self.scale + self.bias_dps + self._rng.gauss(0.0, self._sample_sigma)

    def register(self) -> int:
        """GYRO_ZOUT as the chip's signed 16-bit register holds it."""
        counts = round(self.read_dps() * self.spec.lsb_per_dps)
        return max(-32768, min(32767, counts))


class SimLines:
    """Two line sensors over a floor taped at every cell boundary; edges in a queue."""

    def __init__(self, spec: LineSpec, floor: SimFloor, cell_m: float, rng: random.Random) -> None:
        self.spec = spec
        self._rng = rng
        self.ahead = spec.ahead_m / cell_m
        self.offsets = (spec.spacing_m / 2 / cell_m, -spec.spacing_m / 2 / cell_m)  # to the left
        self.half_width = floor.line_width_m / 2 / cell_m
        self._over = [False, False]      # the spot over tape now
        self._shown = [False, False]     # what the output shows (before latency it lags)
        self._masked = [False, False]    # this crossing is missed
        self._pending: list[tuple[float, int, int]] = []  # (when it shows, sensor, level)
        self._edges: list[LineEdge] = []
        self._false_end = [0.0, 0.0]
        self.jitter = spec.edge_jitter_m / cell_m
        self._margin = [rng.gauss(0.0, self.jitter), rng.gauss(0.0, self.jitter)]

    def position(self, side: int, x: float, y: float, heading: float) -> tuple[float, float]:
        """Where sensor ``side`` (0 left, 1 right) is on the floor for a robot at (x, y, heading)."""
        o = self.offsets[side]
        c, s = math.cos(heading), math.sin(heading)
        # the robot's left is at -90 degrees of its heading (y grows downward): (sin, -cos)
        return x + self.ahead * c + o * s, y + self.ahead * s - o * c

    def _distance(self, px: float, py: float) -> float:
        """How far the spot is from the nearest tape's centre line."""
        return min(abs(px - round(px)), abs(py - round(py)))

    def advance(self, t: float, x: float, y: float, heading: float, dt: float, moving: bool) -> None:
        """Sample both sensors at time ``t`` (a physics step)."""
        for side in (0, 1) if self.half_width > 0 else ():  # (no tape: no crossings, no specks)
            distance = self._distance(*self.position(side, x, y, heading))
            over = distance <= self.half_width + self._margin[side]
            if over != self._over[side]:
                self._over[side] = over
                # where the next edge switches (its own jitter), past the comparator's hysteresis
                # from here, so that one crossing gives one edge
                margin = self._rng.gauss(0.0, self.jitter)
                hysteresis = self.jitter / 2
                if over:
                    margin = max(margin, distance - self.half_width + hysteresis)
                else:
                    margin = min(margin, distance - self.half_width - hysteresis)
                self._margin[side] = margin
                if over:
                    self._masked[side] = self._rng.random() < self.spec.miss_prob
                if not self._masked[side]:
                    self._pending.append((t + self.spec.latency_s, side, int(over)))
            elif (moving and not over and t >= self._false_end[side]
                  and self._rng.random() < self.spec.false_per_s * dt):
                width = self._rng.uniform(0.002, 0.01)
                self._pending.append((t + self.spec.latency_s, side, 1))
                self._pending.append((t + self.spec.latency_s + width, side, 0))
                self._false_end[side] = t + width + 0.01
        if self._pending:
            due = [p for p in self._pending if p[0] <= t]
            if due:
                self._pending = [p for p in self._pending if p[0] > t]
                for when, side, level in sorted(due):
                    if level != self._shown[side]:
                        self._shown[side] = bool(level)
                        self._edges.append(LineEdge(side, level, when))

    @property
    def busy(self) -> bool:
        """Whether output edges are still on their way (the robot may have stopped meanwhile)."""
        return bool(self._pending)

    def take(self) -> list[LineEdge]:
        """The output edges since the last call."""
        edges, self._edges = self._edges, []
        return edges


@dataclass(frozen=True, kw_only=True)
class RangeSpec:
    """Time-of-flight range sensors as a VL53L1X gives them: the front one and one each side."""

    period_s: float = 0.033
    """A new distance every this long (the ranging's timing budget, 33 ms)."""
    max_m: float = 2.5
    """Beyond this nothing is seen (a long-distance mode in office light)."""
    sigma_m: float = 0.008
    """Noise of one distance, 1 sigma, metres..."""
    sigma_rel: float = 0.01
    """...plus this fraction of it."""
    dropout_prob: float = 0.03
    """Chance that a ranging gives nothing (a status other than valid): the sample is skipped."""
    cone_rad: float = math.radians(6.0)
    """Half-width of the field of view (a narrowed region of interest): the nearest of its edges
    and its centre is the distance."""


class SimRanges:
    """Range sensors at fixed places on the robot, ranging in turn in the world."""

    def __init__(self, spec: RangeSpec, mounts: tuple[tuple[float, float, float], ...], cell_m: float,
                 rng: random.Random) -> None:
        """``mounts``: each sensor's ``(ahead, left, yaw)`` from the robot's centre, metres and
        radians (yaw to the left positive)."""
        self.spec = spec
        self.mounts = mounts
        self.cell_m = cell_m
        self._rng = rng
        self._next_s = 0.0
        self.latest: list[tuple[float, float] | None] = [None] * len(mounts)
        """Each sensor's newest distance (metres, ``inf``: nothing in range) and when it was taken."""

    def advance(self, t: float, x: float, y: float, heading: float, world: object) -> None:
        """Range if a period has passed (``world`` is a :class:`SimWorld`)."""
        if t < self._next_s:
            return
        self._next_s = t + self.spec.period_s
        spec, cell = self.spec, self.cell_m
        c, s = math.cos(heading), math.sin(heading)
        for n, (ahead, left, yaw) in enumerate(self.mounts):
            if self._rng.random() < spec.dropout_prob:
                continue
            # the robot's left is at -90 degrees of its heading (y grows downward)
            sx = x + (ahead * c + left * s) / cell
            sy = y + (ahead * s - left * c) / cell
            aim = heading - yaw
            best = min(world.cast(sx, sy, aim + d, spec.max_m / cell, t)  # type: ignore[attr-defined]
                       for d in (0.0, -spec.cone_rad, spec.cone_rad))
            metres = best * cell
            if math.isfinite(metres):
                metres = max(0.0, metres + self._rng.gauss(0.0, spec.sigma_m + spec.sigma_rel * metres))
                if metres > spec.max_m:
                    metres = math.inf
            self.latest[n] = (metres, t)

"""One pose estimate from the encoders, the gyro and the grid-line sensors: a small EKF.

In the manner of ROS's robot_localization, but for one robot on a taped grid, in pure Python (the
Pi runs no numpy). The state is the pose ``(x, y, heading)`` in cells and radians, the floor's
rolling scale ``k`` (cells driven per cell counted), the gyro's offset ``b`` and the correction
``g`` of its sensitivity, with their 6x6 covariance ``P``; the frame is :mod:`runtime.motion.odometry`'s.
Each control period:

    predict   distance from the encoders (sub-tick, times k); heading change from the gyro,
              (rate - b) (1 + g), when there is one, else from the encoders (a skid-steer's
              wheels slip in turns, so the encoders' heading is trusted only to a few percent)
    still     no edges and no duty for 0.3 s: nothing turns, and the gyro reads only b
    fix       a line pulse's middle is when the sensor was over the tape's centre, a line at an
              integer x or y: the sensor's predicted coordinate there must be that integer

A line fix constrains one coordinate of one sensor point ahead of the axle. The two sensors sit
left and right, so two fixes on one line also say how the robot is turned to it (the one that
crosses first is ahead): the EKF gets the heading from them through the Jacobian, with no
special case::

        left sensor  o------|            line x = k; both sensors cross it,
        axle      [==]      |            the left one  o.x = x + a cos h + o sin h = k
        right sensor o------|            the right one o.x = x + a cos h - o sin h = k

A fix is gated: one that the estimate and its uncertainty cannot explain is rejected; two in a
row (a real line where the robot does not think it is) mean the robot does not know where it
is, and :class:`Lost` says so: the controller stops and the service reports ``lost``.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass

from gridcourier.runtime.config import DriveConfig, SensorConfig
from gridcourier.runtime.hardware.hardware import HardwareError, LineEdge
from gridcourier.runtime.motion.odometry import Pose
from gridcourier.runtime.motion.wallmap import WallField, cone_rays

log = logging.getLogger(__name__)

Matrix = list[list[float]]

#: The state's order: position, heading, the floor's rolling scale, the gyro's offset and the
#: correction of its sensitivity.
X, Y, H, K, B, G = range(6)
N = 6


#: The cell side the estimator's defaults (in cells) are given for, metres.
REFERENCE_CELL_M = 0.30


class Lost(HardwareError):
    """A line was found where the estimate says none can be: the robot does not know where it is."""


@dataclass(frozen=True, kw_only=True)
class FusionConfig:
    """What the estimator knows of the robot and its sensors, in cells, radians and seconds."""

    cell_per_tick: float
    """Cells of travel per encoder tick."""
    track_cells: float
    """Effective track (from the turn calibration), cells."""
    gyro: bool = False
    """Whether a gyro gives the heading change."""
    lines: bool = False
    """Whether line sensors give fixes."""
    line_ahead_cells: float
    """How far ahead of the axle the line sensors are."""
    line_offset_cells: float
    """How far each line sensor is to the side of the centre line (half their spacing)."""
    line_width_cells: float
    """The tape's width."""
    line_latency_s: float
    """How late a line sensor's output follows the line."""
    line_sigma_cells: float = 0.0035
    """One sigma of a line fix (the tape's edges, the spot, the timing: 1 mm in 30 cm cells)."""
    roll_sigma: float = 0.02
    """Prior sigma of the floor's rolling scale (the distance per tick, against the calibration)."""
    roll_noise: float = 0.01
    """Relative sigma of the encoders' distance over one period (wheel slip, quantisation)."""
    roll_wander: float = 0.0005
    """How the floor's scale changes along the way, per sqrt(cell)."""
    slip_sigma: float = 0.05
    """Relative sigma of the encoders' heading change (skid-steer slip)."""
    drift_rad_per_cell: float = 0.004
    """Heading wander per cell driven straight (uneven wheels), one sigma."""
    gyro_noise_rad_s: float = math.radians(0.005 * math.sqrt(21))
    """One sigma of one gyro reading, rad/s."""
    gyro_scale_sigma: float = 0.01
    """Prior sigma of the gyro's sensitivity (relative): a state, learnt from the line fixes."""
    gyro_bias_walk_rad_s: float = math.radians(0.0003)
    """How fast the gyro's bias wanders, rad/s per sqrt(second)."""
    gate_sigma: float = 5.0
    """A fix further than this many sigmas from the estimate is rejected..."""
    gate_min_cells: float = 0.12
    """...and further than this (model error the sigmas do not carry)."""
    range_gate_sigma: float = 3.0
    """A range reading further than this many sigmas from the map is someone or something else."""
    range_gate_max_cells: float = 0.27
    """...and never further than this from a wall of the map (8 cm in 0.30 m cells): a beam that
    ends further from every wall met someone or something the map does not have."""
    range_lost_after: int = 90
    """This many range readings in a row that the map cannot explain (3 s of three sensors)...
    """
    range_lost_travel_cells: float = 1.7
    """...over at least this much driving (0.5 m in 0.30 m cells; held up by a person in front,
    the robot is not lost): it does not know where it is. As lost: one sensor whose readings the
    map contradicts (it went on where the map has a wall) this many in a row over twice this
    driving, whatever the others find (a front beam that the map explains the mirror way round in
    a corridor does not vouch for a side beam that finds no wall where the map has one); a beam
    that ends short of the map's wall met a person or a chair, and says nothing of being lost."""
    bias_ready_rad_s: float = math.radians(0.0015)
    """The robot moves once it knows the gyro's offset this well (about 5 s standing still)."""

    @classmethod
    def of(cls, drive: DriveConfig, sensors: SensorConfig) -> FusionConfig:
        """The estimator's view of a robot with this drive calibration and these sensors."""
        cell = drive.cell_m
        # the defaults are for 0.30 m cells: what is a length scales with the cell, what grows
        # with the distance driven (a variance per cell) scales with its square root
        s = cell / REFERENCE_CELL_M
        return cls(cell_per_tick=1.0 / drive.ticks_per_cell,
                   track_cells=drive.track_ticks / drive.ticks_per_cell, gyro=sensors.gyro,
                   lines=sensors.lines, line_ahead_cells=sensors.line_ahead_m / cell,
                   line_offset_cells=sensors.line_spacing_m / 2 / cell,
                   line_width_cells=sensors.line_width_m / cell, line_latency_s=sensors.line_latency_s,
                   line_sigma_cells=cls.line_sigma_cells / s,
                   gate_min_cells=min(0.45, cls.gate_min_cells / s),
                   drift_rad_per_cell=cls.drift_rad_per_cell * math.sqrt(s),
                   range_gate_max_cells=cls.range_gate_max_cells / s,
                   range_lost_travel_cells=cls.range_lost_travel_cells / s,
                   roll_wander=cls.roll_wander * math.sqrt(s))


@dataclass
class _Pulse:
    """One sensor's pulse in progress: when its output went to the tape (None: not on it)."""

    start_t: float | None = None


class Estimator:
    """The pose estimate and its covariance; fed every control period by the controller."""

    def __init__(self, config: FusionConfig, start: Pose) -> None:
        self.cfg = config
        self.x, self.y, self.h = start.x, start.y, start.heading_rad
        self.k = 1.0
        """The floor's rolling scale: cells really driven per cell the encoders count."""
        self.bias = 0.0
        """The gyro's zero-rate offset, rad/s (learnt standing still, and from the line fixes)."""
        self.gain = 0.0
        """The correction of the gyro's sensitivity: a turn is (1 + gain) times what it reads."""
        # a robot placed by hand: a few millimetres and a degree; the floor within 2% of the
        # calibration; the gyro's offset unknown within the datasheet's 20 deg/s, its sensitivity
        # within a percent once calibrated (the datasheet allows 3% before)
        self.P: Matrix = _diag([0.02 ** 2, 0.02 ** 2, math.radians(1.0) ** 2, config.roll_sigma ** 2,
                                math.radians(20.0) ** 2, config.gyro_scale_sigma ** 2])
        self._history: deque[tuple[float, float, float, float]] = deque(maxlen=100)
        self._pulses = [_Pulse(), _Pulse()]
        self.fixes = 0
        """Line fixes accepted."""
        self.rejected = 0
        """Line pulses rejected (a speck, too short, or out of the gate)."""
        self._outliers = 0
        self._ready = False
        self.range_fixes = 0
        """Range readings taken against the map."""
        self.range_rejected = 0
        """Range readings the map could not explain (gated out)."""
        self._range_outliers = 0
        self._travelled = 0.0
        """how far the robot has driven, cells (forward or back)"""
        self._fixed_at = 0.0
        """``_travelled`` at the last range reading the map explained"""
        self._beam_outliers: dict[tuple[float, float, float], tuple[int, float]] = {}
        """each sensor's (mount's) readings in a row the map could not explain, and the driving
        done at its last one it could"""

    def placed_at(self, pose: Pose, sigma_cells: float = 0.02, sigma_rad: float = math.radians(1.0)) -> None:
        """The robot has been put down at ``pose`` (by hand, or found there by a scan): the pose
        starts again from there, that sure of it; what was learnt of the floor and the gyro is kept."""
        self.x, self.y, self.h = pose.x, pose.y, pose.heading_rad
        fresh = _diag([sigma_cells ** 2, sigma_cells ** 2, sigma_rad ** 2])
        for i in range(N):
            for j in range(N):
                if i < 3 or j < 3:
                    self.P[i][j] = fresh[i][j] if i < 3 and j < 3 else 0.0
        self._history.clear()
        self._pulses = [_Pulse(), _Pulse()]
        self._outliers = 0
        self._range_outliers = 0
        self._fixed_at = self._travelled
        self._beam_outliers.clear()

    # -- what the controller asks ------------------------------------------------------------
    @property
    def pose(self) -> Pose:
        """The estimated pose."""
        return Pose(self.x, self.y, self.h)

    @property
    def ready(self) -> bool:
        """Whether the robot may move: the gyro's bias has been measured (always, without one)."""
        if not self._ready and (not self.cfg.gyro or self.P[B][B] <= self.cfg.bias_ready_rad_s ** 2):
            self._ready = True  # once measured, known (it is tracked from here on)
        return self._ready

    def sigma(self) -> tuple[float, float]:
        """One sigma of the position (cells, the larger axis) and of the heading (degrees)."""
        p = self.P
        # the covariance ellipse's major axis
        a, b, c = p[0][0], p[0][1], p[1][1]
        major = (a + c) / 2 + math.sqrt(((a - c) / 2) ** 2 + b * b)
        return math.sqrt(max(major, 0.0)), math.degrees(math.sqrt(max(p[2][2], 0.0)))

    # -- the period's update -----------------------------------------------------------------
    def predict(self, t: float, d_left_ticks: float, d_right_ticks: float, gyro_rad_s: float | None,
                dt: float, still: bool) -> None:
        """Advance by the wheels' signed travel and the gyro's reading over the last ``dt``."""
        cfg = self.cfg
        d_l = d_left_ticks * cfg.cell_per_tick
        d_r = d_right_ticks * cfg.cell_per_tick
        ds0 = (d_l + d_r) / 2  # as the encoders count it; the floor's scale k makes it ds
        ds = self.k * ds0
        rate = gyro_rad_s if cfg.gyro else None
        dh_db = dh_dg = 0.0
        if still:  # standing: nothing turns
            dh, var_h = 0.0, 0.0
        elif rate is not None and self.ready:
            sensed = (rate - self.bias) * dt
            dh = sensed * (1.0 + self.gain)
            dh_db, dh_dg = -(1.0 + self.gain) * dt, sensed
            var_h = (cfg.gyro_noise_rad_s * dt) ** 2
        elif rate is not None:
            dh, var_h = 0.0, 0.0  # not yet: the controller waits for the offset
        else:
            dh = (d_l - d_r) / cfg.track_cells
            var_h = (cfg.slip_sigma * dh) ** 2 + cfg.drift_rad_per_cell ** 2 * abs(ds)
        mid = self.h + dh / 2
        c, s = math.cos(mid), math.sin(mid)
        self.x += ds * c
        self.y += ds * s
        self.h += dh
        self._travelled += abs(ds)
        # P = F P F' + G Q G': F = I + E, the motion's Jacobian in (x, y, h, k, b, g), sparse;
        # Q the noise of the distance, of the heading change, of the floor's scale and of the
        # gyro's offset
        e = ((X, H, -ds * s), (X, K, ds0 * c), (Y, H, ds * c), (Y, K, ds0 * s), (H, B, dh_db), (H, G, dh_dg))
        p = [row[:] for row in self.P]
        for i, j, v in e:  # (I + E) P
            if v:
                src = self.P[j]
                row = p[i]
                for k in range(N):
                    row[k] += v * src[k]
        fp = [row[:] for row in p]
        for i, j, v in e:  # ... (I + E)'
            if v:
                for r in range(N):
                    p[r][i] += v * fp[r][j]
        var_s = (cfg.roll_noise * ds) ** 2
        g = ((c, -ds * s / 2), (s, ds * c / 2), (0.0, 1.0))
        for i in range(3):
            for j in range(3):
                p[i][j] += g[i][0] * g[j][0] * var_s + g[i][1] * g[j][1] * var_h
        p[K][K] += cfg.roll_wander ** 2 * abs(ds)
        p[B][B] += cfg.gyro_bias_walk_rad_s ** 2 * dt
        self.P = p
        if still and rate is not None:
            self._still_gyro(rate)
        self._history.append((t, self.x, self.y, self.h))

    def _still_gyro(self, rate: float) -> None:
        """Standing still, the gyro reads its offset plus noise: a measurement of the offset."""
        r = self.cfg.gyro_noise_rad_s ** 2
        innovation = rate - self.bias
        if self.ready and abs(innovation) > 4 * math.sqrt(r + self.P[B][B]):
            return  # still turning a little after all (a wheel coasting between edges)
        self._update([0.0, 0.0, 0.0, 0.0, 1.0, 0.0], innovation, r)

    def _update(self, jac: list[float], innovation: float, r: float) -> tuple[float, float, float]:
        """The Kalman update for one scalar measurement; returns the pose's (dx, dy, dh)."""
        n = len(jac)
        ph = [sum(self.P[i][j] * jac[j] for j in range(n)) for i in range(n)]
        s_var = sum(jac[i] * ph[i] for i in range(n)) + r
        gain = [v / s_var for v in ph]
        dx, dy, dh = (gain[X] * innovation, gain[Y] * innovation, gain[H] * innovation)
        self.x += dx
        self.y += dy
        self.h += dh
        self.k = min(1.2, max(0.8, self.k + gain[K] * innovation))
        self.bias += gain[B] * innovation
        self.gain = min(0.05, max(-0.05, self.gain + gain[G] * innovation))
        new = [[self.P[i][j] - gain[i] * ph[j] for j in range(n)] for i in range(n)]
        self.P = [[(new[i][j] + new[j][i]) / 2 for j in range(n)] for i in range(n)]
        return dx, dy, dh

    def lines(self, edges: list[LineEdge]) -> None:
        """Take the line sensors' edges; each complete pulse is a fix. Raises :class:`Lost`."""
        if not self.cfg.lines:
            return
        for edge in edges:
            if edge.sensor not in (0, 1):
                continue
            pulse = self._pulses[edge.sensor]
            if edge.level:
                pulse.start_t = edge.t
            elif pulse.start_t is not None:
                start, pulse.start_t = pulse.start_t, None
                self._fix(edge.sensor, start - self.cfg.line_latency_s, edge.t - self.cfg.line_latency_s)

    # -- line fixes --------------------------------------------------------------------------
    def heading_at(self, t: float) -> float:
        """The estimated heading at time ``t`` (the newest where the history does not reach)."""
        then = self._at(t)
        return self.h if then is None else then[2]

    def _at(self, t: float) -> tuple[float, float, float] | None:
        """The estimate as it was at time ``t``, interpolated; None outside the history."""
        hist = self._history
        if not hist or t < hist[0][0] or t > hist[-1][0] + 0.05:
            return None
        prev = hist[0]
        for entry in hist:
            if entry[0] >= t:
                span = entry[0] - prev[0]
                w = 0.0 if span <= 0 else (t - prev[0]) / span
                return (prev[1] + (entry[1] - prev[1]) * w, prev[2] + (entry[2] - prev[2]) * w,
                        prev[3] + (entry[3] - prev[3]) * w)
            prev = entry
        return prev[1], prev[2], prev[3]

    def _sensor(self, side: int, pose: tuple[float, float, float]) -> tuple[float, float]:
        x, y, h = pose
        a = self.cfg.line_ahead_cells
        o = self.cfg.line_offset_cells if side == 0 else -self.cfg.line_offset_cells
        c, s = math.cos(h), math.sin(h)
        return x + a * c + o * s, y + a * s - o * c

    def _fix(self, side: int, t_on: float, t_off: float) -> None:
        on, off = self._at(t_on), self._at(t_off)
        mid = self._at((t_on + t_off) / 2)
        if on is None or off is None or mid is None:
            self.rejected += 1  # older than the history (or from the future): cannot be placed
            return
        p_on, p_off = self._sensor(side, on), self._sensor(side, off)
        travel = math.hypot(p_off[0] - p_on[0], p_off[1] - p_on[1])
        width = self.cfg.line_width_cells
        if travel < 0.4 * width:  # a speck, not the tape (or the robot parked on the tape's edge)
            self.rejected += 1
            return
        if travel > 2.5 * width:
            # the sensor ran along a line (within 24 degrees of it), not across: where it met
            # the tape says little, and which line it was says nothing
            self.rejected += 1
            return
        px, py = self._sensor(side, mid)
        # which line it crossed: the one across the sensor's motion
        axis = 0 if abs(p_off[0] - p_on[0]) >= abs(p_off[1] - p_on[1]) else 1
        h = mid[2]
        a = self.cfg.line_ahead_cells
        o = self.cfg.line_offset_cells if side == 0 else -self.cfg.line_offset_cells
        c, s = math.cos(h), math.sin(h)
        if axis == 0:
            predicted, jac = px, [1.0, 0.0, -a * s + o * c, 0.0, 0.0, 0.0]
        else:
            predicted, jac = py, [0.0, 1.0, a * c + o * s, 0.0, 0.0, 0.0]
        innovation = round(predicted) - predicted
        log.debug("line pulse: sensor %d at %.3f..%.3f, axis %s, predicted %.3f, innovation %.3f",
                  side, t_on, t_off, "xy"[axis], predicted, innovation)
        # the speed over the tape turns timing error into distance
        speed = travel / max(t_off - t_on, 1e-3)
        r = self.cfg.line_sigma_cells ** 2 + (speed * 0.002) ** 2
        s_var = sum(jac[i] * sum(self.P[i][j] * jac[j] for j in range(N)) for i in range(N)) + r
        if abs(innovation) > max(self.cfg.gate_sigma * math.sqrt(s_var), self.cfg.gate_min_cells):
            self.rejected += 1
            self._outliers += 1
            if self._outliers >= 2:
                raise Lost(f"lost: a line {abs(innovation):.2f} cell from where the estimate puts the "
                           f"{'left' if side == 0 else 'right'} sensor (sigma "
                           f"{math.sqrt(s_var):.3f}), near ({self.x:.2f}, {self.y:.2f})")
            return
        self._outliers = 0
        self.fixes += 1
        dx, dy, dh = self._update(jac, innovation, r)
        # the correction holds for the recent past too: later fixes are placed on it
        self._history = deque(((t, x + dx, y + dy, hh + dh) for t, x, y, hh in self._history),
                              maxlen=self._history.maxlen)

    # -- range fixes -------------------------------------------------------------------------
    def range_fix(self, t: float, mount: tuple[float, float, float], distance: float, sigma: float,
                  walls: WallField, cone: float = 0.0) -> bool:
        """One range reading against the map: the beam from the sensor at ``mount`` (ahead, left,
        yaw; cells and radians) reached ``distance`` cells at time ``t``; where it ends the map
        should have a wall. A sensor whose field of view is ``cone`` radians either side sees the
        nearest surface anywhere in it: the reading is placed at the centre or at either edge,
        whichever the map puts nearest a wall. Returns whether it was taken (a person, a chair,
        a reflection the map does not know is gated out). Raises :class:`Lost` once the map
        disagrees with every beam for long."""
        pose = self._at(t) or (self.x, self.y, self.h)
        x, y, h = pose
        ahead, left, yaw = mount
        c, s = math.cos(h), math.sin(h)
        sx, sy = x + ahead * c + left * s, y + ahead * s - left * c
        best: tuple[float, float, float, float, float] | None = None
        for off in cone_rays(cone):
            aim = h - yaw + off
            ca, sa = math.cos(aim), math.sin(aim)
            v, vx, vy = walls.value(sx + distance * ca, sy + distance * sa)
            if best is None or abs(v) < abs(best[0]):
                best = (v, vx, vy, ca, sa)
        assert best is not None
        value, gx, gy, ca, sa = best
        beam = (sx, sy, h - yaw, distance, cone)
        if gx * gx + gy * gy < 0.25:  # inside a wall, or between two: the field says nothing there
            self.range_rejected += 1
            self._contradicted(mount, beam, walls, self.cfg.range_gate_max_cells)
            return False
        dex = -ahead * s + left * c - distance * sa
        dey = ahead * c + left * s + distance * ca
        jac = [gx, gy, gx * dex + gy * dey, 0.0, 0.0, 0.0]
        r = sigma * sigma
        s_var = sum(jac[i] * sum(self.P[i][j] * jac[j] for j in range(3)) for i in range(3)) + r
        innovation = -value
        gate = min(max(self.cfg.range_gate_sigma * math.sqrt(s_var), 2 * sigma),
                   self.cfg.range_gate_max_cells)
        if abs(innovation) > gate:
            self.range_rejected += 1
            self._range_outliers += 1
            cfg = self.cfg
            if (self._range_outliers >= cfg.range_lost_after
                    and self._travelled - self._fixed_at >= cfg.range_lost_travel_cells):
                self._range_outliers = 0
                raise Lost(f"lost: {cfg.range_lost_after} range readings in a row disagree with the map "
                           f"near ({self.x:.2f}, {self.y:.2f})")
            self._contradicted(mount, beam, walls, gate)
            return False
        self._beam_outliers[mount] = (0, self._travelled)
        self._range_outliers = 0
        self._fixed_at = self._travelled
        self.range_fixes += 1
        dx, dy, dh = self._update(jac, innovation, r)
        self._history = deque(((tt, hx + dx, hy + dy, hh + dh) for tt, hx, hy, hh in self._history),
                              maxlen=self._history.maxlen)
        return True

    def _contradicted(self, mount: tuple[float, float, float],
                      beam: tuple[float, float, float, float, float], walls: WallField, gate: float) -> None:
        """Count a reading the map could not explain against its sensor when the beam went on where
        the map has a wall (one that ended short of it met a person or a chair the map does not
        have, and says nothing of being lost); raise :class:`Lost` once one sensor has done that
        ``range_lost_after`` times in a row over twice ``range_lost_travel_cells`` of driving."""
        sx, sy, aim, distance, cone = beam
        expected = walls.cast_cone(sx, sy, aim, cone, distance + gate + 1.0)
        if distance <= expected + gate:
            return
        cfg = self.cfg
        count, since = self._beam_outliers.get(mount, (0, self._travelled))
        self._beam_outliers[mount] = (count + 1, since)
        if count + 1 >= cfg.range_lost_after and self._travelled - since >= 2 * cfg.range_lost_travel_cells:
            self._beam_outliers.clear()
            raise Lost(f"lost: {cfg.range_lost_after} readings in a row of one range sensor go on where the "
                       f"map has a wall, near ({self.x:.2f}, {self.y:.2f})")


def _diag(values: list[float]) -> Matrix:
    return [[v if i == j else 0.0 for j in range(len(values))] for i, v in enumerate(values)]

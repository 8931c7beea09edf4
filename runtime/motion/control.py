"""The encoder-PID task: executes one motion at a time at a fixed rate on absolute deadlines.

The controller keeps a pose estimate (:mod:`runtime.motion.fusion`: the ticks' odometry, fused with the
gyro and the line sensors' fixes where the robot has them) and drives each motion towards a target
pose (a cell's centre, or the new heading), so an error in one move is made up in the next
instead of piling up. A line fix the estimate cannot explain stops the robot (``Lost``).

Consecutive moves forward are one motion: the robot drives through the centres between (each
one passed is reported, so cells are still counted one by one) and stops only at the last, where
the plan turns or ends; a stop asked for on the way ends the motion at the first centre ahead it
can brake for. Each period (20 ms at the default 50 Hz)::

    remaining r   FORWARD: ticks left along the heading to the motion's last centre
                  turn:    wheel ticks left to the target heading
    target speed  v = min(top, v_last + a dt, sqrt(2 a (r - lead)))     accelerate, cruise, brake
                  v = max(v, creep)                                     until the target is reached
    straightness  e = heading - bearing to the centre (ticks of wheel difference)
                  v_L = v - k_s * e,  v_R = v + k_s * e                  FORWARD only
    duty          sign * (feedforward(v) + PID(v - measured speed))      per wheel

Speeds and the acceleration are configured in metres (:class:`DriveConfig`) and run in ticks. The
duty is cut when r falls to ``stop_lead_ticks`` (the wheels coast on, and between edges they are
already further than counted); the motion ends once they have settled, so the coast counts in it.
Turns spin in place by default (each side ``ticks_per_turn`` for 90 degrees) or pivot (the
paper's: the outer side drives twice that, the inner one halts; the robot's centre then moves by
half a track, so pivots suit cells much larger than the robot). Without the PID
(``use_pid=False``) the robot drives open loop, as the paper's robot would without encoders
feedback: feedforward duty, no straightness correction, each move a fixed tick count.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from gridcourier.decoder import Move
from gridcourier.grid import Cell
from gridcourier.runtime.config import DriveConfig, SensorConfig
from gridcourier.runtime.hardware.hardware import Clock, Hardware, HardwareError, RangeReading
from gridcourier.runtime.motion.fusion import Estimator, FusionConfig, Lost
from gridcourier.runtime.motion.odometry import Pose
from gridcourier.runtime.motion.pid import PID_START, PIDGains, PIDState, pid_update
from gridcourier.runtime.motion.wallmap import WallField, cone_rays

log = logging.getLogger(__name__)


#: Control periods with no encoder edge and no duty before the robot counts as standing still
#: (the gyro then reads its bias alone): 0.3 s at 50 Hz, past the coast of a stopping wheel.
STILL_PERIODS = 15


#: A forward motion asks to commit to its next point this long before it would have to brake
#: for the one committed to (the executor answers within a period or two).
COMMIT_AHEAD_S = 0.15


#: A range reading's sigma for the localiser: this much, metres, and this share of the distance
#: (a VL53L1X's ranging noise, with room for the map's own error).
RANGE_SIGMA_M = 0.015
RANGE_SIGMA_REL = 0.01

#: A stall is ticks missing while the duty is this far above the deadband: just above it, a wheel
#: braking to the creep speed turns too slowly to tick for a while, and is not stalled.
STALL_MARGIN = 0.05

#: Held up by something in the way, the robot goes on once the way has been clear this long.
RESUME_S = 0.3
#: Where the map has a wall where the front sensor sees one, the robot may come this close to it
#: (metres, a guard against touching it): the course says the cell is free for it, and the map's
#: own walls are no surprise.
MAP_GAP_M = 0.005
#: How far a front distance may be from the map's (metres, besides the sensor's noise) to be the
#: map's wall: the estimate's error and a pixel of the map.
MAP_AGREE_M = 0.04
#: Beyond the body's half-width, how wide the way ahead is kept (metres) for what the side
#: sensors see coming across it.
SWEPT_MARGIN_M = 0.05
#: Something the map does not have, seen by a side sensor ahead of the robot within this far
#: (metres) and this far to either side of its way, slows it to ``SLOW_M_S`` for ``SLOW_HOLD_S``
#: (Nav2's slowdown zone): someone about to cross finds it all but stopped.
SLOW_ZONE_M = 1.2
SLOW_ZONE_SIDE_M = 0.8
SLOW_M_S = 0.12
SLOW_HOLD_S = 0.6
#: A scan turns at this share of the turning speed (more readings a degree, less slip).
SCAN_SPEED = 0.35


class StallError(HardwareError):
    """Duty was applied but a wheel produced no ticks for the configured time."""


class EStopError(HardwareError):
    """The move was cut short by an emergency stop."""


@dataclass
class _Goal:
    """The motion being executed and what the loop tracks for it."""

    move: Move
    points: list[Pose]
    """The centres it drives through, the last the one it stops on (one pose for a turn)."""
    start_ticks: tuple[int, int]
    done: asyncio.Future[None]
    news: asyncio.Event = field(default_factory=asyncio.Event)
    """Set by the loop when a point was passed or the motion wants to commit to one more."""
    last: int = 0
    """Index of the last point it may drive to (a stop on the way makes it the committed one)."""
    committed: int = 0
    """Index of the point it is committed to stop on: it can always brake for it."""
    passed: int = 0
    """Points passed (before ``committed``)."""
    asking: bool = False
    """The loop asks the executor to commit to the next point (it nears its braking distance)."""
    max_ahead: int = 1
    """The most points committed to and not yet passed (the moves in flight)."""
    speed: float = 0.0
    """The speed last asked for, ticks/s (the profile accelerates from it)."""
    pid: list[PIDState] = field(default_factory=lambda: [PID_START, PID_START])
    finished_at: float | None = None
    last_progress_s: list[float] = field(default_factory=lambda: [0.0, 0.0])

    @property
    def target(self) -> Pose:
        """The pose the motion stops on, as committed so far."""
        return self.points[self.committed]


class SpeedEstimator:
    """Wheel speed in ticks/s from edge timestamps over a short window (pure, clock-free)."""

    def __init__(self, window_s: float = 0.12) -> None:
        self.window_s = window_s
        self._edges: deque[tuple[float, int]] = deque()

    def update(self, ticks: int, edge_s: float | None, now: float) -> float:
        """Record the latest count and edge time; return the speed estimate."""
        if edge_s is not None and (not self._edges or ticks != self._edges[-1][1]):
            self._edges.append((edge_s, ticks))
        while len(self._edges) > 2 and now - self._edges[0][0] > self.window_s:
            self._edges.popleft()
        if len(self._edges) < 2:
            return 0.0
        (t0, n0), (t1, n1) = self._edges[0], self._edges[-1]
        if t1 <= t0:
            return 0.0
        speed = (n1 - n0) / (t1 - t0)
        # No edge for longer than the last interval means the wheel is slowing: bound the estimate.
        since = now - t1
        return min(speed, 1.0 / since) if since > 1.0 / max(speed, 1e-9) else speed

    def reset(self) -> None:
        """Forget the history (at the start of a move)."""
        self._edges.clear()


@dataclass
class LoopStats:
    """Timing of the control loop, for telemetry and benchmarks."""

    periods_s: list[float] = field(default_factory=list)
    samples: int = 0


def _agree_m(metres: float) -> float:
    """How far a distance may be from the map's and still be the map's wall: the estimate's error
    and a pixel, and three sigmas of the sensor's noise."""
    return MAP_AGREE_M + 3 * (RANGE_SIGMA_M + RANGE_SIGMA_REL * metres)


class DriveController:
    """Runs the encoder-PID loop and executes moves handed to it by :meth:`execute`."""

    def __init__(self, hardware: Hardware, clock: Clock, config: DriveConfig, *,
                 use_pid: bool = True, start: Pose | None = None, record_periods: bool = False,
                 sensors: SensorConfig | None = None, walls: WallField | None = None) -> None:
        """``walls``: the robot's map of its floor; with range sensors it localises against it."""
        self.hw = hardware
        self.clock = clock
        self.cfg = config
        self.use_pid = use_pid
        self.sensors = sensors or SensorConfig()
        self.estimator = Estimator(FusionConfig.of(config, self.sensors), start or Pose(0.5, 0.5, 0.0))
        self.lost: Lost | None = None
        """Set when the line sensors found the robot elsewhere than it thought: moves are refused
        until :meth:`relocate`."""
        self._still_periods = 0
        self._frac = (0.0, 0.0)
        self._edges: list[tuple[float | None, float | None]] = [(None, None), (None, None)]
        """Each wheel's last two edge times (the latest first), for sub-tick odometry."""
        self.stats = LoopStats()
        self.record_periods = record_periods  # keep every measured period (benchmarks)
        self._goal: _Goal | None = None
        self._speed = (SpeedEstimator(), SpeedEstimator())
        self._gains = PIDGains(kp=config.speed_kp, ki=config.speed_ki, kd=config.speed_kd,
                               out_min=-0.5, out_max=0.5)
        self._last_ticks = (0, 0)
        self._last_sign = (0, 0)
        self._recross = [False, False]
        self.duty = (0.0, 0.0)
        self.speed = (0.0, 0.0)
        self.error = (0.0, 0.0)
        self.ticks = (0, 0)
        self.healthy_at: float | None = None
        self._estopped = False
        self.speed_factor = 1.0
        self.on_button: Callable[[], None] | None = None
        """Told when the hardware e-stop button latched the e-stop (the service reports it)."""
        self.blocked_since: float | None = None
        """When something in the way (the front range sensor's) began to hold the robot; None: free."""
        self.blocked_events = 0
        """How many times the robot has been held up."""
        self.stuck = False
        """Held up for ``stuck_s`` (until the way clears)."""
        self.front_m: float | None = None
        """The front range sensor's newest distance, metres (None: none yet)."""
        self._clear_since: float | None = None
        self.walls = walls if self.sensors.range else None
        cell = config.cell_m
        self._mounts = [(a / cell, left / cell, yaw) for a, left, yaw in self.sensors.range_mounts]
        self._cone = math.radians(self.sensors.range_cone_deg)
        self._ranged = [-math.inf] * len(self._mounts)
        """When each range sensor's reading last taken was ranged."""
        self._silent_since: float | None = None
        self._scan: list[tuple[float, int, float]] | None = None
        """While :meth:`scan` turns: each range reading, with the turn so far (see relocalise)."""
        self._scan_from = 0.0
        self._slow_until = -math.inf
        self._map_seen: dict[int, tuple[float, float]] = {}
        """Each sensor's last reading's time and the map's distance for it (see _map_range)."""
        """Until when something beside the way ahead holds the speed down (see SLOW_ZONE_M)."""
        self.on_blocked: Callable[[str], None] | None = None
        """Told ``blocked``, ``stuck`` and ``clear`` as something in the way holds the robot."""

    # -- what the executor calls -------------------------------------------------------------
    async def execute(self, move: Move, target: Pose, *, via: Sequence[Pose] = (),
                      on_pass: Callable[[int], None] | None = None,
                      on_commit: Callable[[int], bool] | None = None, max_ahead: int | None = None,
                      give_way: Callable[[], bool] | None = None) -> int:
        """Drive one motion to ``target`` through the centres ``via`` (forward only), without
        stopping at them; raises StallError, EStopError or HardwareError.

        The robot is committed to stop on ``via[0]`` (or ``target``) at first: ``on_commit(j)``
        is asked, outside the control loop, before it commits to point ``j`` instead (once the
        robot could soon no longer brake for the one before); False ends the motion at the one
        before. With no ``on_commit`` every point is committed to. ``on_pass(i)`` is told as
        ``via[i]`` is passed. Returns the index of the point it stopped on (``len(via)``: ``target``).

        ``give_way`` is asked every period while something in the way holds a forward motion: True
        gives up the committed point, and the motion ends where the robot stands, on the point
        (cell centre) nearest it, half a cell at most away (-1: the one it left). A plan that
        replaces this one, or a stop, can then start from a cell the robot can reach.
        """
        while True:
            if self._estopped:
                raise EStopError("e-stop is engaged; resume first")
            if self.lost is not None:
                raise self.lost
            if self.estimator.ready:
                break
            # the gyro's offset is being measured (a few seconds standing still)
            await self.clock.sleep_until(self.clock.now() + 1.0 / self.cfg.loop_hz)
        if via and move is not Move.FORWARD:
            raise ValueError("only a forward motion passes centres")
        reading = self.hw.read_encoders()
        now = self.clock.now()
        points = [*via, target]
        last = len(points) - 1
        goal = _Goal(move, points, (reading.left_ticks, reading.right_ticks),
                     asyncio.get_running_loop().create_future(), last=last,
                     committed=0 if on_commit is not None else last, last_progress_s=[now, now],
                     max_ahead=max_ahead if max_ahead is not None else len(points))
        for est in self._speed:
            est.reset()
        self._goal = goal
        log.info("move %s started (%d cells)", move.value, len(points) if move is Move.FORWARD else 0)
        told = 0
        try:
            while True:
                if not goal.done.done():
                    waiter: asyncio.Future[object] = asyncio.ensure_future(goal.news.wait())
                    watched: set[asyncio.Future[object]] = {goal.done, waiter}  # type: ignore[arg-type]
                    try:
                        await asyncio.wait(watched, return_when=asyncio.FIRST_COMPLETED)
                    finally:
                        waiter.cancel()
                goal.news.clear()
                while told < goal.passed:
                    told += 1
                    if on_pass is not None:
                        on_pass(told - 1)
                if goal.done.done():
                    goal.done.result()
                    break
                if give_way is not None and self.blocked_since is not None and move is Move.FORWARD:
                    standing = self._standing(goal)
                    if standing is not None and give_way():
                        log.info("held up: the motion ends where the robot stands (point %d)", standing)
                        goal.committed = standing
                        # the hold ends with the motion (the next forward one looks again)
                        self.blocked_since, self.stuck, self._clear_since = None, False, None
                        break
                if goal.asking and on_commit is not None:
                    if goal.committed < goal.last and on_commit(goal.committed + 1):
                        goal.committed += 1
                    else:
                        goal.last = goal.committed  # stop on the one committed to
                    goal.asking = False
        finally:
            if self._goal is goal:
                self._goal = None
        log.debug("move %s done", move.value)
        return goal.committed

    def emergency_stop(self) -> None:
        """Zero the motors now and fail the current move; later moves wait for :meth:`resume`."""
        self.hw.stop()
        self.duty = (0.0, 0.0)
        self._estopped = True
        goal, self._goal = self._goal, None
        if goal is not None and not goal.done.done():
            goal.done.set_exception(EStopError("e-stop"))
        log.warning("e-stop: motors stopped")

    @property
    def pose(self) -> Pose:
        """Where the robot thinks it is: the estimate of encoders and sensors."""
        return self.estimator.pose

    def relocate(self, pose: Pose, sigma_cells: float = 0.02, sigma_rad: float = math.radians(1.0)) -> None:
        """The operator has put the robot at ``pose`` (or a scan found it there, that sure):
        estimate from there, and drive again."""
        self.estimator.placed_at(pose, sigma_cells, sigma_rad)
        self.lost = None
        log.info("relocated to (%.2f, %.2f)", pose.x, pose.y)

    async def scan(self) -> list[tuple[float, int, float]]:
        """Turn once where the robot stands (four quarter turns at a third of the turning speed),
        keeping each range reading with how far it had turned since the start (radians) and its
        distance (cells): what :func:`runtime.motion.relocalise.search` places the robot by. The
        estimate is not believed meanwhile (no fixes; a lost robot may turn); EStopError,
        StallError or HardwareError end it."""
        if not self.sensors.range:
            raise ValueError("a scan needs range sensors")
        lost, self.lost = self.lost, None
        factor, self.speed_factor = self.speed_factor, SCAN_SPEED
        est = self.estimator
        self._scan, self._scan_from = [], est.h
        try:
            for k in range(1, 5):
                await self.execute(Move.LEFT, Pose(est.x, est.y, self._scan_from + k * math.pi / 2))
            return self._scan
        finally:
            self._scan = None
            self.speed_factor = factor
            if self.lost is None:
                self.lost = lost  # until relocated

    def resume(self) -> None:
        """Release the e-stop."""
        self._estopped = False
        log.info("e-stop released")

    # -- the task ----------------------------------------------------------------------------
    async def run(self) -> None:
        """The control loop: one sample every ``1 / loop_hz`` s on absolute deadlines, forever."""
        period = 1.0 / self.cfg.loop_hz
        start = self.clock.now()
        last = start
        k = 0
        try:
            while True:
                k += 1
                deadline = start + k * period
                await self.clock.sleep_until(deadline)
                now = self.clock.now()
                if now - deadline > period:  # overran a whole period: re-anchor, do not burst
                    start, k = now, 0
                dt = now - last
                last = now
                if self.record_periods:
                    self.stats.periods_s.append(dt)
                self._sample(now, dt)
                self.stats.samples += 1
                self.healthy_at = now
        finally:
            self.hw.stop()
            self.duty = (0.0, 0.0)

    def _sample(self, now: float, dt: float) -> None:
        if self.hw.estop_pressed() and not self._estopped:  # the button wins, whatever the network does
            self.emergency_stop()
            if self.on_button is not None:
                self.on_button()
        reading = self.hw.read_encoders()
        ticks = (reading.left_ticks, reading.right_ticks)
        delta = (ticks[0] - self._last_ticks[0], ticks[1] - self._last_ticks[1])
        self._last_ticks = ticks
        self.ticks = ticks
        # Single-channel encoders: travel takes the sign last commanded to that side, and the first
        # edge after a reversal is the slot boundary last counted, crossed back: it moves nothing.
        travel = [float(delta[0]), float(delta[1])]
        for i in (0, 1):
            if travel[i] and self._recross[i]:
                travel[i] -= 1
                self._recross[i] = False
        speeds = (self._speed[0].update(ticks[0], reading.left_edge_s, now),
                  self._speed[1].update(ticks[1], reading.right_edge_s, now))
        self.speed = speeds
        # Sub-tick odometry: between edges a turning wheel is already part of a tick further; its
        # edge times say how far (the fraction is made good when the edge comes). With the
        # encoders alone the estimate stays the plain count, which the drive was tuned on.
        frac = self._frac
        if self.sensors.gyro or self.sensors.lines:
            frac = (self._fraction(0, delta[0], reading.left_edge_s, now),
                    self._fraction(1, delta[1], reading.right_edge_s, now))
        travel[0] += frac[0] - self._frac[0]
        travel[1] += frac[1] - self._frac[1]
        self._frac = frac
        moved = delta[0] or delta[1] or self.duty != (0.0, 0.0)
        self._still_periods = 0 if moved else self._still_periods + 1
        gyro = self.hw.read_gyro() if self.sensors.gyro else None
        est = self.estimator
        est.predict(now, travel[0] * self._last_sign[0], travel[1] * self._last_sign[1], gyro, dt,
                    still=self._still_periods >= STILL_PERIODS)
        if self.sensors.lines:
            edges = self.hw.read_lines()
            if self.lost is None and self._scan is None:  # (lost, or scanning: not placed)
                try:
                    est.lines(edges)
                except Lost as exc:
                    self._lose(exc)
                    return
        ranges = self.hw.read_ranges() if self.sensors.range else []
        if self._scan is not None:
            self._keep_scan(ranges)
        elif self.walls is not None and self.lost is None:
            try:
                self._localise(ranges)
            except Lost as exc:
                self._lose(exc)
                return
        goal = self._goal
        if goal is None:
            if self.duty != (0.0, 0.0):
                self.hw.stop()
                self.duty = (0.0, 0.0)
            return
        for i in (0, 1):
            if delta[i]:
                goal.last_progress_s[i] = now
        if goal.move is Move.FORWARD:
            self._passing(goal, ticks, dt)
        remaining, sign, skew = self._plan(goal, ticks)
        if self.sensors.range and goal.move is Move.FORWARD and goal.finished_at is None:
            free = self._free_ahead(now, speeds, ranges)
            if free < 0.0:  # no distance yet: stand
                goal.last_progress_s = [now, now]
                if self.duty != (0.0, 0.0):
                    self.hw.stop()
                    self.duty = (0.0, 0.0)
                return
            if self._held(goal, free, remaining, now):
                return
            remaining = min(remaining, free + self.cfg.stop_lead_ticks)
        duties = [0.0, 0.0]
        errors = [0.0, 0.0]
        # once reached, a target stays reached: the coast, and a correction of the estimate while
        # the wheels settle (the gyro's offset learnt standing), are made up by the next move
        active = remaining > self.cfg.stop_lead_ticks and goal.finished_at is None
        if active:
            v = goal.speed = self._profile(goal, remaining, dt, slow=now < self._slow_until)
            for i in (0, 1):
                if sign[i] == 0:
                    continue
                vi = max(0.0, v - skew if i == 0 else v + skew)
                ff = self.cfg.feedforward(vi, i)
                if self.use_pid:
                    correction, goal.pid[i] = pid_update(self._gains, goal.pid[i], vi, speeds[i], dt)
                else:
                    correction = 0.0
                errors[i] = vi - speeds[i]
                duties[i] = sign[i] * max(0.0, min(1.0, ff + correction))
                if abs(self.duty[i]) <= self.cfg.deadband_of(i) + STALL_MARGIN:
                    # not driven last period: a stall's time counts from the first period it is
                    # (a loop held up before the motion's first sample saw no ticks at zero duty)
                    goal.last_progress_s[i] = now
                stalled_for = now - goal.last_progress_s[i]
                if stalled_for > self.cfg.stall_s and abs(duties[i]) > self.cfg.deadband_of(i) + STALL_MARGIN:
                    self._fail(goal, StallError(
                        f"{'left' if i == 0 else 'right'} wheel stalled: duty {abs(duties[i]):.2f} "
                        f"and no ticks for {stalled_for:.2f}s"))
                    return
        self.hw.set_duty(duties[0], duties[1])
        self.duty = (duties[0], duties[1])
        self.error = (errors[0], errors[1])
        if active:
            for i in (0, 1):
                if sign[i] and self._last_sign[i] and sign[i] != self._last_sign[i]:
                    self._recross[i] = True
            self._last_sign = (sign[0] or self._last_sign[0], sign[1] or self._last_sign[1])
            return
        # Target reached: wait for the wheels to stop so the coast is counted in this move.
        if goal.finished_at is None:
            goal.finished_at = now
        settled = max(speeds) < 1.0 and now - goal.finished_at >= self.cfg.settle_s
        if settled or now - goal.finished_at > 4 * self.cfg.settle_s:
            self._goal = None
            if not goal.done.done():
                goal.done.set_result(None)

    def _fresh(self, ranges: list[RangeReading]) -> list[RangeReading]:
        """The readings not taken before that saw something within range (nothing in range says
        little); each is marked taken."""
        fresh = []
        for reading in ranges:
            n = reading.sensor
            if not 0 <= n < len(self._mounts) or reading.t <= self._ranged[n]:
                continue
            self._ranged[n] = reading.t
            if math.isfinite(reading.metres) and reading.metres <= self.sensors.range_max_m:
                fresh.append(reading)
        return fresh

    def _keep_scan(self, ranges: list[RangeReading]) -> None:
        assert self._scan is not None
        per_m = 1.0 / self.cfg.cell_m
        for reading in self._fresh(ranges):
            turned = self.estimator.heading_at(reading.t) - self._scan_from
            self._scan.append((turned, reading.sensor, reading.metres * per_m))

    def _localise(self, ranges: list[RangeReading]) -> None:
        """Each new range reading is a fix against the map (sigma: the sensor's noise and a
        quarter of a pixel of the map). Raises :class:`Lost`."""
        assert self.walls is not None
        walls, per_m = self.walls, 1.0 / self.cfg.cell_m
        for reading in self._fresh(ranges):
            sigma = (RANGE_SIGMA_M + RANGE_SIGMA_REL * reading.metres) * per_m + 0.25 / walls.k
            self.estimator.range_fix(reading.t, self._mounts[reading.sensor], reading.metres * per_m, sigma,
                                     walls, self._cone)

    def _free_ahead(self, now: float, speeds: tuple[float, float], ranges: list[RangeReading]) -> float:
        """Ticks the robot may still drive before it is ``stop_gap_m`` short of what its front
        sensor sees: 0 once the sensor has said nothing for ``stale_s`` (held up), -1 while it
        has only just fallen silent (the robot stands, as before its first ranging)."""
        front = None
        for reading in ranges:
            if reading.sensor == 0 and (front is None or reading.t > front.t):
                front = reading
        self.front_m = front.metres if front is not None else None
        if front is None or now - front.t > self.sensors.stale_s:
            if self._silent_since is None:
                self._silent_since = now
            # the first ranging comes within a period or two: until then, wait without a word
            return 0.0 if now - self._silent_since > self.sensors.stale_s else -1.0
        self._silent_since = None
        free = math.inf
        if not math.isinf(front.metres):
            # it drove on since the ranging
            moved = (speeds[0] + speeds[1]) / 2 * (now - front.t)
            gap = MAP_GAP_M if self._the_maps_wall(front) else self.sensors.stop_gap_m
            free = max(0.0, (front.metres - gap) * self.cfg.ticks_per_m - moved)
        return min(free, self._free_of_the_rest(now, speeds, ranges))

    def _free_of_the_rest(self, now: float, speeds: tuple[float, float],
                          ranges: list[RangeReading]) -> float:
        """Ticks the robot may drive before it is ``stop_gap_m`` short of something the other
        sensors see in its way: a reading the map does not explain whose beam (its centre or an
        edge of its cone) ends ahead of the body's front within the body's width and a margin
        (someone crossing from the side)."""
        sensors, cell, per_m = self.sensors, self.cfg.cell_m, self.cfg.ticks_per_m
        front, half = sensors.range_ahead_m, sensors.range_ahead_m + SWEPT_MARGIN_M
        offsets = cone_rays(self._cone)
        free = math.inf
        for reading in ranges:
            n = reading.sensor
            if (n == 0 or not 0 <= n < len(self._mounts) or not math.isfinite(reading.metres)
                    or now - reading.t > sensors.stale_s):
                continue
            ahead, left, yaw = self._mounts[n][0] * cell, self._mounts[n][1] * cell, self._mounts[n][2]
            cx, cy = ahead + reading.metres * math.cos(yaw), left + reading.metres * math.sin(yaw)
            # (without a map there is no telling a wall from a person beside the way)
            if (self.walls is not None and cx > 0.0 and abs(cy) <= SLOW_ZONE_SIDE_M
                    and math.hypot(cx, cy) <= SLOW_ZONE_M and not self._explained(reading)):
                self._slow_until = max(self._slow_until, reading.t + SLOW_HOLD_S)
            nearest = math.inf
            for off in offsets:
                x = ahead + reading.metres * math.cos(yaw + off)
                y = left + reading.metres * math.sin(yaw + off)
                if x > front and abs(y) <= half:
                    nearest = min(nearest, x - front)
            if math.isinf(nearest) or self._explained(reading):
                continue
            moved = (speeds[0] + speeds[1]) / 2 * (now - reading.t)
            free = min(free, max(0.0, (nearest - sensors.stop_gap_m) * per_m - moved))
        return free

    def _explained(self, reading: RangeReading) -> bool:
        """Whether a reading is no nearer than the wall the robot's map has there."""
        expected = self._map_range(reading)
        return expected is not None and reading.metres >= expected - _agree_m(reading.metres)

    def _map_range(self, reading: RangeReading) -> float | None:
        """How far the reading's sensor should see (metres) by the map from where the estimate is
        (looked for a little beyond the reading), once a reading: the loop asks each period; None
        without a map to ask (or when lost)."""
        n, metres = reading.sensor, reading.metres
        if self.walls is None or self.lost is not None or not 0 <= n < len(self._mounts):
            return None
        known = self._map_seen.get(n)
        if known is not None and known[0] == reading.t:
            return known[1]
        est, cell = self.estimator, self.cfg.cell_m
        ahead, left, yaw = self._mounts[n]
        c, s = math.cos(est.h), math.sin(est.h)
        sx, sy = est.x + ahead * c + left * s, est.y + ahead * s - left * c
        reach = (metres + MAP_AGREE_M) / cell + 1.0
        expected = self.walls.cast_cone(sx, sy, est.h - yaw, self._cone, reach) * cell
        self._map_seen[n] = (reading.t, expected)
        return expected

    def _the_maps_wall(self, front: RangeReading) -> bool:
        """Whether what the front sensor sees is a wall of the robot's own map, where
        the estimate says it should be (then the course's free cells are what limit the robot, as
        a cell before a wall is a legal place to stop); anything the map does not have keeps its
        distance of ``stop_gap_m``."""
        expected = self._map_range(front)
        return expected is not None and abs(front.metres - expected) <= _agree_m(front.metres)

    def _held(self, goal: _Goal, free: float, remaining: float, now: float) -> bool:
        """Whether something in the way holds the robot where it is this period (motors off); it
        goes on once the way is clear by a little more than it stopped at."""
        cfg = self.cfg
        resume = self.sensors.stop_gap_m * 0.5 * cfg.ticks_per_m
        limit = resume if self.blocked_since is not None else cfg.stop_lead_ticks
        # (within the stop's lead of its target it is there: nothing to hold it from)
        clear = free > limit or remaining <= max(free, cfg.stop_lead_ticks)
        if clear and self.blocked_since is not None:
            # the way must stay clear a moment (a noisy distance near the limit is not a way)
            if self._clear_since is None:
                self._clear_since = now
            clear = now - self._clear_since >= RESUME_S
        else:
            self._clear_since = None
        if clear:
            if self.blocked_since is not None:
                self.blocked_since = None
                self.stuck = False
                log.info("the way is clear: driving on")
                self._tell("clear")
                goal.last_progress_s = [now, now]  # (it was not stalled: it was held)
                goal.pid = [PID_START, PID_START]
            return False
        if self.blocked_since is None:
            self.blocked_since = now
            self.blocked_events += 1
            why = "the front range sensor is silent" if self.front_m is None else \
                f"something {self.front_m:.2f} m ahead"
            log.warning("blocked: %s", why)
            self._tell("blocked")
        elif not self.stuck and now - self.blocked_since >= self.sensors.stuck_s:
            self.stuck = True
            log.warning("stuck: blocked for %.1f s", now - self.blocked_since)
            self._tell("stuck")
        goal.speed = 0.0
        goal.last_progress_s = [now, now]
        if self.duty != (0.0, 0.0):
            self.hw.stop()
            self.duty = (0.0, 0.0)
        goal.news.set()  # the executor may give way while it stands (see execute)
        return True

    def _standing(self, goal: _Goal) -> int | None:
        """The point of a forward motion the robot stands nearest (-1: the centre of the cell the
        motion left), or None when it is nearer none than half a cell (or drives open loop)."""
        if not self.use_pid:
            return None
        half = 0.5 * self.cfg.ticks_per_cell
        ahead = [self._ahead(goal, i, (0, 0)) for i in range(goal.committed + 1)]
        best = min(range(-1, len(ahead)), key=lambda i: abs(ahead[i] if i >= 0 else ahead[0] - 2 * half))
        gap = ahead[best] if best >= 0 else ahead[0] - 2 * half
        return best if abs(gap) <= half + 1e-9 else None

    @property
    def held(self) -> bool:
        """Whether something in the way holds the robot where it stands."""
        return self.blocked_since is not None

    def standing_cell(self) -> Cell | None:
        """While a forward motion is held up: the cell of the point :meth:`execute`'s
        ``give_way`` would end it on (the cell a replacement plan should start from)."""
        goal = self._goal
        if goal is None or self.blocked_since is None or goal.move is not Move.FORWARD:
            return None
        standing = self._standing(goal)
        if standing is None:
            return None
        if standing >= 0:
            return goal.points[standing].cell()
        first = goal.points[0]
        back = Pose(first.x - math.cos(first.heading_rad), first.y - math.sin(first.heading_rad), 0.0)
        return back.cell()

    def obstruction_cell(self) -> Cell | None:
        """The cell where the front sensor sees what is in the way (None when it sees nothing)."""
        front = self.front_m
        if front is None or not math.isfinite(front) or not self._mounts:
            return None
        est, ahead = self.estimator, self._mounts[0][0]  # (cells)
        reach = ahead + (front + 0.5 * MAP_AGREE_M) / self.cfg.cell_m  # just beyond the surface seen
        return Pose(est.x + reach * math.cos(est.h), est.y + reach * math.sin(est.h), est.h).cell()

    def _tell(self, what: str) -> None:
        if self.on_blocked is not None:
            self.on_blocked(what)

    def _profile(self, goal: _Goal, remaining: float, dt: float, slow: bool = False) -> float:
        """The speed to ask for now, ticks/s: accelerate to the top speed (``slow``: no more than
        ``SLOW_M_S``), brake to arrive at the creep speed, never below it until there (the
        trapezoid of a profiled motion)."""
        cfg = self.cfg
        per_m = cfg.ticks_per_m
        top = (cfg.max_speed_m_s if goal.move is Move.FORWARD else cfg.turn_speed_m_s) * per_m
        if slow:
            top = min(top, SLOW_M_S * per_m)
        # never ask for more than the slower side can give with room for the PID to correct
        top = min(top * self.speed_factor, 0.9 * min(cfg.full_duty_of(0), cfg.full_duty_of(1)))
        accel = cfg.accel_m_s2 * per_m
        creep = min(cfg.creep_m_s * per_m, top)
        braking = math.sqrt(2 * accel * max(0.0, remaining - cfg.stop_lead_ticks))
        return max(creep, min(top, goal.speed + accel * dt, braking))

    def _ahead(self, goal: _Goal, i: int, ticks: tuple[int, int]) -> float:
        """Ticks left to point ``i`` of a forward motion (negative once past it)."""
        if not self.use_pid:  # open loop: the count since the motion's start
            done = max(ticks[0] - goal.start_ticks[0], ticks[1] - goal.start_ticks[1])
            return self.cfg.ticks_per_cell * (i + 1) - done
        p, pose = goal.points[i], self.pose
        along = (p.x - pose.x) * math.cos(p.heading_rad) + (p.y - pose.y) * math.sin(p.heading_rad)
        return along * self.cfg.ticks_per_cell

    def _passing(self, goal: _Goal, ticks: tuple[int, int], dt: float) -> None:
        """Count the centres driven past, and ask to commit to the next point once the robot
        nears the distance it needs to brake for the committed one (``COMMIT_AHEAD_S`` early, so
        the executor's answer comes in time; until it does the robot brakes for the old one)."""
        news = False
        while goal.passed < goal.committed and self._ahead(goal, goal.passed, ticks) <= 0:
            goal.passed += 1
            news = True
        in_flight = goal.committed - goal.passed + 1
        if goal.committed < goal.last and not goal.asking and in_flight < goal.max_ahead:
            cfg = self.cfg
            accel = cfg.accel_m_s2 * cfg.ticks_per_m
            faster = goal.speed + accel * dt
            need = faster * faster / (2 * accel) + cfg.stop_lead_ticks + faster * COMMIT_AHEAD_S
            if self._ahead(goal, goal.committed, ticks) <= need:
                goal.asking = news = True
        if news:
            goal.news.set()

    def _plan(self, goal: _Goal, ticks: tuple[int, int]) -> tuple[float, tuple[int, int], float]:
        """Remaining ticks, the sign of each side and the straightness skew (ticks/s) for a goal."""
        cfg = self.cfg
        pose, target = self.pose, goal.target
        if not self.use_pid:
            # Open loop: a fixed tick count per move, measured from the move's start.
            if goal.move is Move.FORWARD:
                return self._ahead(goal, goal.committed, ticks), (1, 1), 0.0
            done = max(ticks[0] - goal.start_ticks[0], ticks[1] - goal.start_ticks[1])
            turns = 2 if goal.move is Move.U_TURN else 1
            per = cfg.ticks_per_turn * (2 if cfg.turn_mode == "pivot" else 1) * turns
            return per - done, self._turn_sign(goal.move is Move.LEFT), 0.0
        if goal.move is Move.FORWARD:
            dx, dy = target.x - pose.x, target.y - pose.y
            along = dx * math.cos(target.heading_rad) + dy * math.sin(target.heading_rad)
            remaining = along * cfg.ticks_per_cell
            # Steer for the cell centre (pure pursuit), and hold the heading over the last stretch.
            bearing = math.atan2(dy, dx) if along > 0.25 else target.heading_rad
            error = _wrap(pose.heading_rad - bearing)
            skew = cfg.straight_gain * error * cfg.track_ticks
            return remaining, (1, 1), skew
        error = _wrap(target.heading_rad - pose.heading_rad)
        factor = 1.0 if cfg.turn_mode == "pivot" else 0.5
        remaining = abs(error) * cfg.track_ticks * factor
        return remaining, self._turn_sign(error < 0), 0.0

    def _turn_sign(self, left: bool) -> tuple[int, int]:
        if self.cfg.turn_mode == "pivot":
            return (0, 1) if left else (1, 0)
        return (-1, 1) if left else (1, -1)

    def _fraction(self, side: int, new_ticks: int, edge_s: float | None, now: float) -> float:
        """How much of its next tick wheel ``side`` has turned since its last edge: the time since
        that edge over the time between the last two (the wheel's latest speed: a wheel speeding
        up or slowing down is where a windowed speed would be wrong)."""
        last, before = self._edges[side]
        if new_ticks and edge_s is not None and edge_s != last:
            # several edges in one period: the interval is their share of the time since the last
            before = last if new_ticks == 1 or last is None else edge_s - (edge_s - last) / new_ticks
            last = edge_s
            self._edges[side] = (last, before)
        if self.duty[side] == 0.0 and not new_ticks:
            return self._frac[side]  # coasting or stopped: it is where it was last reckoned
        if last is None or before is None or last <= before:
            return 0.0
        return min(0.9, (now - last) / (last - before))

    def _lose(self, exc: Lost) -> None:
        """The estimate cannot be believed: motors off, the move fails, and no more until relocated."""
        self.hw.stop()
        self.duty = (0.0, 0.0)
        self.lost = exc
        log.error("%s", exc)
        goal, self._goal = self._goal, None
        if goal is not None and not goal.done.done():
            goal.done.set_exception(exc)

    def _fail(self, goal: _Goal, exc: BaseException) -> None:
        self.hw.stop()
        self.duty = (0.0, 0.0)
        self._goal = None
        if not goal.done.done():
            goal.done.set_exception(exc)


def _wrap(angle: float) -> float:
    """``angle`` folded into [-pi, pi)."""
    return (angle + math.pi) % (2 * math.pi) - math.pi

"""The encoder-PID task: executes one move at a time at a fixed rate on absolute deadlines.

The controller keeps a pose estimate (:mod:`runtime.motion.fusion`: the ticks' odometry, fused with the
gyro and the line sensors' fixes where the robot has them) and drives each move towards a target
pose (the next cell's centre, or the new heading), so an error in one move is made up in the
next instead of piling up. A line fix the estimate cannot explain stops the robot (``Lost``).
Each period (20 ms at the default 50 Hz)::

    remaining r   FORWARD: ticks left along the heading to the cell centre
                  turn:    wheel ticks left to the target heading
    target speed  v = cruise * clamp(r / ramp_ticks, min_fraction, 1)         ramp-down
    straightness  e = heading - bearing to the cell centre (ticks of wheel difference)
                  v_L = v - k_s * e,  v_R = v + k_s * e                        FORWARD only
    duty          sign * (feedforward(v) + PID(v - measured speed))            per wheel

The duty is cut when r falls to ``stop_lead_ticks`` (the wheels coast on, and between edges
they are already further than counted); the move ends once they have settled, so the coast
counts in that move.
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
from collections.abc import Callable
from dataclasses import dataclass, field

from gridcourier.decoder import Move
from gridcourier.runtime.config import DriveConfig, SensorConfig
from gridcourier.runtime.hardware.hardware import Clock, Hardware, HardwareError
from gridcourier.runtime.motion.fusion import Estimator, FusionConfig, Lost
from gridcourier.runtime.motion.odometry import Pose
from gridcourier.runtime.motion.pid import PID_START, PIDGains, PIDState, pid_update

log = logging.getLogger(__name__)


#: Control periods with no encoder edge and no duty before the robot counts as standing still
#: (the gyro then reads its bias alone): 0.3 s at 50 Hz, past the coast of a stopping wheel.
STILL_PERIODS = 15


class StallError(HardwareError):
    """Duty was applied but a wheel produced no ticks for the configured time."""


class EStopError(HardwareError):
    """The move was cut short by an emergency stop."""


@dataclass
class _Goal:
    """The move being executed and what the loop tracks for it."""

    move: Move
    target: Pose
    start_ticks: tuple[int, int]
    done: asyncio.Future[None]
    pid: list[PIDState] = field(default_factory=lambda: [PID_START, PID_START])
    finished_at: float | None = None
    last_progress_s: list[float] = field(default_factory=lambda: [0.0, 0.0])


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


class DriveController:
    """Runs the encoder-PID loop and executes moves handed to it by :meth:`execute`."""

    def __init__(self, hardware: Hardware, clock: Clock, config: DriveConfig, *,
                 use_pid: bool = True, start: Pose | None = None, record_periods: bool = False,
                 sensors: SensorConfig | None = None) -> None:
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

    # -- what the executor calls -------------------------------------------------------------
    async def execute(self, move: Move, target: Pose) -> None:
        """Drive one move towards ``target``; raises StallError, EStopError or HardwareError."""
        while True:
            if self._estopped:
                raise EStopError("e-stop is engaged; resume first")
            if self.lost is not None:
                raise self.lost
            if self.estimator.ready:
                break
            # the gyro's offset is being measured (a few seconds standing still)
            await self.clock.sleep_until(self.clock.now() + 1.0 / self.cfg.loop_hz)
        reading = self.hw.read_encoders()
        now = self.clock.now()
        goal = _Goal(move, target, (reading.left_ticks, reading.right_ticks),
                     asyncio.get_running_loop().create_future(), last_progress_s=[now, now])
        for est in self._speed:
            est.reset()
        self._goal = goal
        log.info("move %s started", move.value)
        try:
            await goal.done
        finally:
            if self._goal is goal:
                self._goal = None
        log.debug("move %s done", move.value)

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

    def relocate(self, pose: Pose) -> None:
        """The operator has put the robot at ``pose``: estimate from there, and drive again."""
        self.estimator.placed_at(pose)
        self.lost = None
        log.info("relocated to (%.2f, %.2f)", pose.x, pose.y)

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
            if self.lost is None:  # (once lost, the fixes cannot be placed until relocated)
                try:
                    est.lines(edges)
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
        remaining, sign, skew = self._plan(goal, ticks)
        duties = [0.0, 0.0]
        errors = [0.0, 0.0]
        active = remaining > self.cfg.stop_lead_ticks
        if active:
            ramp = max(self.cfg.min_speed_fraction, min(1.0, remaining / self.cfg.ramp_ticks))
            cruise = self.cfg.cruise_ticks_s if goal.move is Move.FORWARD else self.cfg.turn_ticks_s
            v = cruise * self.speed_factor * ramp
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
                stalled_for = now - goal.last_progress_s[i]
                if stalled_for > self.cfg.stall_s and abs(duties[i]) > self.cfg.deadband_of(i):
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

    def _plan(self, goal: _Goal, ticks: tuple[int, int]) -> tuple[float, tuple[int, int], float]:
        """Remaining ticks, the sign of each side and the straightness skew (ticks/s) for a goal."""
        cfg = self.cfg
        pose, target = self.pose, goal.target
        if not self.use_pid:
            # Open loop: a fixed tick count per move, measured from the move's start.
            done = max(ticks[0] - goal.start_ticks[0], ticks[1] - goal.start_ticks[1])
            if goal.move is Move.FORWARD:
                return cfg.ticks_per_cell - done, (1, 1), 0.0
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

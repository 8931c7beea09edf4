"""A PID controller as a pure function of error and dt.

- Output limits: the result is clamped to ``[out_min, out_max]``.
- Anti-windup: the integral only grows while the output is not pushed past a limit in the same
  direction (conditional integration), and is itself bounded.
- Derivative on measurement: ``-kd * d(measurement)/dt``, so a setpoint step causes no kick.
- Reset at each move: callers start a move from :data:`PID_START`.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, kw_only=True)
class PIDGains:
    """Gains and limits of one PID loop."""

    kp: float
    """Proportional gain."""
    ki: float = 0.0
    """Integral gain, per second."""
    kd: float = 0.0
    """Derivative gain, seconds."""
    out_min: float = -1.0
    """Lowest output."""
    out_max: float = 1.0
    """Highest output."""

    def __post_init__(self) -> None:
        if self.out_min >= self.out_max:
            raise ValueError(f"PID out_min {self.out_min} must be below out_max {self.out_max}")
        for name in ("kp", "ki", "kd"):
            if getattr(self, name) < 0:
                raise ValueError(f"PID {name} must be 0 or more, got {getattr(self, name)}")


@dataclass(frozen=True)
class PIDState:
    """What a PID remembers between samples."""

    integral: float = 0.0
    last_measurement: float | None = None


PID_START = PIDState()


def pid_update(gains: PIDGains, state: PIDState, setpoint: float, measurement: float,
               dt: float) -> tuple[float, PIDState]:
    """One PID sample: the clamped output and the next state. ``dt`` must be positive."""
    if dt <= 0:
        return _clamp(gains.kp * (setpoint - measurement), gains), state
    error = setpoint - measurement
    derivative = 0.0
    if state.last_measurement is not None:
        derivative = -(measurement - state.last_measurement) / dt
    unclamped = gains.kp * error + gains.ki * state.integral + gains.kd * derivative
    integral = state.integral
    pushing_high = unclamped >= gains.out_max and error > 0
    pushing_low = unclamped <= gains.out_min and error < 0
    if gains.ki > 0 and not (pushing_high or pushing_low):
        integral += error * dt
        # Bound the integral term alone to the output range.
        limit = max(abs(gains.out_min), abs(gains.out_max)) / gains.ki
        integral = max(-limit, min(limit, integral))
    output = gains.kp * error + gains.ki * integral + gains.kd * derivative
    return _clamp(output, gains), PIDState(integral, measurement)


def _clamp(value: float, gains: PIDGains) -> float:
    return max(gains.out_min, min(gains.out_max, value))

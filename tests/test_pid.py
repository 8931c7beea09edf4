"""The PID as a pure function: limits, anti-windup, derivative on measurement."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from gridcourier.runtime.motion.pid import PID_START, PIDGains, PIDState, pid_update


def test_proportional_only() -> None:
    out, state = pid_update(PIDGains(kp=0.5), PID_START, 1.0, 0.4, 0.02)
    assert out == pytest.approx(0.3)
    assert state.last_measurement == 0.4


def test_integral_accumulates_and_removes_steady_error() -> None:
    gains = PIDGains(kp=0.0, ki=1.0)
    state = PID_START
    for _ in range(10):
        out, state = pid_update(gains, state, 1.0, 0.5, 0.1)
    assert state.integral == pytest.approx(0.5)
    assert out == pytest.approx(0.5)


def test_anti_windup_stops_integrating_while_saturated() -> None:
    gains = PIDGains(kp=1.0, ki=10.0, out_min=-1.0, out_max=1.0)
    state = PID_START
    for _ in range(100):
        out, state = pid_update(gains, state, 10.0, 0.0, 0.02)
        assert out == 1.0
    # The integral did not wind up: once the error flips, the output leaves the limit at once.
    out, state = pid_update(gains, state, 0.0, 1.0, 0.02)
    assert out < 1.0


def test_derivative_on_measurement_has_no_setpoint_kick() -> None:
    gains = PIDGains(kp=0.0, kd=1.0, out_min=-100, out_max=100)
    state = PIDState(0.0, 0.5)
    out, _ = pid_update(gains, state, 50.0, 0.5, 0.02)  # setpoint jumps, measurement holds
    assert out == 0.0
    out, _ = pid_update(gains, state, 50.0, 0.6, 0.02)  # measurement rises: damping
    assert out == pytest.approx(-5.0)


def test_zero_dt_is_harmless() -> None:
    out, state = pid_update(PIDGains(kp=1.0, ki=1.0, kd=1.0), PID_START, 0.5, 0.0, 0.0)
    assert out == 0.5 and state == PID_START


def test_bad_gains_rejected() -> None:
    with pytest.raises(ValueError, match="out_min"):
        PIDGains(kp=1.0, out_min=1.0, out_max=0.0)
    with pytest.raises(ValueError, match="kp"):
        PIDGains(kp=-1.0)


@given(st.floats(0, 10), st.floats(0, 10), st.floats(0, 1),
       st.lists(st.tuples(st.floats(-100, 100), st.floats(-100, 100), st.floats(0, 0.5)), max_size=50))
def test_output_stays_inside_its_limits(kp: float, ki: float, kd: float,
                                        samples: list[tuple[float, float, float]]) -> None:
    gains = PIDGains(kp=kp, ki=ki, kd=kd, out_min=-0.7, out_max=0.4)
    state = PID_START
    for setpoint, measurement, dt in samples:
        out, state = pid_update(gains, state, setpoint, measurement, dt)
        assert -0.7 <= out <= 0.4

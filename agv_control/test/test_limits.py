"""Wheel-speed saturation (curvature kept) and acceleration limits."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agv_control.limits import (
    LimitError,
    limit_acceleration,
    saturate_wheel_speeds,
)
from agv_msgs_py.diff_drive import max_wheel_speed

R, S, WMAX = 0.1, 0.25, 12.0
speeds = st.floats(-3.0, 3.0)
rates = st.floats(-10.0, 10.0)


def test_saturation_scales_both_and_keeps_curvature() -> None:
    v, w, k = saturate_wheel_speeds(1.0, 4.0, WMAX, R, S)  # peak (1 + 1)/0.1 = 20 rad/s
    assert k == pytest.approx(0.6)
    assert (v, w) == pytest.approx((0.6, 2.4))
    assert max_wheel_speed(v, w, R, S) == pytest.approx(WMAX)
    assert saturate_wheel_speeds(0.5, 0.3, WMAX, R, S) == (0.5, 0.3, 1.0)
    with pytest.raises(LimitError, match="max wheel speed"):
        saturate_wheel_speeds(1.0, 0.0, 0.0, R, S)


@given(speeds, rates)
def test_saturation_invariants(v: float, w: float) -> None:
    vs, ws, k = saturate_wheel_speeds(v, w, WMAX, R, S)
    assert max_wheel_speed(vs, ws, R, S) <= WMAX * (1 + 1e-12)
    assert 0.0 < k <= 1.0
    assert vs == pytest.approx(k * v, abs=1e-15) and ws == pytest.approx(k * w, abs=1e-15)
    if k < 1.0:  # saturated: on the limit, not below it
        assert max_wheel_speed(vs, ws, R, S) == pytest.approx(WMAX)


def test_acceleration_limit_hand_values() -> None:
    # ΔV ≤ 1·0.02 = 0.02, Δω ≤ 4·0.02 = 0.08: factor min(0.02/1, 0.08/1) = 0.02 on both
    assert limit_acceleration(1.0, 1.0, 0.0, 0.0, 0.02, 1.0, 4.0) == pytest.approx((0.02, 0.02))
    assert limit_acceleration(0.01, 0.05, 0.0, 0.0, 0.02, 1.0, 4.0) == (0.01, 0.05)
    assert limit_acceleration(1.0, 1.0, 0.3, 0.2, 0.0, 1.0, 4.0) == (0.3, 0.2)


@settings(max_examples=300)
@given(speeds, rates, speeds, rates, st.floats(1e-4, 0.1))
def test_limited_step_stays_feasible(v: float, w: float, vp: float, wp: float, dt: float) -> None:
    v, w, _ = saturate_wheel_speeds(v, w, WMAX, R, S)
    vp, wp, _ = saturate_wheel_speeds(vp, wp, WMAX, R, S)
    vn, wn = limit_acceleration(v, w, vp, wp, dt, 1.0, 4.0)
    assert abs(vn - vp) <= 1.0 * dt * (1 + 1e-9) + 1e-15
    assert abs(wn - wp) <= 4.0 * dt * (1 + 1e-9) + 1e-15
    assert max_wheel_speed(vn, wn, R, S) <= WMAX * (1 + 1e-9)  # convex feasible set
    # the step goes straight towards the target
    cross = (vn - vp) * (w - wp) - (wn - wp) * (v - vp)
    assert math.isclose(cross, 0.0, abs_tol=1e-9)

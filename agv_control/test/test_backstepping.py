"""Backstepping law (paper Eqs. 3–6): hand values, Lyapunov decrease, closed-loop convergence."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from agv_control.backstepping import (
    ControlError,
    Gains,
    control_law,
    damping_ratio,
    error_rate,
    gains_for,
    lyapunov,
    lyapunov_rate,
    natural_frequency,
    tracking_error,
)
from agv_control.limits import saturate_wheel_speeds
from agv_control.trajectories import ReferenceState, make_trajectory
from agv_msgs_py.diff_drive import max_wheel_speed, unicycle_arc

GAINS = Gains(k1=2.0, k2=9.0, k3=2.4)
R_WHEEL, S_HALF, WHEEL_MAX = 0.1, 0.25, 12.0


# --- Eq. (3) -------------------------------------------------------------------------------
def test_tracking_error_hand_values() -> None:
    pose = np.array([1.0, 2.0, math.pi / 2])  # at (1, 2) facing +y
    assert tracking_error(pose, (1.0, 3.0, math.pi / 2)) == pytest.approx([1, 0, 0], abs=1e-12)
    # reference 1 m to the AGV's left (−x in the map), rotated by +90°
    assert tracking_error(pose, ReferenceState(0.0, 2.0, math.pi, 0.0, 0.0)) == pytest.approx(
        [0.0, 1.0, math.pi / 2], abs=1e-12)


def test_heading_error_is_wrapped_to_half_open_interval() -> None:
    e = tracking_error([0.0, 0.0, -3.0], (0.0, 0.0, 3.0))
    assert e[2] == pytest.approx(6.0 - 2 * math.pi)
    assert tracking_error([0, 0, math.pi / 2], (0, 0, -math.pi / 2))[2] == pytest.approx(math.pi)
    assert tracking_error([0, 0, -math.pi / 2], (0, 0, math.pi / 2))[2] == pytest.approx(math.pi)


def test_error_rate_matches_kinematics() -> None:
    """Eq. (3) right part vs the difference quotient of the error of two moving unicycles."""
    pose, ref = np.array([0.3, -0.2, 0.4]), np.array([1.0, 0.5, 1.1])
    v_r, w_r, v, w = 0.5, 0.3, 0.7, -0.4
    h = 1e-6
    e0 = tracking_error(pose, ref)
    e1 = tracking_error(unicycle_arc(pose, v, w, h), unicycle_arc(ref, v_r, w_r, h))
    assert (e1 - e0) / h == pytest.approx(error_rate(e0, v_r, w_r, v, w), abs=1e-5)


# --- Eq. (6) and Eqs. (4)-(5) ----------------------------------------------------------------
def test_control_law_hand_values() -> None:
    v, w = control_law([0.1, -0.2, 0.3], 0.5, 0.1, GAINS)
    assert v == pytest.approx(0.5 * math.cos(0.3) + 2.0 * 0.1)
    assert w == pytest.approx(0.1 + 9.0 * 0.5 * -0.2 + 2.4 * math.sin(0.3))
    assert control_law([0, 0, 0], 0.5, 0.2, (1.0, 5.0, 2.0)) == pytest.approx((0.5, 0.2))
    with pytest.raises(ControlError, match="non-finite"):
        control_law([math.nan, 0, 0], 0.5, 0.0, GAINS)


def test_lyapunov_hand_values_and_gain_checks() -> None:
    assert lyapunov([0.3, -0.4, math.pi / 2], 4.0) == pytest.approx(0.045 + 0.08 + 0.25)
    assert lyapunov([0, 0, 0], 9.0) == 0.0
    with pytest.raises(ControlError, match="k2"):
        lyapunov([0, 0, 0], 0.0)
    with pytest.raises(ControlError, match="k2 must be > 0"):
        Gains(1.0, 0.0, 1.0)
    with pytest.raises(ControlError, match="k3"):
        Gains(1.0, 1.0, -1.0)


def test_lyapunov_rate_under_the_law_is_negative_semidefinite() -> None:
    """Eq. (5) with Eq. (6) substituted: V̇0 = −k1 e1² − (k3/k2) sin² e3, both signs of V_r."""
    rng = np.random.default_rng(3)
    for _ in range(200):
        e = rng.uniform([-1, -1, -math.pi], [1, 1, math.pi])
        v_r, w_r = rng.uniform(-1, 1), rng.uniform(-1, 1)
        v, w = control_law(e, v_r, w_r, GAINS)
        rate = lyapunov_rate(e, v_r, w_r, v, w, GAINS.k2)
        expected = -GAINS.k1 * e[0] ** 2 - GAINS.k3 / GAINS.k2 * math.sin(e[2]) ** 2
        assert rate == pytest.approx(expected, abs=1e-12)
        # and Eq. (5) is the chain rule of Eq. (4) along Eq. (3)
        grad = np.array([e[0], e[1], math.sin(e[2]) / GAINS.k2])
        assert rate == pytest.approx(float(grad @ error_rate(e, v_r, w_r, v, w)), abs=1e-12)


def test_lyapunov_never_increases_along_unsaturated_closed_loop() -> None:
    """RK4 of robot unicycle + continuous law on the figure eight: V0(t) non-increasing."""
    tr = make_trajectory("figure_eight", length_m=8.0, width_m=4.0)
    dt, t_end = 0.002, 30.0
    refs = tr.sample_many(np.arange(0.0, t_end + dt, dt / 2))  # t, t + dt/2, t + dt, ...
    pose = tr.start_pose() + np.array([0.3, -0.25, 0.6])

    def f(i: int, p: np.ndarray) -> tuple[np.ndarray, float, float]:
        ref = refs[i]
        v, w = control_law(tracking_error(p, ref), ref[3], ref[4], GAINS)
        return np.array([v * math.cos(p[2]), v * math.sin(p[2]), w]), v, w

    n = round(t_end / dt)
    v0 = np.empty(n)
    peak = 0.0
    for k in range(n):
        i = 2 * k
        v0[k] = lyapunov(tracking_error(pose, refs[i]), GAINS.k2)
        k1, v, w = f(i, pose)
        peak = max(peak, max_wheel_speed(v, w, R_WHEEL, S_HALF))
        k2, _, _ = f(i + 1, pose + dt / 2 * k1)
        k3, _, _ = f(i + 1, pose + dt / 2 * k2)
        k4, _, _ = f(i + 2, pose + dt * k3)
        pose = pose + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    assert peak < WHEEL_MAX  # really unsaturated
    assert v0[0] > 0.05
    assert np.max(np.diff(v0)) <= 1e-12
    assert v0[-1] < 1e-8 * v0[0]


def closed_loop(kind: str, offset: tuple[float, float, float], rate_hz: float = 50.0,
                **params: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Law at ``rate_hz`` with zero-order hold, wheel saturation, exact-arc unicycle.

    As in TrackerCore the feedforward (V_r, ω_r) is taken mid-way through the hold.
    Returns (t, |(e1, e2)|, peak wheel speed).
    """
    tr = make_trajectory(kind, **params)
    dt = 1.0 / rate_hz
    ts = np.arange(0.0, tr.duration_s + 1.0, dt)
    refs, mids = tr.sample_many(ts), tr.sample_many(ts + dt / 2)
    pose = tr.start_pose() + np.asarray(offset)
    err = np.empty(len(ts))
    peak = 0.0
    for i, ref in enumerate(refs):
        e = tracking_error(pose, ref)
        err[i] = math.hypot(e[0], e[1])
        v, w = control_law(e, mids[i, 3], mids[i, 4], GAINS)
        v, w, _ = saturate_wheel_speeds(v, w, WHEEL_MAX, R_WHEEL, S_HALF)
        peak = max(peak, max_wheel_speed(v, w, R_WHEEL, S_HALF))
        pose = unicycle_arc(pose, v, w, dt)
    return ts, err, peak


GRID = list(itertools.product((-0.5, 0.0, 0.5), (-0.5, 0.0, 0.5),
                              (-math.pi / 2, 0.0, math.pi / 2)))


@pytest.mark.parametrize(("kind", "params"), [
    ("circle", {"radius_m": 3.0}),
    ("figure_eight", {"length_m": 10.0, "width_m": 5.0}),
])
def test_grid_of_initial_errors_converges_below_1mm(kind: str, params: dict[str, float]) -> None:
    worst = 0.0
    for offset in GRID:
        ts, err, peak = closed_loop(kind, offset, **params)
        assert peak <= WHEEL_MAX + 1e-9
        steady = err[ts > 25.0]
        worst = max(worst, float(np.max(steady)))
        assert np.max(steady) < 1e-3, f"{kind} from {offset}: steady-state {np.max(steady):.2e} m"
    assert worst > 0.0  # errors were really computed along the whole run


# --- V_r = 0 and V_r < 0 ---------------------------------------------------------------------
def test_pure_rotation_reference_is_tracked() -> None:
    """V_r = 0, ω_r = 0.5 (turn in place): e3 → 0 fast; e1² + e2² never grows and decays
    slowly because the rotation turns e2 into e1 (rate ≈ ω_r²/k1); V0 non-increasing."""
    w_r, dt = 0.5, 0.005
    pose = np.array([0.05, 0.03, -0.4])  # 5 cm behind, 3 cm to the side, 0.4 rad off
    e = tracking_error(pose, (0.0, 0.0, 0.0))
    v0_prev, d_prev = lyapunov(e, GAINS.k2), math.hypot(e[0], e[1])
    d_start = d_prev
    for k in range(1, 8001):
        ref = (0.0, 0.0, w_r * (k - 1) * dt)
        v, w = control_law(tracking_error(pose, ref), 0.0, w_r, GAINS)
        pose = unicycle_arc(pose, v, w, dt)
        e = tracking_error(pose, (0.0, 0.0, w_r * k * dt))
        v0, d = lyapunov(e, GAINS.k2), math.hypot(e[0], e[1])
        assert v0 <= v0_prev + 1e-9 and d <= d_prev + 1e-9
        v0_prev, d_prev = v0, d
        if k == 1000:
            assert abs(e[2]) < 1e-3  # heading converged after 5 s
    slow_rate = w_r**2 / GAINS.k1  # slow eigenvalue of (e1, e2): λ² + k1 λ + ω² = 0
    assert d < d_start * 3 * math.exp(-0.8 * slow_rate * 40.0)
    v, w = control_law(e, 0.0, w_r, GAINS)
    assert v == pytest.approx(0.0, abs=1e-3) and w == pytest.approx(w_r, abs=1e-6)


def test_zero_reference_only_corrects_e1_and_e3() -> None:
    """V_r = ω_r = 0 (end of a trajectory): V = k1 e1, ω = k3 sin e3, e2 cannot be corrected."""
    assert control_law([0.0, 0.3, 0.0], 0.0, 0.0, GAINS) == (0.0, 0.0)
    assert control_law([0.2, 0.3, 0.5], 0.0, 0.0, GAINS) == pytest.approx(
        (GAINS.k1 * 0.2, GAINS.k3 * math.sin(0.5)))


def test_reversing_reference_is_handled() -> None:
    """V_r < 0: a reference backing along −x at 0.3 m/s is tracked from a 0.3 m offset."""
    dt, v_r = 0.02, -0.3
    pose = np.array([0.2, 0.3, 0.2])
    for k in range(1500):
        ref = (v_r * k * dt, 0.0, 0.0)
        v, w = control_law(tracking_error(pose, ref), v_r, 0.0, GAINS)
        pose = unicycle_arc(pose, v, w, dt)
    e = tracking_error(pose, (v_r * 1500 * dt, 0.0, 0.0))
    assert np.max(np.abs(e)) < 1e-4
    assert v == pytest.approx(v_r, abs=1e-3)


# --- tuning ------------------------------------------------------------------------------------
def test_tuning_formulas() -> None:
    assert natural_frequency(0.5, 9.0) == pytest.approx(1.5)
    assert damping_ratio(0.5, 9.0, 2.4) == pytest.approx(0.8)
    assert damping_ratio(0.0, 9.0, 2.4) == math.inf
    g = gains_for(0.5, 1.5, 0.8)
    assert (g.k1, g.k2, g.k3) == pytest.approx((2.4, 9.0, 2.4))


def test_linearized_lateral_response_matches_second_order_model() -> None:
    """Small e2 on a straight line: e2(t) = e2₀·e^(−ζω_n t)(cos ω_d t + ζ/√(1−ζ²) sin ω_d t)."""
    v_r, dt, e2_0 = 0.5, 0.001, 0.01
    wn, zeta = natural_frequency(v_r, GAINS.k2), damping_ratio(v_r, GAINS.k2, GAINS.k3)
    wd = wn * math.sqrt(1 - zeta**2)
    pose = np.array([0.0, -e2_0, 0.0])  # reference on y = 0: e2 = +1 cm
    worst = 0.0
    for k in range(6000):
        t = k * dt
        ref = (v_r * t, 0.0, 0.0)
        e = tracking_error(pose, ref)
        model = e2_0 * math.exp(-zeta * wn * t) * (math.cos(wd * t)
                                                    + zeta / math.sqrt(1 - zeta**2) * math.sin(wd * t))
        worst = max(worst, abs(e[1] - model))
        v, w = control_law(e, v_r, 0.0, GAINS)
        pose = unicycle_arc(pose, v, w, dt)
    assert worst < 0.02 * e2_0

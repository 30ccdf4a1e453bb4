"""The diff-drive model: Eq. (1)/(2) with the 1/s fix, the exact arc and its Jacobians,
hand-derived values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agv_msgs_py.diff_drive import (
    DiffDriveError,
    arc_displacement,
    arc_jacobians,
    arc_terms,
    integrate_pose,
    integrate_wheel_angles,
    max_wheel_speed,
    twist_to_wheel_rates,
    unicycle_arc,
    wheel_increments_to_motion,
    wheel_rates_to_twist,
)

R = 0.1  # wheel radius [m]
S = 0.25  # half separation [m]


def test_wheel_rates_to_twist_hand_values() -> None:
    # V = r/2 (10 + 6) = 0.8 m/s; ω = r/(2s) (10 - 6) = 0.05 · 4 / 0.25 = 0.8 rad/s.
    v, w = wheel_rates_to_twist(10.0, 6.0, R, S)
    assert v == pytest.approx(0.8)
    assert w == pytest.approx(0.8)


def test_omega_row_carries_one_over_s() -> None:
    # Spinning in place: φ̇_R = -φ̇_L = 5 rad/s → rim speed 0.5 m/s, ω = 0.5 / s = 2 rad/s
    # (the printed r/2 would give 0.5 rad/s).
    v, w = wheel_rates_to_twist(5.0, -5.0, R, S)
    assert v == pytest.approx(0.0)
    assert w == pytest.approx(2.0)


def test_twist_wheel_rates_round_trip() -> None:
    rng = np.random.default_rng(1)
    for v, w in rng.uniform(-2.0, 2.0, size=(20, 2)):
        pr, pl = twist_to_wheel_rates(v, w, R, S)
        assert wheel_rates_to_twist(pr, pl, R, S) == pytest.approx((v, w))


def test_twist_to_wheel_rates_and_peak_hand_values() -> None:
    # φ̇ = (V ± s·ω)/r: (1 ± 0.25·2)/0.1 = (15, 5); turning on the spot ±0.25/0.1 = ±2.5.
    assert twist_to_wheel_rates(1.0, 2.0, R, S) == pytest.approx((15.0, 5.0))
    assert twist_to_wheel_rates(0.0, 1.0, R, S) == pytest.approx((2.5, -2.5))
    assert max_wheel_speed(-1.0, 2.0, R, S) == pytest.approx(15.0)  # (|V| + s·|ω|)/r


def test_wheel_increments_to_motion_hand_values() -> None:
    # Δs = 0.05 (2 + 1) = 0.15 m; Δθ = 0.05 (2 - 1) / 0.25 = 0.2 rad.
    ds, dth = wheel_increments_to_motion(2.0, 1.0, R, S)
    assert ds == pytest.approx(0.15)
    assert dth == pytest.approx(0.2)


@pytest.mark.parametrize("method", ["exact", "paper"])
def test_straight_line_is_the_same_for_both_methods(method: str) -> None:
    pose = integrate_pose([1.0, 2.0, 0.3], 4.0, 4.0, R, S, method)
    # Δs = 0.4 m along θ = 0.3.
    assert pose == pytest.approx([1.0 + 0.4 * math.cos(0.3), 2.0 + 0.4 * math.sin(0.3), 0.3])


def test_exact_step_lands_on_the_circle() -> None:
    # One quarter turn in a single step on a circle of radius V/ω = 1 m, from the origin
    # heading +x: the end point is (R sin θ, R (1 - cos θ)) = (1, 1).
    dth = math.pi / 2
    ds = 1.0 * dth
    # Δs = r/2 (φr + φl), Δθ = r/(2s) (φr - φl)  →  solve for the wheel increments.
    phr = (ds + S * dth) / R
    phl = (ds - S * dth) / R
    pose = integrate_pose([0.0, 0.0, 0.0], phr, phl, R, S, "exact")
    assert pose == pytest.approx([1.0, 1.0, math.pi / 2], abs=1e-12)


def test_exact_versus_paper_on_a_circle() -> None:
    """Drive a full circle (R = 1 m) in N steps with both methods.

    Exact: every pose is on the circle centred at (0, 1). Paper (cos(θ+Δθ)): each step
    is the exact chord rotated by Δθ/2 and stretched by ρ = (Δθ/2)/sin(Δθ/2), so the
    displacement after k steps is the exact one rotated by Δθ/2 and scaled by ρ.
    """
    n = 40
    dth = 2.0 * math.pi / n
    ds = 1.0 * dth
    phr, phl = (ds + S * dth) / R, (ds - S * dth) / R
    exact = [np.zeros(3)]
    paper = [np.zeros(3)]
    for _ in range(n):
        exact.append(integrate_pose(exact[-1], phr, phl, R, S, "exact"))
        paper.append(integrate_pose(paper[-1], phr, phl, R, S, "paper"))
    ex, pa = np.array(exact), np.array(paper)
    assert np.hypot(ex[:, 0], ex[:, 1] - 1.0) == pytest.approx(np.ones(n + 1), abs=1e-12)
    rho = (dth / 2) / math.sin(dth / 2)
    c, s = math.cos(dth / 2), math.sin(dth / 2)
    predicted = rho * np.column_stack([c * ex[:, 0] - s * ex[:, 1], s * ex[:, 0] + c * ex[:, 1]])
    assert pa[:, :2] == pytest.approx(predicted, abs=1e-12)
    # The paper's update leaves the circle: a quarter turn ends ~Δθ/2 · |d| off (d = (1, 1)).
    err = np.hypot(*(pa[n // 4, :2] - ex[n // 4, :2]))
    assert err == pytest.approx(math.sqrt(2) * abs(rho * complex(c, s) - 1.0), rel=1e-9)
    assert err > 0.1  # 40 steps per turn: Δθ = 9°, error ≈ 0.11 m
    # Headings are identical (Δθ is the same in both).
    assert pa[:, 2] == pytest.approx(ex[:, 2], abs=1e-12)


def test_tiny_turn_matches_straight_line_limit() -> None:
    a = integrate_pose([0.0, 0.0, 0.7], 3.0, 3.0 + 1e-12, R, S)
    b = integrate_pose([0.0, 0.0, 0.7], 3.0, 3.0, R, S)
    assert a[:2] == pytest.approx(b[:2], abs=1e-12)


def test_integrate_wheel_angles_equals_stepwise_integration() -> None:
    rng = np.random.default_rng(3)
    phr = np.cumsum(rng.uniform(0.0, 0.5, 30))
    phl = np.cumsum(rng.uniform(0.0, 0.5, 30))
    poses = integrate_wheel_angles([1.0, -1.0, 0.2], phr, phl, R, S)
    p = np.array([1.0, -1.0, 0.2])
    for k in range(1, 30):
        p = integrate_pose(p, phr[k] - phr[k - 1], phl[k] - phl[k - 1], R, S)
        assert poses[k] == pytest.approx(p)


def test_heading_is_wrapped() -> None:
    pose = integrate_pose([0.0, 0.0, 3.0], 10.0, -10.0, R, S)  # Δθ = 0.2 · 20 = 4 rad
    assert pose[2] == pytest.approx(3.0 + 4.0 - 2.0 * math.pi)


def test_invalid_inputs_raise() -> None:
    with pytest.raises(DiffDriveError, match="unknown integration method"):
        integrate_pose([0.0, 0.0, 0.0], 1.0, 1.0, R, S, method="euler")
    with pytest.raises(DiffDriveError, match="wheel_radius_m"):
        wheel_rates_to_twist(1.0, 1.0, 0.0, S)
    with pytest.raises(DiffDriveError, match="half_separation_m"):
        twist_to_wheel_rates(1.0, 1.0, R, -0.1)
    with pytest.raises(DiffDriveError, match="differ in length"):
        integrate_wheel_angles([0, 0, 0], [0.0, 1.0], [0.0], R, S)


# --- the arc's Jacobians (Eq. 7-8) -----------------------------------------------------------
@pytest.mark.parametrize("d_r, d_l", [(0.1, 0.1), (0.12, 0.08), (-0.05, 0.2), (0.3, -0.3),
                                      (1e-9, 0.0)])
def test_arc_jacobians_mean_is_the_exact_arc_of_integrate_pose(d_r: float, d_l: float) -> None:
    pose = np.array([1.0, -2.0, 2.9])
    delta, _, _ = arc_jacobians(pose[2], d_r, d_l, R, S)
    ref = integrate_pose(pose, d_r, d_l, R, S, "exact")
    got = pose + delta
    assert np.allclose(got[:2], ref[:2], atol=1e-14)
    assert math.isclose(math.remainder(got[2] - ref[2], 2 * math.pi), 0.0, abs_tol=1e-14)


def test_arc_jacobians_hand_values_straight_and_turn_on_the_spot() -> None:
    # Straight: Δs = r·Δφ = 0.1 m along θ = 90°.
    delta, A, W = arc_jacobians(math.pi / 2, 1.0, 1.0, R, S)
    assert np.allclose(delta, [0.0, 0.1, 0.0], atol=1e-15)
    assert np.allclose(A, [[1, 0, -0.1], [0, 1, 0], [0, 0, 1]], atol=1e-15)
    # W: ∂Δs/∂Δφ = r/2 = 0.05 along +y; ∂Δθ/∂Δφ_r = r/(2s) = 0.2 turns the chord left by
    # half of it, so ∂X/∂Δφ_r = −Δs/2 · 0.2 = −0.01 (and +0.01 for the left wheel).
    assert np.allclose(W, [[-0.01, 0.01], [0.05, 0.05], [0.2, -0.2]], atol=1e-15)
    # Turn on the spot: Δθ = r/(2s)·(Δφr − Δφl) = 0.1/0.5·2 = 0.4 rad (the 1/s fix).
    delta, _, W = arc_jacobians(0.0, 1.0, -1.0, R, S)
    assert np.allclose(delta, [0.0, 0.0, 0.4], atol=1e-15)
    assert np.allclose(W[2], [0.2, -0.2])


def test_arc_jacobians_match_finite_differences() -> None:
    th, d_r, d_l = 0.7, 0.31, 0.12
    _, A, W = arc_jacobians(th, d_r, d_l, R, S)
    eps = 1e-7

    def f(theta: float, a: float, b: float) -> np.ndarray:
        return arc_jacobians(theta, a, b, R, S)[0]

    dth = (f(th + eps, d_r, d_l) - f(th - eps, d_r, d_l)) / (2 * eps)
    assert np.allclose(A[:, 2], dth + [0, 0, 1], atol=1e-7)
    assert np.allclose(W[:, 0], (f(th, d_r + eps, d_l) - f(th, d_r - eps, d_l)) / (2 * eps),
                       atol=1e-7)
    assert np.allclose(W[:, 1], (f(th, d_r, d_l + eps) - f(th, d_r, d_l - eps)) / (2 * eps),
                       atol=1e-7)


def test_arc_terms_are_arc_jacobians_in_floats() -> None:
    delta, A, W = arc_jacobians(-2.1, 0.4, -0.15, R, S)
    terms = arc_terms(-2.1, 0.4, -0.15, R, S)
    assert list(terms[:3]) == delta.tolist()
    assert (-terms[1], terms[0]) == (A[0, 2], A[1, 2])
    assert list(terms[3:]) == W.ravel().tolist()


def test_arc_is_continuous_across_the_series_threshold() -> None:
    # Below |Δθ/2| = 1e-6 the chord uses 1 − h²/6: both sides agree to rounding.
    for h in (0.999999e-6, 1.000001e-6):
        dx, dy = arc_displacement(0.3, 2.0, 2.0 * h)
        # chord 2·sin(h)/h ≈ 2 (1 − h²/6) along 0.3 + h
        assert dx == pytest.approx(2.0 * (1 - h * h / 6) * math.cos(0.3 + h), rel=1e-15)
        assert dy == pytest.approx(2.0 * (1 - h * h / 6) * math.sin(0.3 + h), rel=1e-15)
    _, A0, W0 = arc_jacobians(0.3, 1.0, 1.0 - 0.999999e-5, R, S)
    _, A1, W1 = arc_jacobians(0.3, 1.0, 1.0 - 1.000001e-5, R, S)
    assert np.allclose(W0, W1, rtol=0.0, atol=1e-11) and np.allclose(A0, A1, atol=1e-11)


def test_increments_and_rates_are_one_linear_map() -> None:
    assert wheel_increments_to_motion(0.3, -0.7, R, S) == wheel_rates_to_twist(0.3, -0.7, R, S)
    with pytest.raises(DiffDriveError, match="wheel_radius_m"):
        arc_jacobians(0.0, 1.0, 1.0, math.nan, S)
    with pytest.raises(DiffDriveError, match="half_separation_m"):
        max_wheel_speed(1.0, 1.0, R, 0.0)


# --- the arc at constant (V, ω) ------------------------------------------------------------------
def test_unicycle_arc_hand_values() -> None:
    # a quarter circle of radius 2 m, counter-clockwise from the origin facing +x
    end = unicycle_arc([0.0, 0.0, 0.0], 1.0, 0.5, math.pi)
    assert end == pytest.approx([2.0, 2.0, math.pi / 2], abs=1e-12)
    # straight (ω = 0) along θ = 90°, and ω·dt below the series threshold
    assert unicycle_arc([1.0, 1.0, math.pi / 2], 0.5, 0.0, 2.0) == pytest.approx(
        [1.0, 2.0, math.pi / 2], abs=1e-12)
    tiny = unicycle_arc([0.0, 0.0, 0.0], 1.0, 1e-12, 1.0)
    assert tiny == pytest.approx([1.0, 0.5e-12, 1e-12], abs=1e-15)
    # exact: two half steps compose to one full step
    half = unicycle_arc(unicycle_arc([0.3, -0.2, 1.0], 0.7, -1.3, 0.4), 0.7, -1.3, 0.4)
    assert half == pytest.approx(unicycle_arc([0.3, -0.2, 1.0], 0.7, -1.3, 0.8), abs=1e-12)


def test_unicycle_arc_is_the_arc_of_arc_displacement() -> None:
    # Same arc, two forms: (V/ω)(sin(θ+Δθ) − sin θ, …) and the chord Δs·sinc(Δθ/2) at θ + Δθ/2.
    for v, w, dt in ((0.5, 0.4, 0.02), (-0.3, 2.0, 0.1), (1.0, -0.05, 1.0)):
        end = unicycle_arc([0.2, -0.4, 2.5], v, w, dt)
        dx, dy = arc_displacement(2.5, v * dt, w * dt)
        assert end == pytest.approx([0.2 + dx, -0.4 + dy, 2.5 + w * dt], abs=1e-14)

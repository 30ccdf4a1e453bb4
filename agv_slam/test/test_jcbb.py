"""Joint compatibility branch and bound (Neira & Tardós 2001) and predicted visibility."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from agv_slam.association import (
    ambiguous_pairings,
    associate_joint,
    compatible_pairs,
    gate_probability,
    joint_compatibility_bb,
    predicted_visible,
)
from agv_slam.chi2 import chi2_cdf_even_dof, chi2_quantile_even_dof
from agv_slam.ekf import EkfSlam
from agv_slam.landmark_lifecycle import TentativeLandmarks
from agv_slam.slam_config import SlamConfig
from tests.support import evaluation as ev

# --- χ² of even dof --------------------------------------------------------------------------


def test_chi2_even_dof_quantiles_match_the_tables() -> None:
    assert chi2_quantile_even_dof(0.99, 2) == pytest.approx(9.2103, abs=1e-4)
    assert chi2_quantile_even_dof(0.99, 4) == pytest.approx(13.2767, abs=1e-4)
    assert chi2_quantile_even_dof(0.95, 10) == pytest.approx(18.3070, abs=1e-4)
    assert chi2_quantile_even_dof(0.99, 20) == pytest.approx(37.5662, abs=1e-4)
    assert chi2_cdf_even_dof(chi2_quantile_even_dof(0.9, 16), 16) == pytest.approx(0.9, abs=1e-12)
    assert gate_probability(chi2_quantile_even_dof(0.99, 2)) == pytest.approx(0.99, abs=1e-12)
    with pytest.raises(ValueError, match="even"):
        chi2_cdf_even_dof(1.0, 3)


# --- the branch and bound on hand-made tables -----------------------------------------------------


def test_jcbb_prefers_the_jointly_compatible_pairing_and_reports_its_joint_nis() -> None:
    """Two detections, two landmarks, every pair individually compatible. The innovations
    share one large common error (σ 1 along the first component): the straight pairing
    has equal innovations (jointly consistent), the crossed one opposite ones."""
    pairs = np.array([[0, 0], [0, 1], [1, 0], [1, 1]], dtype=np.intp)
    nu = np.array([[0.5, 0.0], [1.5, 0.0], [-1.0, 0.0], [0.5, 0.0]])
    # common error c ~ N(0, 1) on component 0 of every pair + independent 0.1² noise
    J = np.tile(np.array([[1.0, 0.0], [0.0, 0.0]]), (4, 4))
    S = J + 0.01 * np.eye(8)
    chosen, nis, nodes, capped = joint_compatibility_bb(pairs, nu, S, 0.99, 1000)
    assert chosen == [0, 3] and not capped and nodes > 0
    sel = np.array([0, 1, 6, 7])
    v = nu.reshape(-1)[sel]
    assert nis == pytest.approx(float(v @ np.linalg.solve(S[np.ix_(sel, sel)], v)), rel=1e-12)
    # the crossed pairing (1: d0→l1, 2: d1→l0) is jointly incompatible
    sel = np.array([2, 3, 4, 5])
    v = nu.reshape(-1)[sel]
    assert float(v @ np.linalg.solve(S[np.ix_(sel, sel)], v)) > chi2_quantile_even_dof(0.99, 4)


def test_jcbb_node_budget_keeps_a_jointly_compatible_hypothesis() -> None:
    """8 detections × 8 landmarks all mutually compatible: the budget stops the search, the
    best hypothesis found so far (the first descent) is still jointly compatible."""
    m = 8
    pairs = np.array([(i, j) for i in range(m) for j in range(m)], dtype=np.intp)
    rng = np.random.default_rng(0)
    nu = rng.normal(0.0, 0.3, (pairs.shape[0], 2))
    S = np.eye(2 * pairs.shape[0])
    chosen, nis, nodes, capped = joint_compatibility_bb(pairs, nu, S, 0.99, 20)
    assert capped and nodes == 20
    assert len(chosen) == m  # the first descent pairs every detection
    assert len({int(pairs[p, 0]) for p in chosen}) == m
    assert len({int(pairs[p, 1]) for p in chosen}) == m
    assert nis <= chi2_quantile_even_dof(0.99, 2 * m)
    full = joint_compatibility_bb(pairs, nu, S, 0.99, 10_000_000)
    assert not full[3] and len(full[0]) == m and full[1] <= nis


def test_compatible_pairs_sorted_by_detection_then_distance() -> None:
    d2 = np.array([[5.0, 1.0, 20.0], [30.0, 40.0, 2.0]])
    assert compatible_pairs(d2, 9.21).tolist() == [[0, 1], [0, 0], [1, 2]]


# --- hand-made ambiguous scenes through the filter ------------------------------------------------


def _scene(landmarks: list[tuple[float, float]], sigma_xy: float, method: str,
           **cfg: object) -> EkfSlam:
    """Robot estimated at the origin with σ_xy (σ_θ 2 mrad), precise landmarks (σ 5 mm),
    no cross-covariance: the shared robot error dominates every innovation."""
    ekf = EkfSlam(ev.slam_config(association__method=method, **cfg))  # type: ignore[arg-type]
    for p in landmarks:
        ekf.add_landmark(_z_of(ekf, [p])[0])
    d = ekf.dim
    ekf.state.Pbuf[:d, :d] = 0.0  # hand-made covariance (block diagonal)
    ekf.state.Pbuf[:3, :3] = np.diag([sigma_xy ** 2, sigma_xy ** 2, 0.002 ** 2])
    ekf.state.Pbuf[3:d, 3:d] = 0.005 ** 2 * np.eye(d - 3)
    return ekf


def _z_of(ekf: EkfSlam, points: list[tuple[float, float]]) -> np.ndarray:
    """(range, bearing) of map points from the filter's estimated laser pose."""
    c = ekf.config
    x, y, th = ekf.pose()
    sx, sy = x + math.cos(th) * c.robot.laser_mount_x_m, y + math.sin(th) * c.robot.laser_mount_x_m
    p = np.asarray(points, dtype=float) - (sx, sy)
    return np.column_stack([np.hypot(p[:, 0], p[:, 1]), np.arctan2(p[:, 1], p[:, 0]) - th])


def test_two_rods_close_together_nn_discards_jcbb_pairs_both() -> None:
    """Rods 0.4 m apart, robot σ 0.25 m, the true robot 0.12 m off: both detections fall
    inside both gates. NN calls them ambiguous; only the straight pairing is jointly
    compatible (the crossed one asks for offsets of +0.52 and −0.28 m at once)."""
    rods = [(4.0, 0.2), (4.0, -0.2)]
    seen = [(4.0, 0.32), (4.0, -0.08)]  # as the estimate places them: shifted by +0.12 m
    nn = _scene(rods, 0.25, "nn")
    z = _z_of(nn, seen)
    a_nn = nn.associate(z)
    assert a_nn.matches == () and a_nn.ambiguous == (0, 1)
    jc = _scene(rods, 0.25, "jcbb")
    a = jc.associate(z)
    assert a.matches == ((0, 0), (1, 1)) and a.method == "jcbb"
    rep = jc.observe(z, 0.0)
    assert rep.updated == (0, 1) and rep.rejected == 0
    assert jc.pose()[1] == pytest.approx(-0.12, abs=0.01)  # the robot is found


def test_outlier_between_two_rods_is_rejected_not_mapped() -> None:
    """Rods at y = ±0.3, the robot 0.15 m off, a spurious detection between the rods,
    individually compatible with both. NN matches one rod only; JCBB pairs both rods and
    rejects the outlier by its joint NIS — it does not become a new landmark either."""
    rods = [(4.0, 0.3), (4.0, -0.3)]
    seen = [(4.0, 0.45), (4.0, -0.15), (4.0, 0.0)]  # rod 0, rod 1, outlier
    nn = _scene(rods, 0.2, "nn")
    z = _z_of(nn, seen)
    assert nn.associate(z).matches == ((0, 0),)
    jc = _scene(rods, 0.2, "jcbb")
    a = jc.associate(z)
    assert a.matches == ((0, 0), (1, 1)) and a.rejected == (2,)
    rep = jc.observe(z, 0.0)
    assert rep.updated == (0, 1) and rep.rejected == 1
    assert rep.tentative == 0 and len(jc.life.tentatives) == 0 and jc.n_landmarks == 2
    assert jc.pose()[1] == pytest.approx(-0.15, abs=0.01)


def test_shifted_constellation_nn_fails_jcbb_succeeds() -> None:
    """Four rods at irregular spacing, the robot 0.35 m off (σ 0.3 m): each detection is
    nearer to a wrong rod than to its own, NN leaves three of four as ambiguous. The
    shifted-by-one hypothesis needs inconsistent offsets (−0.25 and −0.55 m): JCBB finds
    the true one, all four pairings."""
    rods = [(5.0, 0.0), (5.0, 0.6), (5.0, 1.5), (5.0, 2.1)]
    seen = [(5.0, 0.35), (5.0, 0.95), (5.0, 1.85), (5.0, 2.45)]
    nn = _scene(rods, 0.3, "nn")
    z = _z_of(nn, seen)
    a_nn = nn.associate(z)
    assert len(a_nn.matches) <= 1 and len(a_nn.ambiguous) >= 3
    jc = _scene(rods, 0.3, "jcbb")
    a = jc.associate(z)
    assert a.matches == ((0, 0), (1, 1), (2, 2), (3, 3))
    jc.observe(z, 0.0)
    assert jc.pose()[1] == pytest.approx(-0.35, abs=0.01)


def test_jcbb_falls_back_to_nearest_neighbour_on_large_scenes() -> None:
    rods = [(5.0, 0.0), (5.0, 0.6), (5.0, 1.5), (5.0, 2.1)]
    seen = [(5.0, 0.35), (5.0, 0.95), (5.0, 1.85), (5.0, 2.45)]
    jc = _scene(rods, 0.3, "jcbb", association__jcbb_max_pairs=4)
    a = jc.associate(_z_of(jc, seen))
    assert a.method == "nn_fallback" and len(a.matches) <= 1


# --- predicted visibility -------------------------------------------------------------------------


def test_predicted_visible_range_field_of_view_and_occlusion() -> None:
    zhat = np.array([
        [9.0, 0.0],    # 0: beyond the range
        [3.0, 1.6],    # 1: outside the field of view
        [2.0, 0.3],    # 2: visible, hides 3
        [4.0, 0.3],    # 3: behind 2
        [4.0, 0.4],    # 4: 0.1 rad beside 3: asin(.1/2) + asin(.1/4) = 0.075 < 0.1, visible
        [4.0, 0.36],   # 5: 0.06 rad beside 2: hidden by it (< 0.075)
    ])
    vis = predicted_visible(zhat, 7.5, 1.48, 0.1)
    assert vis.tolist() == [False, False, True, False, True, False]
    assert predicted_visible(zhat, 7.5, 1.48, 0.0).tolist() == [False, False, True, True,
                                                                True, True]


def test_predicted_visible_min_range_still_lets_a_near_landmark_hide() -> None:
    """Below ``min_range_m`` a landmark is not predicted visible, but it still occludes."""
    zhat = np.array([[0.5, 0.3], [4.0, 0.3], [2.0, -0.2]])
    assert predicted_visible(zhat, 7.5, 1.48, 0.1, min_range_m=1.0).tolist() == [
        False, False, True]
    assert predicted_visible(zhat, 7.5, 1.48, 0.0, min_range_m=1.0).tolist() == [
        False, True, True]


# --- pairings the scan does not decide ---------------------------------------------------------


def _independent(nu: np.ndarray) -> np.ndarray:
    """S of independent unit-covariance innovations (one 2x2 identity per pair)."""
    return np.eye(2 * nu.shape[0])


def test_one_detection_with_two_landmarks_in_its_gate_is_ambiguous() -> None:
    """d² 1 and 4, both below the 9.21 gate: JCBB pairs the nearer, the scan cannot tell."""
    d2 = np.array([[1.0, 4.0]])
    pairs = compatible_pairs(d2, 9.21)
    nu = np.array([[1.0, 0.0], [2.0, 0.0]])
    S = _independent(nu)
    assert ambiguous_pairings(pairs, nu, S, [0], 0.99) == [0]
    plain = associate_joint(d2, pairs, nu, S, 9.21, 30.0, 100)
    assert plain.matches == ((0, 0),) and plain.ambiguous == ()
    unique = associate_joint(d2, pairs, nu, S, 9.21, 30.0, 100, unique=True)
    assert unique.matches == () and unique.ambiguous == (0,) and unique.rejected == ()
    assert unique.pairs == ()


def test_a_second_detection_decides_the_pairing() -> None:
    """Detection 0 is compatible with landmarks 0 (d² 1) and 1 (d² 4); detection 1 only with
    landmark 1. Swapping detection 0 onto landmark 1 would take detection 1's landmark:
    no jointly compatible alternative, so the pairing stands."""
    d2 = np.array([[1.0, 4.0], [np.inf, 0.5]])
    pairs = compatible_pairs(d2, 9.21)
    assert pairs.tolist() == [[0, 0], [0, 1], [1, 1]]
    nu = np.array([[1.0, 0.0], [2.0, 0.0], [0.0, 0.7]])
    S = _independent(nu)
    assoc = associate_joint(d2, pairs, nu, S, 9.21, 30.0, 100, unique=True)
    assert assoc.matches == ((0, 0), (1, 1)) and assoc.ambiguous == ()


def test_an_alternative_that_breaks_joint_compatibility_does_not_make_it_ambiguous() -> None:
    """Both pairs of detection 0 are individually compatible, but the innovations share a
    common error with detection 1's (correlated S): with landmark 1 the joint NIS is
    beyond χ²(4) at 99 % (13.28), so landmark 0 is decided."""
    d2 = np.array([[0.5, 8.0], [np.inf, 0.5]])
    pairs = compatible_pairs(d2, 9.21)
    nu = np.array([[0.5, 0.0], [-2.8, 0.0], [0.6, 0.0]])
    # component 0 of every pair: common variance 0.9 + own 0.1; component 1: unit
    S = np.eye(6)
    for a in (0, 2, 4):
        for b in (0, 2, 4):
            S[a, b] = 0.9 + (0.1 if a == b else 0.0)
    # hand check: joint NIS of {(0,1), (1,1)} is far beyond 13.28 (opposite, correlated)
    r = [2, 3, 4, 5]
    nis_alt = float(nu.reshape(-1)[r] @ np.linalg.solve(S[np.ix_(r, r)], nu.reshape(-1)[r]))
    assert nis_alt > 13.28
    assoc = associate_joint(d2, pairs, nu, S, 9.21, 30.0, 100, unique=True)
    assert assoc.matches == ((0, 0), (1, 1))


# --- tentative span and drift -------------------------------------------------------------------


def test_tentative_span_and_least_squares_speed() -> None:
    t = TentativeLandmarks(radius_m=0.5)
    for k in range(5):  # 0.05 m/s along x, sightings 1 s apart
        idx, n = t.sight(np.array([1.0 + 0.05 * k, 2.0]), 10.0 + k)
    assert (idx, n) == (0, 5)
    span, speed = t.span_and_speed(0)
    assert span == pytest.approx(4.0) and speed == pytest.approx(0.05)
    s = TentativeLandmarks(radius_m=0.5)
    for k, dy in enumerate((0.02, -0.02, 0.02, -0.02)):  # static, symmetric noise
        s.sight(np.array([3.0, 1.0 + dy]), float(k))
    # slope of +-0.02 alternating over t = 0..3: Σ(t - 1.5)(y - ȳ) / Σ(t - 1.5)² = -0.04/5
    assert s.span_and_speed(0)[1] == pytest.approx(0.008)
    s.remove(0)
    assert len(s) == 0 and len(s.sums) == 0 and len(s.first_seen_s) == 0


def test_moving_object_never_enters_the_state_a_static_rod_does() -> None:
    """A detection drifting at 0.1 m/s and a static rod, 1.5 sightings/s for 10 s: with a 3 s
    span and a 0.03 m/s bound only the rod becomes a landmark."""
    def run(cfg: SlamConfig) -> tuple[EkfSlam, int]:
        ekf = EkfSlam(cfg)
        mapped = 0
        for k in range(15):
            t = k / 1.5
            rod = np.array([3.0, 1.0])
            walker = np.array([2.0 + 0.1 * t, -1.5])
            z = np.array([[math.hypot(*p), math.atan2(p[1], p[0])] for p in (rod, walker)])
            mapped += len(ekf.observe(z, t).initialized)
        return ekf, mapped

    plain = ev.slam_config(landmarks=ev.FULL_LOOKS, landmarks__tentative_radius_m=0.3,
                       landmarks__tentative_timeout_s=5.0)
    # without the checks the walker is mapped, again each time it walks out of its gate
    assert run(plain)[1] > 2
    cfg = replace(plain, landmarks=replace(plain.landmarks, tentative_min_span_s=3.0,
                                           tentative_max_speed_m_s=0.03))
    ekf, mapped = run(cfg)
    assert ekf.n_landmarks == 1 and mapped == 1  # the rod, 3 m ahead of the laser (mounted 0.45 m forward)
    assert np.allclose(ekf.landmarks()[0], [3.0 + cfg.robot.laser_mount_x_m, 1.0], atol=1e-9)

"""EKF-SLAM core: Eq. (7)-(8) against hand/finite-difference references, structure, accuracy."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agv_msgs_py.config import ConfigError
from agv_msgs_py.robot_description import RobotDescription
from agv_slam.association import (
    associate_nearest_neighbour,
    mahalanobis_table,
)
from agv_slam.chi2 import chi2_quantile_even_dof
from agv_slam.ekf import EkfSlam, SlamError
from agv_slam.landmark_lifecycle import TentativeLandmarks
from agv_slam.slam_config import SlamConfig
from tests.support import evaluation as ev


def _obs_of(ekf: EkfSlam, point: np.ndarray) -> np.ndarray:
    """True (range, bearing) of a map point from the filter's current laser pose."""
    c = ekf.config
    x, y, th = ekf.pose()
    sx = x + math.cos(th) * c.robot.laser_mount_x_m - math.sin(th) * c.robot.laser_mount_y_m
    sy = y + math.sin(th) * c.robot.laser_mount_x_m + math.cos(th) * c.robot.laser_mount_y_m
    d = point - (sx, sy)
    b = math.atan2(d[1], d[0]) - th - c.robot.laser_mount_yaw_rad
    return np.array([math.hypot(*d), math.atan2(math.sin(b), math.cos(b))])


def _filled(n: int = 4, **cfg: object) -> EkfSlam:
    """A filter with ``n`` landmarks and non-trivial cross-covariances."""
    robot = RobotDescription(laser_mount_y_m=0.05, laser_mount_yaw_rad=0.1)
    ekf = EkfSlam(SlamConfig(initial_sigma_xy_m=0.05, initial_sigma_yaw_rad=0.02, robot=robot,
                             **cfg))  # type: ignore[arg-type]
    for k in range(n):
        ekf.add_landmark([2.0 + k, -0.6 + 0.4 * k])
        ekf.predict(0.3, 0.2 + 0.05 * k)
    return ekf


# --- prediction (Eq. 7-8) ------------------------------------------------------------------
def test_prediction_touches_only_robot_rows_and_columns() -> None:
    ekf = _filled(3)
    P0, x0 = ekf.P.copy(), ekf.x.copy()
    _, A, W = ekf.motion_jacobians(0.2, 0.1)
    q = ekf.wheel_noise(0.2, 0.1)
    ekf.predict(0.2, 0.1)
    P1 = ekf.P
    assert np.array_equal(P1[3:, 3:], P0[3:, 3:])  # landmark block untouched
    assert np.array_equal(ekf.x[3:], x0[3:])
    assert np.allclose(P1[:3, 3:], A @ P0[:3, 3:], atol=1e-15)
    assert np.allclose(P1[:3, :3], A @ P0[:3, :3] @ A.T + W @ np.diag(q) @ W.T, atol=1e-15)
    assert np.array_equal(P1, P1.T)


def test_wheel_noise_grows_with_the_angle_turned_plus_floor() -> None:
    cfg = ev.slam_config(noise__wheel_var_per_rad=1e-4, noise__wheel_floor_rad=1e-3)
    ekf = EkfSlam(cfg)
    assert np.allclose(ekf.wheel_noise(0.0, -2.0), [1e-6, 2e-4 + 1e-6])


# --- observation model ----------------------------------------------------------------------
def test_observation_jacobians_match_finite_differences() -> None:
    ekf = _filled(3)
    zhat, HR, HL = ekf.predicted_observations()
    eps = 1e-7
    for j in range(3):
        for k in range(3):
            for sign, store in ((1, "p"), (-1, "m")):
                ekf.state.xbuf[k] += sign * eps
                z = ekf.predicted_observations([j])[0][0]
                ekf.state.xbuf[k] -= sign * eps
                if store == "p":
                    zp = z
                else:
                    zm = z
            assert np.allclose(HR[j][:, k], (zp - zm) / (2 * eps), atol=1e-6)
        for k in range(2):
            a = 3 + 2 * j + k
            ekf.state.xbuf[a] += eps
            zp = ekf.predicted_observations([j])[0][0]
            ekf.state.xbuf[a] -= 2 * eps
            zm = ekf.predicted_observations([j])[0][0]
            ekf.state.xbuf[a] += eps
            assert np.allclose(HL[j][:, k], (zp - zm) / (2 * eps), atol=1e-6)
        assert np.allclose(zhat[j], _obs_of(ekf, ekf.landmarks()[j]), atol=1e-12)


def test_innovation_covariances_equal_dense_h_p_ht_plus_r() -> None:
    ekf = _filled(4)
    _, HR, HL = ekf.predicted_observations()
    S = ekf.innovation_covariances(HR, HL)
    Ssub = ekf.innovation_covariances(HR[[1, 3]], HL[[1, 3]], indices=[1, 3])
    for j in range(4):
        H = np.zeros((2, ekf.dim))
        H[:, :3] = HR[j]
        H[:, 3 + 2 * j: 5 + 2 * j] = HL[j]
        assert np.allclose(S[j], H @ ekf.P @ H.T + ekf.measurement_covariance(), atol=1e-15)
    assert np.allclose(Ssub, S[[1, 3]], atol=1e-15)


# --- update -------------------------------------------------------------------------------
@pytest.mark.parametrize("joseph", [False, True])
def test_update_equals_the_dense_textbook_ekf(joseph: bool) -> None:
    ekf = _filled(4, joseph_update=joseph)
    x0, P0 = ekf.x.copy(), ekf.P.copy()
    j, z = 2, _obs_of(ekf, ekf.landmarks()[2]) + [0.03, -0.01]
    zhat, HR, HL = ekf.predicted_observations([j])
    H = np.zeros((2, ekf.dim))
    H[:, :3], H[:, 3 + 2 * j: 5 + 2 * j] = HR[0], HL[0]
    R = ekf.measurement_covariance()
    S = H @ P0 @ H.T + R
    K = P0 @ H.T @ np.linalg.inv(S)
    nu = z - zhat[0]
    IKH = np.eye(ekf.dim) - K @ H
    P_ref = IKH @ P0 @ IKH.T + K @ R @ K.T  # Joseph form, dense
    nis = ekf.update(j, z)
    assert np.allclose(ekf.x, x0 + K @ nu, atol=1e-13)
    assert np.allclose(ekf.P, P_ref, atol=1e-13)
    assert nis == pytest.approx(float(nu @ np.linalg.solve(S, nu)), rel=1e-10)
    assert np.array_equal(ekf.P, ekf.P.T)  # exactly symmetric, no symmetrization pass


def test_landmark_initialization_covariance_and_cross_terms() -> None:
    ekf = _filled(2)
    P0 = ekf.P.copy()
    z = np.array([3.2, 0.4])
    c = ekf.config
    _x, _y, th = ekf.pose()
    phi = th + c.robot.laser_mount_yaw_rad + z[1]
    mx, my = c.robot.laser_mount_x_m, c.robot.laser_mount_y_m
    # Hand-derived G_R = ∂g/∂(X, Y, θ) and G_z = ∂g/∂(r, b) of
    # g = S(x) + r·(cos φ, sin φ), S = (X, Y) + R(θ)(mx, my).
    G_R = np.array([[1, 0, -math.sin(th) * mx - math.cos(th) * my - z[0] * math.sin(phi)],
                    [0, 1, math.cos(th) * mx - math.sin(th) * my + z[0] * math.cos(phi)]])
    G_z = np.array([[math.cos(phi), -z[0] * math.sin(phi)], [math.sin(phi), z[0] * math.cos(phi)]])
    j = ekf.add_landmark(z)
    a = 3 + 2 * j
    R = ekf.measurement_covariance()
    assert np.allclose(ekf.P[a:a + 2, a:a + 2], G_R @ P0[:3, :3] @ G_R.T + G_z @ R @ G_z.T,
                       atol=1e-15)
    assert np.allclose(ekf.P[a:a + 2, :a], G_R @ P0[:3, :a], atol=1e-15)
    assert np.array_equal(ekf.P, ekf.P.T)
    assert np.allclose(_obs_of(ekf, ekf.landmarks()[j]), z, atol=1e-12)
    assert np.linalg.eigvalsh(ekf.P).min() > -1e-12


def test_capacity_grows_amortized_and_keeps_the_state() -> None:
    ekf = EkfSlam(ev.slam_config(landmarks__initial_capacity=2, landmarks__max_count=40))
    caps = []
    for k in range(40):
        ekf.add_landmark([1.0 + 0.1 * k, 0.02 * k])
        ekf.predict(0.01, 0.011)
        caps.append(ekf.capacity)
    assert sorted(set(caps)) == [2, 4, 8, 16, 32, 40]  # doubling, capped at the maximum
    ref = ekf.P.copy()
    assert ekf.n_landmarks == 40 and ekf.P.shape == (83, 83)
    assert np.array_equal(ref, ref.T) and np.linalg.eigvalsh(ref).min() > -1e-12
    with pytest.raises(SlamError, match="full.*max_landmarks=40"):
        ekf.add_landmark([5.0, 0.0])


def test_errors_carry_context() -> None:
    ekf = _filled(1)
    with pytest.raises(SlamError, match="non-finite wheel increment.*d_phi_r=nan"):
        ekf.predict(math.nan, 0.0)
    with pytest.raises(SlamError, match="no such landmark.*landmark=5"):
        ekf.update(5, [1.0, 0.0])
    with pytest.raises(SlamError, match="non-finite observation"):
        ekf.update(0, [math.inf, 0.0])
    with pytest.raises(SlamError, match="invalid observation"):
        ekf.add_landmark([0.0, 0.1])
    with pytest.raises(ConfigError, match="new_landmark_chi2"):
        ev.slam_config(association__gate_chi2=9.0, association__new_landmark_chi2=5.0)


def test_chi2_two_dof_quantile_closed_form() -> None:
    assert chi2_quantile_even_dof(0.95, 2) == pytest.approx(5.991, abs=1e-3)
    assert chi2_quantile_even_dof(0.99, 2) == pytest.approx(9.210, abs=1e-3)
    assert chi2_quantile_even_dof(0.95, 2) == pytest.approx(5.991, abs=1e-3)
    assert chi2_quantile_even_dof(0.975, 60) == pytest.approx(83.298, abs=1e-2)


# --- association ------------------------------------------------------------------------------
def test_nearest_neighbour_rules_on_a_hand_table() -> None:
    gate, new = 9.21, 30.0
    d2 = np.array([
        [1.0, 50.0, 80.0],    # 0: clear match with landmark 0
        [60.0, 70.0, 90.0],   # 1: far from all -> new
        [15.0, 40.0, 99.0],   # 2: between gate and new threshold -> ambiguous
        [50.0, 2.0, 3.0],     # 3: two landmarks inside the gate -> ambiguous
        [0.5, 40.0, 70.0],    # 4: also wants landmark 0 and is closer -> wins, 0 discarded
    ])
    a = associate_nearest_neighbour(d2, gate, new)
    assert a.matches == ((4, 0),)
    assert a.new == (1,)
    assert a.ambiguous == (0, 2, 3)
    empty = associate_nearest_neighbour(np.zeros((2, 0)), gate, new)
    assert empty.new == (0, 1) and not empty.matches


def test_mahalanobis_table_hand_values_and_bearing_wrap() -> None:
    S = np.array([[[0.01, 0.0], [0.0, 0.0004]]])
    z = np.array([[2.1, math.pi - 0.01], [2.0, 0.0]])
    zhat = np.array([[2.0, -math.pi + 0.01]])
    d2 = mahalanobis_table(z, zhat, S)
    assert d2[0, 0] == pytest.approx(0.1 ** 2 / 0.01 + 0.02 ** 2 / 0.0004)
    assert d2[1, 0] == pytest.approx((math.pi - 0.01) ** 2 / 0.0004)


def test_tentative_list_counts_merges_and_expires() -> None:
    t = TentativeLandmarks(radius_m=0.1)
    assert t.sight(np.array([1.0, 1.0]), 0.0) == (0, 1)
    assert t.sight(np.array([1.05, 1.0]), 0.1) == (0, 2)
    assert np.allclose(t.points[0], [1.025, 1.0])
    assert t.sight(np.array([1.02, 1.0]), 0.1, exclude={0}) == (1, 1)  # same scan: no merge
    assert t.expire(5.0, timeout_s=1.0) == 2 and len(t) == 0


def test_one_off_spurious_detection_never_enters_the_state() -> None:
    ekf = EkfSlam(SlamConfig(landmarks=ev.FULL_LOOKS))
    rod = np.array([3.0, 1.0])
    ghost = _obs_of(ekf, np.array([2.0, -2.0]))
    rep = ekf.observe(np.vstack([_obs_of(ekf, rod), ghost]), 0.0)
    assert rep.tentative == 2 and ekf.n_landmarks == 0
    for k in range(1, 3):
        rep = ekf.observe(_obs_of(ekf, rod)[None], 0.04 * k)
    assert rep.initialized == (0,) and ekf.n_landmarks == 1
    rep = ekf.observe(_obs_of(ekf, rod)[None], 0.2)
    assert rep.updated == (0,) and ekf.n_landmarks == 1
    # The ghost's tentative expires without ever entering the state.
    ekf.observe(np.zeros((0, 2)), 10.0)
    assert len(ekf.life.tentatives) == 0 and ekf.n_landmarks == 1


def test_invalid_detections_are_refused_not_fatal() -> None:
    ekf = EkfSlam(SlamConfig(landmarks=ev.FIRST_SIGHTING))
    rep = ekf.observe([[math.nan, 0.1], [0.0, 0.2], [2.0, 0.3]], 0.0)
    assert rep.refused == 2 and rep.initialized == (0,)


# --- whole laps -----------------------------------------------------------------------------
def _no_duplicates(landmarks: np.ndarray, rods: np.ndarray, radius_m: float = 0.3) -> None:
    d = np.hypot(landmarks[:, None, 0] - rods[None, :, 0], landmarks[:, None, 1] - rods[None, :, 1])
    per_rod = np.count_nonzero(d < radius_m, axis=0)
    assert per_rod.max() <= 1, f"duplicated rods: {np.flatnonzero(per_rod > 1)}"


def test_synthetic_lap_accuracy_and_no_duplicates() -> None:
    cfg = ev.lap_config()
    lap = ev.synthetic_lap(cfg, np.random.default_rng(7))
    res = ev.run_pipeline(lap, cfg)
    rmse = ev.position_rmse(res.poses, lap.true_poses)
    dist, _idx = ev.match_landmarks(res.landmarks, lap.rods)
    assert rmse <= 0.03, rmse
    assert res.landmarks.shape[0] == lap.rods.shape[0]  # every rod, once
    assert float(np.sqrt(np.mean(dist ** 2))) <= 0.03
    _no_duplicates(res.landmarks, lap.rods)
    P = res.pipeline.ekf.P
    assert np.array_equal(P, P.T)
    assert np.linalg.eigvalsh(P).min() > -1e-12 * np.abs(P).max()


def test_robot_nees_over_monte_carlo_laps_is_inside_the_95_percent_band() -> None:
    """Mean NEES of the 3-dof pose over N = 20 runs vs the χ²(3N)/N 95 % band.

    The remaining heading-linearization inconsistency (see agv_slam.ekf) must stay
    small enough: the time average of the run-averaged NEES lies inside the band, and
    so does the run-averaged NEES at ≥ 80 % of the time steps (not 95 %: the steps of
    one run are strongly correlated, so whole stretches leave the band together; the
    per-run time means range from 1.5 to 7.5 for a consistent filter).
    """
    n_runs = 20
    cfg = ev.lap_config()
    nees = []
    for run in range(n_runs):
        lap = ev.synthetic_lap(cfg, np.random.default_rng(1000 + run), obs_rate_hz=5.0)
        res = ev.run_pipeline(lap, cfg)
        nees.append(ev.pose_nees(res.poses, res.covariances, lap.true_poses))
    mean_nees = np.mean(nees, axis=0)[1:]
    lo = chi2_quantile_even_dof(0.025, 3 * n_runs) / n_runs
    hi = chi2_quantile_even_dof(0.975, 3 * n_runs) / n_runs
    inside = np.mean((mean_nees >= lo) & (mean_nees <= hi))
    assert inside >= 0.80, f"only {inside:.0%} of steps inside [{lo:.2f}, {hi:.2f}]"
    assert lo <= float(mean_nees.mean()) <= hi, mean_nees.mean()


def test_simulated_lap_with_detector_meets_the_accuracy_targets() -> None:
    """agv_hw_sim core + detector core: pose and landmark RMSE ≤ 3 cm, no duplicate rods."""
    lap = ev.simulated_lap(seed=3)
    cfg = ev.lap_config()
    res = ev.run_pipeline(lap, cfg)
    rmse = ev.position_rmse(res.poses, lap.true_poses)
    dist, _idx = ev.match_landmarks(res.landmarks, lap.rods)
    on_rod = dist < 0.3
    assert rmse <= 0.03, rmse
    assert float(np.sqrt(np.mean(dist[on_rod] ** 2))) <= 0.03
    assert np.count_nonzero(on_rod) >= 14  # nearly every rod of the world is mapped
    _no_duplicates(res.landmarks, lap.rods)
    # Anything mapped that is not a rod is a persistent static feature (a box corner),
    # not noise: the tentative list keeps one-off detections out.
    assert np.count_nonzero(~on_rod) <= 2
    assert res.pipeline.stats.errors == 0


def test_scan_of_10_observations_against_100_landmarks_updates_each_once() -> None:
    """10 observations of 10 of 100 mapped rods: each one matched, no landmark added.

    The time of this scan is a benchmark figure (bench/bench_ekf.py), not a test. The 90
    rods never re-observed would be retired by their existence evidence: none here."""
    ekf = EkfSlam(ev.slam_config(landmarks=ev.NO_EVIDENCE, landmarks__max_count=200,
                             landmarks__initial_capacity=128))
    pts = np.array([[1.0 + 0.9 * (i % 10), -4.5 + 0.9 * (i // 10)] for i in range(100)])
    for p in pts:
        ekf.add_landmark(_obs_of(ekf, p))
        ekf.predict(0.01, 0.01)
    rng = np.random.default_rng(0)
    lms = ekf.landmarks()[::10]
    scans = [np.array([_obs_of(ekf, p) for p in lms]) + rng.normal(0, [0.01, 0.003], (10, 2))
             for _ in range(30)]
    for z in scans:
        rep = ekf.observe(z, 0.0)
        assert sorted(rep.updated) == list(range(0, 100, 10))
    assert ekf.n_landmarks == 100


def test_a_tentative_needs_sightings_spanning_tentative_min_span_s() -> None:
    """A leg that stands still for 0.4 s (a walking person's stance) is sighted 10 times but
    never mapped with a 1.5 s span; a rod seen at 25 Hz enters after 1.5 s of sightings."""
    ekf = EkfSlam(ev.slam_config(landmarks__tentative_min_span_s=1.5))
    rod, leg = np.array([3.0, 0.5]), np.array([2.0, -0.8])
    entered_s = None
    for k in range(60):
        t = 0.04 * k
        pts = [rod] + ([leg] if k < 10 else [])
        rep = ekf.observe(np.array([_obs_of(ekf, p) for p in pts]), t)
        if rep.initialized and entered_s is None:
            entered_s = t
    assert entered_s == pytest.approx(1.52)  # the first sighting spanning >= 1.5 s
    assert ekf.n_landmarks == 1 and np.allclose(ekf.landmarks()[0], rod, atol=0.02)
    tl = TentativeLandmarks(radius_m=0.1)
    tl.sight(np.array([0.0, 0.0]), 1.0)
    tl.sight(np.array([0.05, 0.0]), 1.7)
    assert tl.span_s(0) == pytest.approx(0.7)

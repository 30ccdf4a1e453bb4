"""Online odometry calibration: scale factors of the wheel radii and separation in the state."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agv_msgs_py.diff_drive import arc_terms
from agv_msgs_py.robot_description import RobotDescription
from agv_slam.ekf import EkfSlam, SlamError
from agv_slam.motion_model import CalibratedBlock, calibrated_arc, predict_calibrated_block
from agv_slam.slam_config import SlamConfig
from agv_slam.slam_pipeline import SlamPipeline
from tests.support import evaluation as ev

#: +0.4 % left radius, -0.3 % right radius, +1.2 % separation (the hard profile's body).
TRUE_SCALES = (1.004, 0.997, 1.012)


def _filled(n: int = 5, **cfg: object) -> EkfSlam:
    """A calibrating filter with n landmarks and P correlated across pose, scales, map."""
    ekf = EkfSlam(ev.slam_config(initial_sigma_xy_m=0.05, initial_sigma_yaw_rad=0.02,
                             noise__calibrate_odometry=True, noise__calibration_initial_sigma=0.02,
                             robot=RobotDescription(laser_mount_y_m=0.05), **cfg))  # type: ignore[arg-type]
    for k in range(n):
        ekf.add_landmark([2.0 + 0.7 * k, -0.8 + 0.4 * k])
        ekf.predict(0.3, 0.2 + 0.05 * k)
    return ekf


def _arc(theta: float, k: np.ndarray, d_r: float, d_l: float) -> np.ndarray:
    return np.array(calibrated_arc(theta, tuple(k), d_r, d_l, 0.1, 0.25)[:3])


def test_calibrated_arc_is_the_arc_of_the_scaled_wheels_and_its_jacobians_match_finite_differences(
        ) -> None:
    rng = np.random.default_rng(3)
    for _ in range(50):
        th = rng.uniform(-math.pi, math.pi)
        k = rng.uniform(0.97, 1.03, 3)
        d_r, d_l = rng.uniform(-1.0, 1.0, 2)
        dx, dy, dth, W, B = calibrated_arc(th, tuple(k), d_r, d_l, 0.1, 0.25)
        # the arc of a robot with radii k_R r, k_L r and half separation k_s s, by hand
        ds = 0.5 * (k[1] * 0.1 * d_r + k[0] * 0.1 * d_l)
        dth_hand = (k[1] * 0.1 * d_r - k[0] * 0.1 * d_l) / (2 * k[2] * 0.25)
        chord = ds * (math.sin(dth_hand / 2) / (dth_hand / 2) if dth_hand else 1.0)
        assert (dx, dy, dth) == pytest.approx(
            (chord * math.cos(th + dth_hand / 2), chord * math.sin(th + dth_hand / 2), dth_hand),
            abs=1e-14)
        e = 1e-6
        W_fd = np.column_stack([(_arc(th, k, d_r + e, d_l) - _arc(th, k, d_r - e, d_l)) / (2 * e),
                                (_arc(th, k, d_r, d_l + e) - _arc(th, k, d_r, d_l - e)) / (2 * e)])
        B_fd = np.column_stack([(_arc(th, k + u, d_r, d_l) - _arc(th, k - u, d_r, d_l)) / (2 * e)
                                for u in np.eye(3) * e])
        assert np.allclose(W, W_fd, atol=1e-9) and np.allclose(B, B_fd, atol=1e-9)
    # unit scales: the nominal arc and W of Eq. (7)-(8)
    dx, dy, dth, W, _ = calibrated_arc(0.3, (1.0, 1.0, 1.0), 0.5, 0.2, 0.1, 0.25)
    ref = arc_terms(0.3, 0.5, 0.2, 0.1, 0.25)
    assert (dx, dy, dth) == pytest.approx(ref[:3], abs=1e-16)
    assert W.reshape(-1) == pytest.approx(ref[3:], abs=1e-15)


def test_calibrated_prediction_is_the_dense_linearized_propagation() -> None:
    """P ← F P Fᵀ + G Q Gᵀ + Q_k over the whole state (pose, scales, landmarks)."""
    ekf = _filled(4, noise__calibration_random_walk_sigma=1e-3)
    c = ekf.config
    x0, P0 = ekf.x.copy(), ekf.P.copy()
    d_r, d_l = 0.42, 0.17
    dx, dy, dth, W, B = calibrated_arc(float(x0[2]), tuple(x0[3:6]), d_r, d_l,
                                       c.robot.wheel_radius_m, c.robot.half_separation_m)
    F = np.eye(ekf.dim)
    F[0, 2], F[1, 2] = -dy, dx
    F[:3, 3:6] = B
    G = np.zeros((ekf.dim, 2))
    G[:3] = W
    Q = np.diag(ekf.wheel_noise(d_r, d_l))
    rolled = 0.5 * (x0[4] * 0.1 * d_r + x0[3] * 0.1 * d_l)
    Qk = np.zeros((ekf.dim, ekf.dim))
    Qk[3:6, 3:6] = 1e-6 * rolled * np.eye(3)
    ekf.predict(d_r, d_l)
    assert np.allclose(ekf.P, F @ P0 @ F.T + G @ Q @ G.T + Qk, rtol=0.0, atol=1e-15)
    x_ref = x0.copy()
    x_ref[:3] += (dx, dy, dth)
    assert np.allclose(ekf.x, x_ref, atol=1e-15)
    assert np.array_equal(ekf.P, ekf.P.T)
    assert np.linalg.eigvalsh(ekf.P).min() > 0.0


def test_predicted_robot_block_is_what_predict_gives_bit_for_bit() -> None:
    ekf = _filled(3)
    incs = [(0.3, 0.1), (0.2, 0.25), (-0.1, 0.05)]
    pose, cov = ekf.motion.propagate(ekf.robot_block(), incs)
    b = ekf.robot_block()
    assert isinstance(b, CalibratedBlock)
    for d_r, d_l in incs:
        ekf.predict(d_r, d_l)
    assert np.array_equal(pose, ekf.pose()) and np.array_equal(cov, ekf.pose_covariance())
    b2, _ = predict_calibrated_block(b, 0.0, 0.0, 0.1, 0.25, 0.0, 0.0, 0.0)
    assert np.array_equal(b2.x, b.x)  # no motion, no noise: nothing changes


def test_landmark_columns_follow_the_scales_everywhere() -> None:
    """Initialization, deletion (exact marginal), fusion and the scale queries with the
    landmarks at column 6."""
    ekf = _filled(5)
    assert ekf.landmark_offset == 6 and ekf.dim == 16
    assert ekf.landmarks()[0] == pytest.approx(ekf.x[6:8])
    assert ekf.landmark_covariances()[4] == pytest.approx(ekf.P[14:16, 14:16])
    # a new landmark's cross terms with the scales: G_R P_R,k
    P0 = ekf.P.copy()
    j = ekf.add_landmark([3.0, 0.2])
    a = 6 + 2 * j
    th = ekf.x[2]
    phi = th + 0.2
    G_R = np.array([[1.0, 0.0, -(math.sin(th) * 0.45 + math.cos(th) * 0.05) - 3.0 * math.sin(phi)],
                    [0.0, 1.0, math.cos(th) * 0.45 - math.sin(th) * 0.05 + 3.0 * math.cos(phi)]])
    assert np.allclose(ekf.P[a:a + 2, 3:6], G_R @ P0[:3, 3:6], atol=1e-15)
    # deletion keeps the pose and the scales and is the Gaussian marginal, exactly
    x0, P0 = ekf.x.copy(), ekf.P.copy()
    ekf.marginalize_landmarks([4, 1])
    keep = np.r_[0:6, 6:8, 10:14, 16:18]
    assert np.array_equal(ekf.x, x0[keep])
    assert np.array_equal(ekf.P, P0[np.ix_(keep, keep)])
    # fusion L_0 = L_3: the exact update of the noise-free difference, then the marginal
    x0, P0 = ekf.x.copy(), ekf.P.copy()
    H = np.zeros((2, ekf.dim))
    H[:, 6:8], H[:, 12:14] = np.eye(2), -np.eye(2)
    S = H @ P0 @ H.T
    K = P0 @ H.T @ np.linalg.inv(S)
    x_ref, P_ref = x0 - K @ (H @ x0), P0 - K @ S @ K.T
    ekf.fuse_landmarks(0, 3)
    assert np.allclose(ekf.x, x_ref[:12], atol=1e-12)
    assert np.allclose(ekf.P, P_ref[:12, :12], atol=1e-14)
    assert np.array_equal(ekf.P, ekf.P.T) and np.linalg.eigvalsh(ekf.P).min() > 0.0
    assert ekf.odometry_scales() == pytest.approx(ekf.x[3:6])
    assert ekf.odometry_scale_sigmas() == pytest.approx(np.sqrt(np.diag(ekf.P)[3:6]))
    # the layout is fixed for the filter's life
    with pytest.raises(SlamError, match="calibrate_odometry"):
        ekf.set_config(SlamConfig())
    plain = EkfSlam(SlamConfig())
    assert plain.odometry_scales() is None and plain.landmark_offset == 3


def test_a_detection_after_a_reset_starts_from_unit_scales() -> None:
    ekf = _filled(2)
    ekf.reset()
    assert ekf.n_landmarks == 0 and np.array_equal(ekf.x[3:6], np.ones(3))
    assert ekf.P[3:6, 3:6] == pytest.approx(0.02 ** 2 * np.eye(3))


def _lap_with_blind_end(calibrate: bool, seed: int, blind_s: float = 15.0
                        ) -> tuple[ev.LapData, ev.RunResult, int]:
    """Two laps of a body with TRUE_SCALES, 0.16 %/sqrt(m) slip (the filter's wheel model),
    no detection in the last ``blind_s``; returns the lap, the run, the first blind index."""
    cfg = ev.lap_config(noise__wheel_var_per_rad=2.5e-5, noise__calibrate_odometry=calibrate)
    lap = ev.synthetic_lap(cfg, np.random.default_rng(seed), true_scales=TRUE_SCALES,
                           laps=2, slip=True)
    cut = int(lap.wheel_stamps_ns[-1] - round(blind_s * 1e9))
    lap.detections = [d if t < cut else d[:0]
                      for d, t in zip(lap.detections, lap.det_stamps_ns, strict=True)]
    return lap, ev.run_pipeline(lap, cfg), int(np.searchsorted(lap.wheel_stamps_ns, cut))


@pytest.mark.parametrize("seed", [2, 3])
def test_calibration_converges_to_the_true_geometry_and_keeps_dead_reckoning_on_track(
        seed: int) -> None:
    """Two laps (140 s) with landmarks, the last 15 s without: the scales end within
    0.05 % (radii) and 0.4 % (separation, σ 0.21 %) of the truth, inside 2 σ (measured:
    ≤ 0.02 % and ≤ 0.14 %); the pose error at the end of the blind stretch drops from
    42-44 cm (nominal geometry) to ≤ 3 cm (measured 0.6-2.2 cm), the RMSE of the whole
    run from 7.7-7.8 cm to 0.5-0.9 cm."""
    lap, cal, blind = _lap_with_blind_end(True, seed)
    _, plain, _ = _lap_with_blind_end(False, seed)
    k = cal.pipeline.ekf.odometry_scales()
    sd = cal.pipeline.ekf.odometry_scale_sigmas()
    assert k is not None and sd is not None
    err = np.abs(k - TRUE_SCALES)
    assert np.all(err[:2] <= 5e-4) and err[2] <= 4e-3, k
    assert np.all(err <= 2.0 * sd), (k, sd)
    assert sd[2] < 0.003  # from 2 % at the start
    e_cal = np.hypot(*(cal.poses[:, :2] - lap.true_poses[:, :2]).T)
    e_plain = np.hypot(*(plain.poses[:, :2] - lap.true_poses[:, :2]).T)
    assert e_cal[-1] <= 0.03 and e_plain[-1] >= 0.2, (e_cal[-1], e_plain[-1])
    assert ev.position_rmse(cal.poses, lap.true_poses) < 0.3 * ev.position_rmse(
        plain.poses, lap.true_poses)
    assert np.all(np.isfinite(cal.poses[blind:]))


def test_pipeline_publishes_with_the_calibrated_geometry() -> None:
    """Dead reckoning (odom) and the twist use the estimated scales; the published pose
    is the committed filter's, bit for bit."""
    cfg = ev.lap_config(noise__calibrate_odometry=True)
    pipe = SlamPipeline(cfg)
    pipe.ekf.state.xbuf[3:6] = TRUE_SCALES  # as if calibrated
    step_ns = 20_000_000
    est = None
    for k in range(30):
        est = pipe.on_wheel_state(k * step_ns, 0.1 * k, 0.12 * k)
    assert est is not None
    r, s = 0.1, 0.25
    v_hand = 0.5 * (0.997 * r * 0.12 + 1.004 * r * 0.1) / 0.02
    w_hand = (0.997 * r * 0.12 - 1.004 * r * 0.1) / (2 * 1.012 * s) / 0.02
    assert (est.linear_velocity, est.angular_velocity) == pytest.approx((v_hand, w_hand),
                                                                        rel=1e-12)
    # odom: 29 identical arcs of the scaled wheels from the origin
    th = 29 * w_hand * 0.02
    chord = 29 * v_hand * 0.02 * math.sin(th / 2) / (th / 2)
    assert est.odom_pose == pytest.approx((chord * math.cos(th / 2), chord * math.sin(th / 2),
                                           th), abs=1e-12)
    pose_head = est.pose.copy()
    pipe.on_wheel_state(30 * step_ns + round(cfg.timing.detection_latency_s * 1e9), 0.1 * 29, 0.12 * 29)
    # the commit went through EkfSlam.predict with the same increments: same bits
    assert pipe.committed_stamp_ns == 29 * step_ns
    assert np.array_equal(pipe.ekf.pose(), pose_head)


def test_a_loaded_map_sits_after_the_scale_states_and_a_reseat_keeps_them() -> None:
    ekf = EkfSlam(ev.slam_config(noise__calibrate_odometry=True))
    o = ekf.landmark_offset
    assert o == 6
    lm = np.array([[1.0, 2.0], [3.0, -1.0]])
    cov = np.diag([1e-4, 2e-4, 3e-4, 4e-4])
    ekf.set_map(lm, cov)
    assert np.array_equal(ekf.odometry_scales(), np.ones(3))
    assert np.array_equal(ekf.landmarks(), lm) and np.array_equal(ekf.P[o:, o:], cov)
    assert np.all(ekf.P[:o, o:] == 0.0)
    scales_cov = ekf.P[3:6, 3:6].copy()
    ekf.reseat_robot((5.0, 1.0, 4.0), np.diag([0.01, 0.02, 0.03]))
    assert np.allclose(ekf.pose(), (5.0, 1.0, 4.0 - 2 * math.pi))
    assert np.array_equal(ekf.P[:3, :3], np.diag([0.01, 0.02, 0.03]))
    assert np.all(ekf.P[:3, 3:] == 0.0) and np.all(ekf.P[3:, :3] == 0.0)
    assert np.array_equal(ekf.P[3:6, 3:6], scales_cov) and np.array_equal(ekf.P[o:, o:], cov)

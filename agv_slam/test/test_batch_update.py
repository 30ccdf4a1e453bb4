"""Batched scan update: the stacked EKF update against the dense textbook and the sequential core."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from agv_msgs_py.robot_description import RobotDescription
from agv_slam.chi2 import chi2_quantile_even_dof
from agv_slam.ekf import EkfSlam, SlamError
from agv_slam.slam_config import SlamConfig
from tests.support import evaluation as ev


def _scene(seed: int, n: int = 8, sigma_xy: float = 0.05, sigma_yaw: float = 0.02,
           **cfg: object) -> tuple[EkfSlam, np.random.Generator]:
    """A filter with n landmarks at 1.5-6 m and correlated P (initializations + predictions)."""
    rng = np.random.default_rng(seed)
    mount = RobotDescription(laser_mount_y_m=0.05, laser_mount_yaw_rad=0.1)
    ekf = EkfSlam(ev.slam_config(initial_sigma_xy_m=sigma_xy, initial_sigma_yaw_rad=sigma_yaw,
                                 robot=mount, **cfg))
    for _ in range(n):
        ekf.add_landmark([rng.uniform(1.5, 6.0), rng.uniform(-1.4, 1.4)])
        ekf.predict(*rng.uniform(0.1, 0.4, 2))
    return ekf, rng


def _h(ekf: EkfSlam, x: np.ndarray, j: int) -> np.ndarray:
    """Range-bearing of landmark j from the laser, both taken from the state vector x."""
    c = ekf.config
    X, Y, th = x[:3]
    sx = X + math.cos(th) * c.robot.laser_mount_x_m - math.sin(th) * c.robot.laser_mount_y_m
    sy = Y + math.sin(th) * c.robot.laser_mount_x_m + math.cos(th) * c.robot.laser_mount_y_m
    a = ekf.landmark_offset + 2 * j
    d = x[a: a + 2] - (sx, sy)
    b = math.atan2(d[1], d[0]) - th - c.robot.laser_mount_yaw_rad
    return np.array([math.hypot(*d), math.atan2(math.sin(b), math.cos(b))])


def _truth_and_scan(ekf: EkfSlam, rng: np.random.Generator, k: int
                    ) -> tuple[np.ndarray, np.ndarray]:
    """k distinct landmarks and their noisy observations from a state drawn from N(x̂, P)."""
    w, V = np.linalg.eigh(ekf.P)
    x_true = ekf.x + V @ (np.sqrt(np.maximum(w, 0.0)) * rng.normal(size=w.size))
    js = np.sort(rng.choice(ekf.n_landmarks, k, replace=False))
    c = ekf.config
    z = np.array([_h(ekf, x_true, int(j)) for j in js])
    return js, z + rng.normal(0.0, [c.noise.range_sigma_m, c.noise.bearing_sigma_rad], (k, 2))


def _dense_stacked(ekf: EkfSlam, js: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Dense stacked Jacobian (2k × N) and predicted observations at the estimate."""
    zhat, HR, HL = ekf.predicted_observations(js)
    H = np.zeros((2 * js.size, ekf.dim))
    for t, j in enumerate(js):
        H[2 * t: 2 * t + 2, :3] = HR[t]
        a = ekf.landmark_offset + 2 * j
        H[2 * t: 2 * t + 2, a: a + 2] = HL[t]
    return H, zhat


@pytest.mark.parametrize(("joseph", "calibrate"), [(False, False), (True, False), (False, True)])
def test_batched_update_equals_the_dense_stacked_textbook_update(joseph: bool, calibrate: bool
                                                                 ) -> None:
    """Also with the odometry scale factors in the state (landmarks from column 6)."""
    ekf, rng = _scene(1, joseph_update=joseph, noise__calibrate_odometry=calibrate)
    assert ekf.landmark_offset == (6 if calibrate else 3)
    js, z = _truth_and_scan(ekf, rng, 5)
    x0, P0 = ekf.x.copy(), ekf.P.copy()
    H, zhat = _dense_stacked(ekf, js)
    R = np.kron(np.eye(js.size), ekf.measurement_covariance())
    S = H @ P0 @ H.T + R
    K = P0 @ H.T @ np.linalg.inv(S)
    nu = (z - zhat).reshape(-1)
    nu[1::2] = (nu[1::2] + math.pi) % (2 * math.pi) - math.pi
    IKH = np.eye(ekf.dim) - K @ H
    P_ref = IKH @ P0 @ IKH.T + K @ R @ K.T
    kept, nis = ekf.update_batch(js, z)
    assert kept == tuple(range(js.size))
    assert np.allclose(ekf.x, x0 + K @ nu, rtol=0.0, atol=1e-12)
    assert np.allclose(ekf.P, P_ref, rtol=0.0, atol=1e-13 * np.abs(P0).max())
    assert sum(nis) == pytest.approx(float(nu @ np.linalg.solve(S, nu)), rel=1e-10)
    assert np.array_equal(ekf.P, ekf.P.T)  # exactly symmetric (syrk), no symmetrization pass


def test_batched_update_is_k_sequential_updates_of_the_linearized_model() -> None:
    """With H and ν frozen at the prior, k sequential updates give exactly the batch, and
    each one's NIS is the batch's per-observation NIS (the Cholesky order)."""
    ekf, rng = _scene(2)
    js, z = _truth_and_scan(ekf, rng, 4)
    H, zhat = _dense_stacked(ekf, js)
    nu = (z - zhat).reshape(-1)
    x, P = ekf.x.copy(), ekf.P.copy()
    R = ekf.measurement_covariance()
    seq_nis = []
    for t in range(js.size):
        Ht, nut = H[2 * t: 2 * t + 2], nu[2 * t: 2 * t + 2] - H[2 * t: 2 * t + 2] @ (x - ekf.x)
        S = Ht @ P @ Ht.T + R
        K = P @ Ht.T @ np.linalg.inv(S)
        seq_nis.append(float(nut @ np.linalg.solve(S, nut)))
        x, P = x + K @ nut, P - K @ S @ K.T
    kept, nis = ekf.update_batch(js, z)
    assert np.allclose(ekf.x, x, rtol=0.0, atol=1e-12)
    assert np.allclose(ekf.P, P, rtol=0.0, atol=1e-13 * np.abs(P).max())
    assert np.allclose(nis, seq_nis, rtol=1e-8)


def test_batched_and_sequential_updates_differ_by_a_bounded_relinearization() -> None:
    """200 random scenes (prior σ 5 cm / 0.02 rad, 2-7 observations): the batch
    (linearized once) and the sequential core (re-linearized after each observation) agree
    to a small fraction of the posterior standard deviations — measured max 0.19 σ for the
    state, 0.014 σ_i σ_j for P — and both P stay exactly symmetric and PSD."""
    worst_x = worst_P = 0.0
    for seed in range(200):
        ekf, rng = _scene(100 + seed)
        js, z = _truth_and_scan(ekf, rng, int(rng.integers(2, 8)))
        batch, seq = copy.deepcopy(ekf), copy.deepcopy(ekf)
        batch.update_batch(js, z)
        for j, zz in zip(js.tolist(), z, strict=True):
            seq.update(j, zz)
        sd = np.sqrt(np.diag(batch.P))
        dx = np.abs(batch.x - seq.x)
        dx[2] = abs(math.remainder(batch.x[2] - seq.x[2], 2 * math.pi))
        worst_x = max(worst_x, float((dx / sd).max()))
        worst_P = max(worst_P, float((np.abs(batch.P - seq.P) / np.outer(sd, sd)).max()))
        for f in (batch, seq):
            assert np.array_equal(f.P, f.P.T)
            assert np.linalg.eigvalsh(f.P).min() > -1e-12 * np.abs(f.P).max()
    assert worst_x <= 0.25, worst_x
    assert worst_P <= 0.03, worst_P


def _robot_dominated_scene() -> EkfSlam:
    """Landmarks mapped with a precise sensor, then the robot's heading drifted (σ ≈ 0.05
    rad): every innovation covariance is dominated by the shared robot error."""
    from dataclasses import replace

    cfg = SlamConfig(initial_sigma_xy_m=1e-3, initial_sigma_yaw_rad=1e-3,
                     landmarks=ev.FIRST_SIGHTING)
    ekf = EkfSlam(replace(cfg, noise=replace(cfg.noise, range_sigma_m=1e-4, bearing_sigma_rad=1e-5)))
    for r, b in ((3.0, 0.6), (4.0, 0.1), (3.5, -0.4), (5.0, -0.9)):
        ekf.add_landmark([r, b])
    ekf.set_config(replace(cfg, noise=replace(cfg.noise, wheel_floor_rad=0.06)))
    for _ in range(10):
        ekf.predict(0.0, 0.0)
    ekf.set_config(cfg)
    return ekf


def test_joint_gate_recheck_drops_the_observation_that_breaks_joint_compatibility() -> None:
    ekf = _robot_dominated_scene()
    js = np.arange(4)
    zhat, HR, HL = ekf.predicted_observations(js)
    S = ekf.innovation_covariances(HR, HL, js)
    bad = zhat.copy()  # three observations exactly as predicted ...
    bad[2, 1] += 2.8 * math.sqrt(S[2, 1, 1])  # ... one inside its own gate (NIS 7.8 < 9.2)
    assert bad[2, 1] - zhat[2, 1] < math.sqrt(9.21 * S[2, 1, 1])
    ref = copy.deepcopy(ekf)
    kept, nis = ekf.update_batch(js, bad, joint_probability=0.99)
    # ... but not with the heading the other three fix: the joint NIS of all four is
    # far outside χ²(8), so the re-checked gate drops it.
    assert kept == (0, 1, 3)
    assert sum(nis) <= chi2_quantile_even_dof(0.99, 6)
    ref.update_batch(js[[0, 1, 3]], bad[[0, 1, 3]])
    assert np.array_equal(ekf.x, ref.x) and np.array_equal(ekf.P, ref.P)


def test_batched_update_refuses_bad_input() -> None:
    ekf, _ = _scene(4, n=3)
    with pytest.raises(SlamError, match="observed twice"):
        ekf.update_batch([1, 1], [[2.0, 0.0], [2.1, 0.0]])
    with pytest.raises(SlamError, match="no such landmark"):
        ekf.update_batch([0, 7], [[2.0, 0.0], [2.1, 0.0]])
    with pytest.raises(SlamError, match="non-finite"):
        ekf.update_batch([0], [[math.nan, 0.0]])
    with pytest.raises(SlamError, match="differ in number"):
        ekf.update_batch([0, 1], [[2.0, 0.0]])
    assert ekf.update_batch([], np.zeros((0, 2))) == ((), ())


def test_observe_batched_and_sequential_paths_give_close_laps() -> None:
    """The same detections through ``observe`` with ``batch_update`` on and off."""
    from tests.support import evaluation as ev

    lap = ev.synthetic_lap(ev.lap_config(), np.random.default_rng(11), duration_s=30.0)
    res = {flag: ev.run_pipeline(lap, ev.lap_config(batch_update=flag)) for flag in (True, False)}
    rmse = {flag: ev.position_rmse(r.poses, lap.true_poses) for flag, r in res.items()}
    assert rmse[True] <= 0.03 and rmse[False] <= 0.03
    assert abs(rmse[True] - rmse[False]) <= 0.05 * rmse[False]
    assert res[True].landmarks.shape == res[False].landmarks.shape
    assert np.abs(res[True].landmarks - res[False].landmarks).max() <= 2e-3

"""Localization mode: a robot-only EKF against a fixed map (agv_slam.localization)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from agv_msgs_py.diff_drive import arc_terms
from agv_slam.localization import Localizer
from agv_slam.map_file import LandmarkMap, save_map
from agv_slam.observation_model import predict_range_bearing
from agv_slam.slam_config import SlamConfig
from tests.support import evaluation as ev


def _true_map(sigma_m: float = 2e-3) -> LandmarkMap:
    rods = ev.default_rods()
    return LandmarkMap(rods, np.eye(2 * rods.shape[0]) * sigma_m ** 2)


def test_one_update_is_the_three_state_ekf_with_the_landmark_covariance_in_s() -> None:
    Sigma = np.array([[4e-4, 1e-4], [1e-4, 2e-4]])
    m = LandmarkMap([[3.0, 1.0]], Sigma)
    cfg = SlamConfig(initial_sigma_xy_m=0.05, initial_sigma_yaw_rad=0.02)
    loc = Localizer(cfg, m)
    x0, P0 = loc.pose(), loc.pose_covariance()
    z = np.array([[2.6, 0.41]])
    rep = loc.observe(z, 0.0)
    assert rep.updated == (0,) and rep.initialized == ()
    # hand-derived: K = P Hᵀ (H P Hᵀ + H_L Σ H_Lᵀ + R)⁻¹ at the prior
    zhat, HR, HL = predict_range_bearing(x0, np.array([[3.0, 1.0]]), cfg.robot.laser_mount_pose)
    H = HR[0]
    R = np.diag([cfg.noise.range_sigma_m ** 2, cfg.noise.bearing_sigma_rad ** 2]) + HL[0] @ Sigma @ HL[0].T
    S = H @ P0 @ H.T + R
    K = P0 @ H.T @ np.linalg.inv(S)
    nu = z[0] - zhat[0]
    assert np.allclose(loc.pose(), x0 + K @ nu, atol=1e-12)
    IKH = np.eye(3) - K @ H
    assert np.allclose(loc.pose_covariance(), IKH @ P0 @ IKH.T + K @ R @ K.T, atol=1e-15)
    assert math.isclose(rep.nis[0], float(nu @ np.linalg.solve(S, nu)), rel_tol=1e-9)
    # the map is fixed
    assert np.array_equal(loc.landmarks(), [[3.0, 1.0]])


def test_unmapped_rods_never_enter_the_map() -> None:
    loc = Localizer(SlamConfig(), LandmarkMap([[3.0, 1.0], [4.0, -2.0]], np.eye(4) * 1e-6))
    for k in range(10):  # a third rod seen in ten scans: a mapping filter would add it
        zz = predict_range_bearing(loc.pose(), np.array([[3.0, 1.0], [4.0, -2.0], [5.0, 0.0]]),
                               loc.config.robot.laser_mount_pose)[0]
        rep = loc.observe(zz, 0.1 * k)
        assert rep.initialized == () and set(rep.updated) == {0, 1}
    assert loc.n_landmarks == 2


@pytest.fixture(scope="module")
def lap() -> ev.LapData:
    return ev.simulated_lap(seed=5, duration_s=40.0)  # sim core + detector, the sim's noise


def test_localization_on_a_saved_map_tracks_the_simulated_lap_within_1_cm(
        lap: ev.LapData, tmp_path: Path) -> None:
    # the map: a mapping run of another lap (seed 4) saved to a file
    mapping = ev.run_pipeline(ev.simulated_lap(seed=4), ev.lap_config()).pipeline
    path = save_map(mapping.current_map(), tmp_path / "hall.yaml")
    n_map = mapping.ekf.n_landmarks
    cfg = ev.lap_config(mode="localization", map__file=str(path))
    res = ev.run_pipeline(lap, cfg)
    pipe = res.pipeline
    assert isinstance(pipe.ekf, Localizer)
    ok = np.all(np.isfinite(res.poses), axis=1)
    err = np.hypot(*ev.pose_errors(res.poses[ok], lap.true_poses[ok])[:, :2].T)
    print(f"\nlocalization on a {n_map}-landmark map: position error rms "
          f"{1e3 * math.sqrt(np.mean(err ** 2)):.2f} mm, max {1e3 * err.max():.2f} mm; "
          f"{pipe.stats.observations_updated} updates")
    assert ok.mean() > 0.99 and err.max() < 0.01
    assert pipe.ekf.n_landmarks == n_map and pipe.stats.landmarks_initialized == 0
    assert np.array_equal(pipe.ekf.landmarks(), mapping.ekf.landmarks())  # no map change
    assert pipe.stats.observations_updated > 3 * lap.det_stamps_ns.size
    assert pipe.health().cause == ""


def test_without_a_start_pose_it_relocalizes_and_when_kidnapped_it_relocalizes_again(
        lap: ev.LapData) -> None:
    # the first 2 s: relocalization; the yaw prior resolves the hall's point symmetry
    cfg = ev.lap_config(mode="localization", map__file="unused", initial_sigma_xy_m=1e3,
                        initial_x_m=0.0, initial_y_m=0.0, initial_sigma_yaw_rad=0.5)
    from agv_slam.slam_pipeline import SlamPipeline

    pipe = SlamPipeline(cfg, start_map=_true_map())
    loc = pipe.ekf
    assert isinstance(loc, Localizer) and not pipe.localized
    j, found_at, kidnapped_at, refound_at = 0, None, None, None
    errs = []
    for k, t in enumerate(lap.wheel_stamps_ns):
        while j < lap.det_stamps_ns.size and lap.det_stamps_ns[j] <= t:
            pipe.on_landmarks(int(lap.det_stamps_ns[j]), lap.detections[j])
            j += 1
        est = pipe.on_wheel_state(int(t), float(lap.left[k]), float(lap.right[k]))
        ts = (t - lap.wheel_stamps_ns[0]) * 1e-9
        if found_at is None and pipe.localized:
            found_at = ts
        if found_at is not None and kidnapped_at is None and ts > 15.0:
            kidnapped_at = ts  # teleport the estimate 1.5 m away: matches stop
            pipe.set_pose(loc.pose() + (1.5, 0.0, 0.0), np.diag([1e-6, 1e-6, 1e-8]))
        if kidnapped_at is not None and refound_at is None and ts > kidnapped_at + 0.2 \
                and loc.relocalizations == 2:
            refound_at = ts
        if est is not None and pipe.localized and ts > (refound_at or 1e9) + 0.5:
            errs.append(np.hypot(*(est.pose[:2] - lap.true_poses[k, :2])))
    print(f"\nfound after {found_at:.2f} s; kidnapped at {kidnapped_at:.2f} s, relocalized "
          f"at {refound_at:.2f} s; then max error {1e3 * max(errs):.1f} mm")
    assert found_at is not None and found_at < 1.0
    assert refound_at is not None and refound_at - kidnapped_at < 3.0
    assert len(errs) > 100 and max(errs) < 0.01
    assert pipe.ekf.n_landmarks == 16
    assert pipe.health().cause == ""  # relocalized: the monitor's 'lost' cleared


@pytest.mark.parametrize("sigma_xy_m, sigma_yaw_rad", [(0.005, 0.002), (0.05, 0.006)])
def test_the_near_index_gives_the_whole_maps_updates_bit_for_bit(
        monkeypatch: pytest.MonkeyPatch, sigma_xy_m: float, sigma_yaw_rad: float) -> None:
    # a 300-rod grid (indexed: above NEAR_INDEX_MIN_LANDMARKS), a robot driving through it
    # with noisy detections of the rods in view and two clutter points, tracked with the
    # k-d tree's subset and with every landmark: the same reports, poses and covariances
    from agv_slam import localization as loc_mod

    gx, gy = np.meshgrid(np.arange(20) * 2.0, np.arange(15) * 2.0)
    rods = np.column_stack([gx.ravel(), gy.ravel()]) + np.random.default_rng(1).uniform(
        -0.3, 0.3, (300, 2))
    m = LandmarkMap(rods, np.eye(600) * 1e-4)
    cfg = SlamConfig(initial_x_m=3.0, initial_y_m=3.0, initial_yaw_rad=0.3,
                     initial_sigma_xy_m=sigma_xy_m, initial_sigma_yaw_rad=sigma_yaw_rad)
    assert rods.shape[0] > loc_mod.NEAR_INDEX_MIN_LANDMARKS

    r, s = cfg.robot.wheel_radius_m, cfg.robot.half_separation_m

    def run() -> list[tuple[object, ...]]:
        rng = np.random.default_rng(2)
        loc = Localizer(cfg, m)
        assert (loc._tree is not None) == (loc_mod.NEAR_INDEX_MIN_LANDMARKS < 300)
        truth = np.array([3.0, 3.0, 0.3])
        out: list[tuple[object, ...]] = []
        for k in range(60):
            for _ in range(5):
                loc.predict(0.4, 0.35)
                truth = truth + arc_terms(float(truth[2]), 0.4, 0.35, r, s)[:3]
            zhat = predict_range_bearing(truth, rods, cfg.robot.laser_mount_pose)[0]
            vis = (zhat[:, 0] < cfg.landmarks.max_range_m) & (np.abs(zhat[:, 1]) < 1.4)
            z = zhat[vis] + rng.normal(0.0, (0.01, 0.003), (int(vis.sum()), 2))
            z = np.vstack([z, [[rng.uniform(1, 6), rng.uniform(-1, 1)] for _ in range(2)]])
            rep = loc.observe(z, 0.04 * k)
            out.append((rep.updated, rep.nis, rep.rejected, rep.ambiguous, rep.association,
                        rep.established_visible, rep.map_evidence, loc.pose().tolist(),
                        loc.pose_covariance().tolist()))
        return out

    indexed = run()
    monkeypatch.setattr(loc_mod, "NEAR_INDEX_MIN_LANDMARKS", 10 ** 9)
    whole = run()
    assert indexed == whole
    assert sum(len(r[0]) for r in whole) > 60 * 5  # it tracked: several rods a scan

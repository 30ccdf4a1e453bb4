"""``estimator: smoother`` (agv_slam/smoother.py): the GTSAM fixed-lag smoother agrees with the
EKF where both are exact, takes back a wrong pairing, removes a landmark that drives off, is
deterministic, and turns bad input and optimizer failures into counted reports."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from agv_msgs_py.config import ConfigError
from agv_msgs_py.diff_drive import arc_terms
from agv_slam import smoother as sm
from agv_slam.ekf import EkfSlam
from agv_slam.estimator import Estimator, make_estimator
from agv_slam.map_maintenance import ObservationReport
from agv_slam.observation_model import predict_range_bearing
from agv_slam.slam_config import SlamConfig
from agv_slam.smoother import SmootherSlam

CFG = SlamConfig(estimator="smoother")
STATIC = np.array([[3.0, 1.5], [5.0, -1.5], [7.0, 1.0]])
SCAN_DT_S = 0.1
NOISE = (0.005, 0.002)  # (range [m], bearing [rad]) standard deviations of the scenes


def drive(est: Estimator, scans: int, speed_m_s: float = 0.2,
          objects: Callable[[float], np.ndarray] | None = None, seed: int = 0,
          noise: bool = True) -> tuple[np.ndarray, list[ObservationReport]]:
    """A straight drive along +x at ``speed_m_s`` (4 wheel steps per scan, exact wheels),
    scans of :data:`STATIC` (and ``objects(t)``) every 0.1 s with Gaussian noise; returns
    the true final pose and the reports."""
    rng = np.random.default_rng(seed)
    r, s = CFG.robot.wheel_radius_m, CFG.robot.half_separation_m
    pose = np.zeros(3)
    reports = []
    for k in range(scans):
        d = speed_m_s * SCAN_DT_S / r
        for _ in range(4):
            est.predict(d / 4, d / 4)
        dx, dy, dth = arc_terms(float(pose[2]), d, d, r, s)[:3]
        pose = pose + (dx, dy, dth)
        t = (k + 1) * SCAN_DT_S
        pts = STATIC if objects is None else np.vstack((STATIC, objects(t)))
        z = predict_range_bearing(pose, pts, CFG.robot.laser_mount_pose)[0]
        if noise:
            z = z + rng.normal(size=z.shape) * NOISE
        z = z[(z[:, 0] < CFG.landmarks.max_range_m) & (np.abs(z[:, 1]) < CFG.landmarks.half_fov_rad)]
        reports.append(est.observe(z, t))
    return pose, reports


def test_the_configuration_picks_the_smoother_and_refuses_calibration() -> None:
    assert type(make_estimator(CFG, None)) is SmootherSlam
    with pytest.raises(ConfigError, match="noise.calibrate_odometry"):
        SlamConfig(estimator="smoother",
                   noise=dataclasses.replace(CFG.noise, calibrate_odometry=True))


def test_smoother_and_ekf_agree_on_a_straight_drive_with_three_landmarks() -> None:
    """Small noise, unambiguous association, 10 s (twice the 5 s lag: poses marginalized):
    the MAP estimate and the EKF's coincide to well below the noise (measured: 3e-5 m pose,
    5e-5 m landmarks, covariances within 1 %)."""
    smo, ekf = SmootherSlam(CFG), EkfSlam(SlamConfig())
    truth, rs = drive(smo, 100)
    _, re = drive(ekf, 100)
    assert [r.updated for r in rs] == [r.updated for r in re]  # the same pairings
    assert np.allclose(smo.pose()[:2], ekf.pose()[:2], atol=5e-4)
    assert abs(smo.pose()[2] - ekf.pose()[2]) < 2e-4
    assert np.allclose(smo.landmarks(), ekf.landmarks(), atol=5e-4)
    assert np.allclose(np.sqrt(np.diag(smo.pose_covariance())),
                       np.sqrt(np.diag(ekf.pose_covariance())), rtol=0.05)
    assert np.allclose(smo.landmark_covariances(), ekf.landmark_covariances(), rtol=0.05,
                       atol=1e-7)
    assert np.linalg.norm(smo.pose()[:2] - truth[:2]) < 0.01


def test_a_wrong_pairing_is_taken_back_and_the_estimate_returns_to_the_truth(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Scan 30: the detections of landmarks 0 and 1 are forced onto each other (2.0 m and
    more apart). The robust kernel bounds their pull, the re-check after the update finds
    both post-fit residuals beyond the gate, removes the factors and re-pairs each
    measurement with the landmark it fits: no wrong factor is left in the window and the
    final estimate is the one of the run without the injection (within 1 mm)."""
    real = sm.associate_scan
    calls = {"n": 0}

    def swapped(*args, **kwargs):  # type: ignore[no-untyped-def]
        assoc, model = real(*args, **kwargs)
        calls["n"] += 1
        if calls["n"] == 30:
            swap = {0: 1, 1: 0}
            assoc = dataclasses.replace(assoc, matches=tuple(
                (i, swap.get(j, j)) for i, j in assoc.matches))
        return assoc, model

    clean = SmootherSlam(CFG)
    truth, _ = drive(clean, 60)
    monkeypatch.setattr(sm, "associate_scan", swapped)
    est = SmootherSlam(CFG)
    _, reps = drive(est, 60)
    assert set(reps[29].updated) >= {0, 1}  # the wrong pairs were applied at scan 30
    assert reps[29].revised >= 2 and est.revised_total >= 2  # ... and taken back
    pose_of_30 = sm._x(29)
    pairs_30 = {m.landmark for m in est._meas.values() if m.pose == pose_of_30}
    ids = est._ids
    # re-paired with the landmarks they fit (the same ids as the clean run's)
    assert pairs_30 == {ids[0], ids[1], ids[2]}
    assert np.linalg.norm(est.pose()[:2] - truth[:2]) < 0.01
    assert np.allclose(est.pose(), clean.pose(), atol=1e-3)
    assert np.allclose(est.landmarks(), clean.landmarks(), atol=1e-3)


def test_a_standing_object_that_drives_off_is_removed() -> None:
    """An object stands at (4, 0.3) for 4 s (mapped as a landmark: it fits one point), then
    drives off at 0.1 m/s along −y (a slow robot; a path on which no static landmark hides
    the places it left). Candidates need 2 s of sightings slower than 0.02 m/s (as the
    MRCLAM file asks), so the moving object is not mapped again. Its landmark leaves the map
    within 2 s of the departure (its place is looked at and missed: the existence evidence
    retires it) and stays out; the three static landmarks stay, near the truth."""
    def walker(t: float) -> np.ndarray:
        return np.array([[4.0, 0.3 - max(0.0, t - 4.0) * 0.1]])

    cfg = dataclasses.replace(CFG, landmarks=dataclasses.replace(
        CFG.landmarks, tentative_min_span_s=2.0, tentative_max_speed_m_s=0.02))
    est = SmootherSlam(cfg)
    seen: list[int] = []

    def scene(t: float) -> np.ndarray:
        seen.append(est.n_landmarks)
        return walker(t)

    _, reps = drive(est, 200, speed_m_s=0.0, objects=scene)
    stand = np.array([4.0, 0.3])
    assert max(seen[:40]) == 4 and len(reps[38].updated) == 4  # mapped while standing
    assert all(n == 3 for n in seen[60:])  # gone by 6 s (2 s after leaving), not re-mapped
    assert sum(r.deleted for r in reps) == 1
    lms = est.landmarks()
    assert est.n_landmarks == 3 and np.min(np.hypot(*(lms - stand).T)) > 0.5
    d = np.hypot(*(lms[:, None, :] - STATIC[None]).transpose(2, 0, 1))
    assert np.all(d.min(axis=1) < 0.02)


def test_a_replay_is_deterministic() -> None:
    """The same inputs give the same bits (poses, landmarks, covariances, reports)."""
    runs = []
    for _ in range(2):
        est = SmootherSlam(CFG)
        _, reps = drive(est, 60, seed=3)
        runs.append((est.pose(), est.landmarks(), est.pose_covariance(),
                     est.landmark_covariances(), reps))
    a, b = runs
    for x, y in zip(a[:4], b[:4], strict=True):
        assert np.array_equal(x, y)
    assert a[4] == b[4]


def test_bad_input_is_counted_never_raised(monkeypatch: pytest.MonkeyPatch) -> None:
    est = SmootherSlam(CFG)
    drive(est, 20)
    n = est.n_landmarks
    # NaN and too-close detections: refused and counted
    rep = est.observe(np.array([[math.nan, 0.1], [3.0, math.inf], [1e-5, 0.0]]), 2.1)
    assert rep.refused == 3 and rep.n_detections == 3 and not rep.updated
    assert est.refused_total == 3
    # an empty set: a pose key, nothing else
    rep = est.observe(np.zeros((0, 2)), 2.2)
    assert rep.n_detections == 0 and rep.solver_failures == 0
    # an optimizer failure: caught, counted, the last good estimate kept (the robot at its
    # prediction), the graph rebuilt from it; later scans are applied again
    pose_before = est.pose()
    lms_before = est.landmarks()

    def fail(*args, **kwargs):  # type: ignore[no-untyped-def]
        raise RuntimeError("Indeterminant linear system detected (injected)")

    monkeypatch.setattr(SmootherSlam, "_add_scan", fail)
    z = predict_range_bearing(pose_before, STATIC, CFG.robot.laser_mount_pose)[0]
    rep = est.observe(z, 2.3)
    assert rep.solver_failures == 1 and est.solver_failures == 1
    assert np.array_equal(est.pose(), pose_before)
    assert np.array_equal(est.landmarks(), lms_before) and est.n_landmarks == n
    monkeypatch.undo()
    rep = est.observe(z, 2.4)
    assert rep.solver_failures == 0 and len(rep.updated) == 3
    assert np.allclose(est.landmarks(), lms_before, atol=0.01)
    # a landmark seen once (a lone detection far from the others): no failure
    lone = np.vstack((z, [[6.5, 0.9]]))
    rep = est.observe(lone, 2.5)
    assert rep.solver_failures == 0


def test_the_map_is_saved_and_loaded_in_the_map_file_format() -> None:
    est = SmootherSlam(CFG)
    drive(est, 30)
    snap = est.map_snapshot(7, est.pose())
    assert snap.landmarks.shape == (3, 2) and snap.covariance.shape == (6, 6)
    assert np.allclose(snap.covariance[:2, :2], est.landmark_covariances()[0])
    other = SmootherSlam(CFG)
    other.load_map(snap)
    assert np.array_equal(other.landmarks(), snap.landmarks)
    # driving on from the start pose: the loaded landmarks are matched, none added
    _, reps = drive(other, 5)
    assert all(len(r.updated) == 3 and not r.initialized for r in reps)


def test_slam_offline_with_the_smoother_replays_the_sample_bag_deterministically(
        tmp_path: Path) -> None:
    """``slam_offline`` twice on the first 8 s of the sample bag with ``estimator:
    smoother``: every output message identical (the bags' own write metadata aside), and
    the rods mapped."""

    from agv_msgs_py.mcap_io import read_messages
    from agv_slam.offline import load_configs, replay

    repo = Path(__file__).resolve().parents[2]
    slam, det = load_configs(str(repo / "bringup" / "stack.yaml"))
    slam = dataclasses.replace(slam, estimator="smoother")
    outs = []
    for k in range(2):
        out = tmp_path / f"run{k}.mcap"
        res = replay(str(repo / "bags" / "demo_loop.mcap"), str(out), slam, det, duration_s=8.0)
        assert res.stats.errors == 0 and res.stats.landmarks_initialized >= 5
        outs.append([(m.topic, m.log_time_ns, bytes(m.data)) for m in read_messages(str(out))])
    assert len(outs[0]) > 100 and outs[0] == outs[1]


def test_localization_mode_runs_on_a_map_the_smoother_saved(tmp_path: Path) -> None:
    """The smoother's map, written in the map file format and read back, is the fixed map of
    localization mode (the same ``Localizer`` as for the EKF's maps): driving the same line
    again, the localizer follows it within 1 cm."""
    from agv_slam.localization import Localizer
    from agv_slam.map_file import load_map, save_map

    est = SmootherSlam(CFG)
    drive(est, 40)
    path = tmp_path / "map.yaml"
    save_map(est.map_snapshot(1, est.pose()), str(path))
    loc = Localizer(dataclasses.replace(CFG, mode="localization", estimator="ekf",
                                        map=dataclasses.replace(CFG.map, file=str(path))),
                    load_map(str(path)))
    truth, reps = drive(loc, 40)
    assert all(len(r.updated) == 3 for r in reps[1:])
    assert np.linalg.norm(loc.pose()[:2] - truth[:2]) < 0.01

"""Landmark quality: existence evidence, exact deletion (marginalization), merging."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from agv_msgs_py.robot_description import RobotDescription
from agv_slam.ekf import EkfSlam, SlamError
from agv_slam.landmark_evidence import LandmarksConfig
from agv_slam.slam_config import SlamConfig
from tests.support import evaluation as ev


def _filled(n: int = 5, **cfg: object) -> EkfSlam:
    ekf = EkfSlam(ev.slam_config(initial_sigma_xy_m=0.05, initial_sigma_yaw_rad=0.02,
                                 robot=RobotDescription(laser_mount_y_m=0.05), **cfg))
    for k in range(n):
        ekf.add_landmark([2.0 + 0.7 * k, -0.8 + 0.4 * k])
        ekf.predict(0.3, 0.2 + 0.05 * k)
    return ekf


def _z(ekf: EkfSlam, points: np.ndarray, pose: np.ndarray | None = None) -> np.ndarray:
    """(range, bearing) of map points from the laser at ``pose`` (default: the estimate)."""
    c = ekf.config
    x, y, th = ekf.pose() if pose is None else pose
    sx = x + math.cos(th) * c.robot.laser_mount_x_m - math.sin(th) * c.robot.laser_mount_y_m
    sy = y + math.sin(th) * c.robot.laser_mount_x_m + math.cos(th) * c.robot.laser_mount_y_m
    d = np.asarray(points, dtype=float).reshape(-1, 2) - (sx, sy)
    b = np.arctan2(d[:, 1], d[:, 0]) - th - c.robot.laser_mount_yaw_rad
    return np.column_stack([np.hypot(d[:, 0], d[:, 1]), np.arctan2(np.sin(b), np.cos(b))])


def _assert_sym_psd(P: np.ndarray) -> None:
    assert np.array_equal(P, P.T)
    assert np.linalg.eigvalsh(P).min() > -1e-12 * np.abs(P).max()


# --- deletion -------------------------------------------------------------------------------------


def test_deletion_is_the_exact_marginal_of_the_remaining_variables() -> None:
    ekf = _filled(5)
    x0, P0 = ekf.x.copy(), ekf.P.copy()
    ekf.marginalize_landmarks([3, 1])
    keep = np.r_[0:3, 3:5, 7:9, 11:13]  # robot, landmarks 0, 2, 4
    assert ekf.n_landmarks == 3
    assert np.array_equal(ekf.x, x0[keep])
    assert np.array_equal(ekf.P, P0[np.ix_(keep, keep)])  # the Gaussian marginal, exactly
    _assert_sym_psd(ekf.P)
    # The freed rows/columns are clean: an update afterwards equals the textbook update
    # of the marginal (the core relies on zeros beyond the state).
    j, z = 1, _z(ekf, ekf.landmarks()[1:2])[0] + (0.02, -0.01)
    zhat, HR, HL = ekf.predicted_observations([j])
    H = np.zeros((2, ekf.dim))
    H[:, :3], H[:, 5:7] = HR[0], HL[0]
    S = H @ ekf.P @ H.T + ekf.measurement_covariance()
    K = ekf.P @ H.T @ np.linalg.inv(S)
    x_ref, P_ref = ekf.x + K @ (z - zhat[0]), ekf.P - K @ S @ K.T
    ekf.update(j, z)
    assert np.allclose(ekf.x, x_ref, atol=1e-13) and np.allclose(ekf.P, P_ref, atol=1e-15)
    assert np.all(ekf.state.Pbuf[ekf.dim:] == 0.0) and np.all(ekf.state.Pbuf[:, ekf.dim:] == 0.0)
    with pytest.raises(SlamError, match="no such landmark"):
        ekf.marginalize_landmarks([3])


def test_fusing_two_landmarks_is_the_exact_same_point_update_then_the_marginal() -> None:
    ekf = _filled(4)
    rod = ekf.landmarks()[2] + (0.04, -0.03)
    ekf.add_landmark(_z(ekf, rod[None])[0])  # a duplicate of landmark 2, 5 cm off
    x0, P0 = ekf.x.copy(), ekf.P.copy()
    H = np.zeros((2, ekf.dim))
    H[:, 7:9], H[:, 11:13] = np.eye(2), -np.eye(2)  # L_2 − L_4 = 0, no noise
    S = H @ P0 @ H.T
    K = P0 @ H.T @ np.linalg.inv(S)
    nu = -(H @ x0)
    x_ref, P_ref = x0 + K @ nu, P0 - K @ S @ K.T
    nis = ekf.fuse_landmarks(2, 4)
    assert nis == pytest.approx(float(nu @ np.linalg.solve(S, nu)), rel=1e-9)
    assert ekf.n_landmarks == 4
    assert np.allclose(ekf.x, x_ref[:11], atol=1e-12)
    assert np.allclose(ekf.P, P_ref[:11, :11], atol=1e-14)
    assert np.allclose(x_ref[7:9], x_ref[11:13], atol=1e-12)  # one point
    _assert_sym_psd(ekf.P)


def test_converged_duplicates_are_merged_when_one_is_updated() -> None:
    ekf = _filled(3, landmarks__min_separation_m=0.1)
    lm = ekf.landmarks()[1]
    dup = ekf.add_landmark(_z(ekf, (lm + (0.06, 0.0))[None])[0])
    assert ekf.n_landmarks == 4
    removed = ekf.merge_converged([1])
    assert removed == 1 and ekf.n_landmarks == 3 and dup == 3
    assert np.linalg.norm(ekf.landmarks()[1] - lm) < 0.06
    _assert_sym_psd(ekf.P)
    assert ekf.merge_converged([0, 1, 2]) == 0  # nothing left closer than 0.1 m


def test_existence_rises_with_matches_and_falls_with_misses_of_landmarks_in_view() -> None:
    cfg = SlamConfig(landmarks=replace(ev.FULL_LOOKS, confirm_log_odds=0.0))
    ekf = EkfSlam(cfg)
    rods = np.array([[3.0, 0.5], [4.0, -1.0], [-2.0, 0.0]])  # the third behind the laser
    ekf.observe(_z(ekf, rods[:2]), 0.0)
    ekf.add_landmark(_z(ekf, rods[2:])[0])
    ekf.observe(_z(ekf, rods[:1]), 0.04)  # rod 1 unseen, rod 2 out of view
    hit, lo = ekf.landmark_existence()
    assert hit.tolist() == [2, 1, 1]
    assert lo.tolist() == pytest.approx([math.log(0.99 / 0.01), math.log(0.01 / 0.99), 0.0])


def test_ghost_is_retired_and_a_frozen_map_keeps_it() -> None:
    rods = np.array([[3.0, 0.5], [4.0, -1.0]])
    for allow in (True, False):
        ekf = EkfSlam(SlamConfig(landmarks=ev.FIRST_SIGHTING))
        ekf.observe(_z(ekf, rods), 0.0)  # the second is a one-off ghost
        deleted = 0
        for k in range(1, 12):
            deleted += ekf.observe(_z(ekf, rods[:1]), 0.04 * k, allow_new=allow).deleted
        assert ekf.n_landmarks == (1 if allow else 2)
        assert deleted == (1 if allow else 0)


# --- closed loop: a moving object among static rods ----------------------------------------------


def test_moving_object_is_retired_and_static_rods_survive() -> None:
    """The robot drives slowly past three rods seen at every scan (25 Hz); an object
    stands still for 1.6 s (it enters the map), then walks away at 1 m/s and vanishes.
    Every landmark it left behind is retired; the rods stay, matched in every scan."""
    cfg = SlamConfig(initial_sigma_xy_m=1e-3, initial_sigma_yaw_rad=1e-3)
    ekf = EkfSlam(cfg)
    rods = np.array([[4.0, 1.0], [5.0, -1.2], [6.0, 0.4]])
    pose = np.zeros(3)
    rng = np.random.default_rng(5)
    r = cfg.robot.wheel_radius_m
    deleted = mapped = 0
    for k in range(300):
        t = 0.04 * k
        if k:
            d = 0.1 * 0.04 / r  # 0.1 m/s straight ahead
            ekf.predict(d + rng.normal(0, 1e-3), d + rng.normal(0, 1e-3))
            pose = pose + (0.1 * 0.04, 0.0, 0.0)
        pts = [rods]
        if k < 40:
            pts.append(np.array([[2.5, -0.3]]))
        elif k < 120:
            pts.append(np.array([[2.5, -0.3 + 1.0 * (t - 1.6)]]))  # walks off at 1 m/s
        z = _z(ekf, np.vstack(pts), pose) + rng.normal(0, [0.01, 0.003], (sum(map(len, pts)), 2))
        rep = ekf.observe(z, t)
        deleted += rep.deleted
        mapped += len(rep.initialized)
    lms = ekf.landmarks()
    assert mapped >= 4 and deleted == mapped - 3  # the object was mapped, then retired
    assert lms.shape[0] == 3, lms
    assert np.abs(lms - rods).max() < 0.05
    hit, lo = ekf.landmark_existence()
    assert np.all(hit >= 0.97 * 300) and np.all(lo == cfg.landmarks.max_log_odds)
    assert np.hypot(*(ekf.pose()[:2] - pose[:2])) < 0.03
    _assert_sym_psd(ekf.P)


# --- clutter: taken for a rod from afar, not detected up close ------------------------------------

#: A laser that resolves a rod from a 12 cm leg within 2.2 m and not beyond: from afar a leg
#: is reported as often as a rod is (Pf = Pd: no evidence), up close only a rod.
LEG_PROFILE = LandmarksConfig(range_edges_m=(0.2, 2.2, 8.0), detection_probability=(0.99, 0.6),
                             false_probability=(0.01, 0.55))


@pytest.mark.parametrize("calibrate", [False, True])
def test_clutter_seen_from_afar_is_retired_up_close_and_its_place_remembered(
        calibrate: bool) -> None:
    """The robot drives along x at 0.5 m/s (25 Hz scans) past two rods and a table leg
    1.2 m to the side of its path; the detector reports the leg as a rod beyond 2.2 m
    and never closer. From afar a sighting of it is (almost) no evidence; up close every
    scan without it is: it is not mapped (or late), retired once near, and its place
    keeps the evidence, so that sightings from afar afterwards map nothing. The rods,
    passed as close, stay."""
    cfg = ev.slam_config(initial_sigma_xy_m=1e-3, initial_sigma_yaw_rad=1e-3,
                     landmarks=LEG_PROFILE, noise__calibrate_odometry=calibrate)
    ekf = EkfSlam(cfg)
    rods = np.array([[6.0, -1.2], [9.0, 1.2]])
    leg = np.array([7.5, 1.2])
    r = cfg.robot.wheel_radius_m
    rng = np.random.default_rng(8)
    pose = np.zeros(3)
    for k in range(600):  # 12 m
        if k:
            d = 0.5 * 0.04 / r
            ekf.predict(d + rng.normal(0, 1e-3), d + rng.normal(0, 1e-3))
            pose = pose + (0.5 * 0.04, 0.0, 0.0)
        laser = pose[:2] + (cfg.robot.laser_mount_x_m, 0.0)
        ahead = np.vstack([rods, leg])
        ahead = ahead[ahead[:, 0] > laser[0] - 0.1]  # the laser looks forward
        far = np.hypot(*(ahead - laser).T) > 2.2
        seen = ahead[far | np.any(ahead != leg, axis=1)]  # the leg only from afar
        z = _z(ekf, seen, pose) + rng.normal(0, [0.01, 0.003], (len(seen), 2))
        ekf.observe(z, 0.04 * k)
    lms = ekf.landmarks()
    # mapped from 2.2 m on (from afar a rod's sighting is no evidence either), the last one
    # while the odometry scales are still 1 % uncertain with calibration on
    assert lms.shape[0] == 2 and np.abs(lms - rods).max() < (0.1 if calibrate else 0.05)
    places = ekf.place_memory()
    near_leg = np.hypot(*(places[:, :2] - leg).T) < 0.1
    assert near_leg.any() and places[near_leg, 2].max() <= cfg.landmarks.retire_log_odds
    # coming back towards it (from +x, looking -x): seen from afar again, not mapped
    for k in range(100):
        z = _z(ekf, leg[None] + rng.normal(0, 0.01, 2), ekf.pose())
        ekf.observe(z, 30.0 + 0.04 * k)
    assert ekf.n_landmarks == 2
    _assert_sym_psd(ekf.P)
    ekf.reset()
    assert ekf.place_memory().shape == (0, 4)


def test_a_rod_hidden_for_less_than_the_retirement_bound_survives() -> None:
    """The robot stands still (25 Hz scans) 2 m from a rod seen for 10 s. A person hides
    it: for fewer scans than ``looks_to_retire`` (in looks of ``look_interval_s``) it
    stays, for more it is retired."""
    cfg = SlamConfig(initial_sigma_xy_m=1e-3, initial_sigma_yaw_rad=1e-3)
    rod = np.array([1.9, 0.6])
    bound_s = cfg.landmarks.look_interval_s * EkfSlam(cfg).life.evidence.looks_to_retire(1.5)
    for hidden_s, survives in ((0.8 * bound_s, True), (1.2 * bound_s, False)):
        ekf = EkfSlam(cfg)
        ekf.add_landmark(_z(ekf, rod[None])[0])
        t = 0.0
        for _ in range(250):
            t += 0.04
            ekf.observe(_z(ekf, rod[None], np.zeros(3)), t)
        t_hide = t
        while t < t_hide + hidden_s:
            t += 0.04
            ekf.observe(np.zeros((0, 2)), t)
        assert (ekf.n_landmarks == 1) is survives, (hidden_s, bound_s)


def test_a_retired_place_needs_more_evidence_to_be_mapped_again() -> None:
    """A post the detector took for a rod, then misses from 4.6 m: retired, its place
    remembered at the retirement threshold. Sighted again from there, it needs the looks
    from that threshold to the confirmation one, where a fresh candidate needs those from
    0: it is mapped again (a rod that was hidden) but later."""
    cfg = SlamConfig(initial_sigma_xy_m=1e-3, initial_sigma_yaw_rad=1e-3,
                     landmarks=ev.FULL_LOOKS)
    post = np.array([5.0, 0.3])

    def scans_to_map(ekf: EkfSlam, t0: float) -> int:
        for k in range(100):
            if ekf.observe(_z(ekf, post[None]), t0 + 0.04 * k).initialized:
                return k
        return -1

    fresh = scans_to_map(EkfSlam(cfg), 0.0)
    ekf = EkfSlam(cfg)
    ekf.add_landmark(_z(ekf, post[None])[0])
    deleted_at = [k for k in range(30) if ekf.observe(np.zeros((0, 2)), 0.04 * k).deleted]
    assert len(deleted_at) == 1 and ekf.n_landmarks == 0
    assert ekf.place_memory()[:, :2] == pytest.approx(post[None], abs=1e-6)
    again = scans_to_map(ekf, 2.0)
    assert fresh == 2 and again > fresh
    assert ekf.landmarks() == pytest.approx(post[None], abs=0.02)
    _assert_sym_psd(ekf.P)

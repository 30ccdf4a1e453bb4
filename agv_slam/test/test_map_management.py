"""Landmark quality: visibility records, exact deletion (marginalization), merging."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agv_msgs_py.robot_description import RobotDescription
from agv_slam.ekf import EkfSlam, SlamError
from agv_slam.slam_config import SlamConfig


def _filled(n: int = 5, **cfg: object) -> EkfSlam:
    ekf = EkfSlam(SlamConfig(initial_sigma_xy_m=0.05, initial_sigma_yaw_rad=0.02,
                             robot=RobotDescription(laser_mount_y_m=0.05), **cfg))  # type: ignore[arg-type]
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
    assert np.all(ekf._P[ekf.dim:] == 0.0) and np.all(ekf._P[:, ekf.dim:] == 0.0)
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
    ekf = _filled(3, min_landmark_separation_m=0.1)
    lm = ekf.landmarks()[1]
    dup = ekf.add_landmark(_z(ekf, (lm + (0.06, 0.0))[None])[0])
    assert ekf.n_landmarks == 4
    removed = ekf.merge_converged([1])
    assert removed == 1 and ekf.n_landmarks == 3 and dup == 3
    assert np.linalg.norm(ekf.landmarks()[1] - lm) < 0.06
    _assert_sym_psd(ekf.P)
    assert ekf.merge_converged([0, 1, 2]) == 0  # nothing left closer than 0.1 m


def test_visibility_record_counts_predicted_visible_and_matched_scans() -> None:
    cfg = SlamConfig(min_sightings=1, landmark_min_match_ratio=0.0, landmark_max_missed=0)
    ekf = EkfSlam(cfg)
    rods = np.array([[3.0, 0.5], [4.0, -1.0], [-2.0, 0.0]])  # the third behind the laser
    ekf.observe(_z(ekf, rods[:2]), 0.0)
    ekf.add_landmark(_z(ekf, rods[2:])[0])
    for k in range(1, 11):
        ekf.predict(0.0, 0.0)
        ekf.observe(_z(ekf, rods[:1]), 0.04 * k)  # rod 1 unseen, rod 2 out of view
    vis, hit, miss = ekf.landmark_visibility()
    assert vis.tolist() == [11, 11, 1] and hit.tolist() == [11, 1, 1]
    assert miss.tolist() == [0, 10, 0]


def test_ghost_is_deleted_and_a_frozen_map_keeps_it() -> None:
    cfg = SlamConfig(min_sightings=1, landmark_min_visible=10, landmark_min_match_ratio=0.5)
    rods = np.array([[3.0, 0.5], [4.0, -1.0]])
    for allow in (True, False):
        ekf = EkfSlam(cfg)
        ekf.observe(_z(ekf, rods), 0.0)  # the second is a one-off ghost
        deleted = 0
        for k in range(1, 12):
            deleted += ekf.observe(_z(ekf, rods[:1]), 0.04 * k, allow_new=allow).deleted
        assert ekf.n_landmarks == (1 if allow else 2)
        assert deleted == (1 if allow else 0)


# --- closed loop: a moving object among static rods ----------------------------------------------


def test_moving_object_is_deleted_and_static_rods_survive() -> None:
    """The robot drives slowly past three rods seen at every scan (25 Hz); an object
    stands still for 1.6 s (it enters the map), then walks away at 1 m/s and vanishes.
    Every landmark it left behind is deleted; the rods stay, matched in every scan."""
    cfg = SlamConfig(initial_sigma_xy_m=1e-3, initial_sigma_yaw_rad=1e-3)
    ekf = EkfSlam(cfg)
    rods = np.array([[4.0, 1.0], [5.0, -1.2], [6.0, 0.4]])
    pose = np.zeros(3)
    rng = np.random.default_rng(5)
    r = cfg.robot.wheel_radius_m
    deleted = 0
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
        deleted += ekf.observe(z, t).deleted
    lms = ekf.landmarks()
    assert deleted >= 1
    assert lms.shape[0] == 3, lms
    assert np.abs(lms - rods).max() < 0.05
    vis, hit, _ = ekf.landmark_visibility()
    assert np.all(hit >= 0.97 * vis)
    assert np.hypot(*(ekf.pose()[:2] - pose[:2])) < 0.03
    _assert_sym_psd(ekf.P)


# --- clutter: taken for a rod from afar, not matched up close ------------------------------------


@pytest.mark.parametrize("calibrate", [False, True])
def test_clutter_seen_close_is_deleted_and_not_mapped_again(calibrate: bool) -> None:
    """The robot drives along x at 0.5 m/s (25 Hz scans) past two rods and a table leg
    1.2 m to the side of its path; the detector reports the leg as a rod beyond 2.2 m
    (one or two beams) and never closer (three beams or more). The leg is mapped from afar,
    judged once it has been predicted visible in 20 scans within 2.2 m with a match ratio
    of 0 there (a rod's is 1), deleted, and its place remembered: sightings from afar
    afterwards map nothing. The rods, passed as close, stay."""
    cfg = SlamConfig(initial_sigma_xy_m=1e-3, initial_sigma_yaw_rad=1e-3,
                     landmark_near_range_m=2.2, landmark_min_near_match_ratio=0.5,
                     calibrate_odometry=calibrate)
    ekf = EkfSlam(cfg)
    rods = np.array([[6.0, -1.2], [9.0, 1.2]])
    leg = np.array([7.5, 1.2])
    r = cfg.robot.wheel_radius_m
    rng = np.random.default_rng(8)
    pose = np.zeros(3)
    deleted = clutter = 0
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
        rep = ekf.observe(z, 0.04 * k)
        deleted += rep.deleted
        clutter += rep.clutter
    lms = ekf.landmarks()
    assert deleted == 1 and clutter == 0  # the leg is behind the laser once passed
    assert ekf.clutter_places() == pytest.approx(leg[None], abs=0.05)
    assert lms.shape[0] == 2 and np.abs(lms - rods).max() < 0.05
    # coming back towards it (from +x, looking -x): seen from afar again, not mapped
    ekf2_obs = 0
    for k in range(10):
        z = _z(ekf, leg[None] + rng.normal(0, 0.01, 2), ekf.pose())
        ekf2_obs += ekf.observe(z, 30.0 + 0.04 * k).clutter
    assert ekf2_obs == 10 and ekf.n_landmarks == 2
    _assert_sym_psd(ekf.P)
    ekf.reset()
    assert ekf.clutter_places().shape == (0, 2)


@pytest.mark.parametrize("span_s", [0.0, 1.5])
def test_a_rod_hidden_right_after_it_was_mapped_survives_the_near_span(span_s: float) -> None:
    """The robot stands still (25 Hz scans) with a rod and a table leg 2 m away, both just
    mapped. A person hides the rod in the first 12 scans, then it is matched in every scan;
    the leg is never matched that close. Judged at 20 near scans (no span), the rod has
    8/20 < 0.5 and is deleted with the leg. With ``landmark_near_min_span_s`` 1.5 s both
    are judged from 1.5 s after their first near scan: the rod then has 27/39 and stays,
    the leg (0 matched) goes at exactly that scan."""
    cfg = SlamConfig(initial_sigma_xy_m=1e-3, initial_sigma_yaw_rad=1e-3,
                     landmark_near_range_m=2.6, landmark_min_near_match_ratio=0.5,
                     landmark_min_visible=20, landmark_near_min_span_s=span_s,
                     landmark_min_match_ratio=0.0, landmark_max_missed=0)
    ekf = EkfSlam(cfg)
    rod, leg = np.array([1.9, 0.6]), np.array([1.9, -0.6])
    for p in (rod, leg):
        ekf.add_landmark(_z(ekf, p[None])[0])
    deleted_at: list[int] = []
    for k in range(60):
        seen = rod[None] if k >= 12 else np.zeros((0, 2))
        rep = ekf.observe(_z(ekf, seen, np.zeros(3)), 0.04 * k)
        deleted_at += [k] * rep.deleted
    if span_s == 0.0:
        assert deleted_at == [19, 19] and ekf.n_landmarks == 0  # 20th near scan: 8/20, 0/20
    else:
        # the first near scan is k = 0 (stamp 0 s): judged from stamp 1.5 s, k = 38 on
        assert deleted_at == [38] and ekf.n_landmarks == 1
        assert ekf.landmarks() == pytest.approx(rod[None], abs=0.02)
        assert ekf.clutter_places() == pytest.approx(leg[None], abs=0.02)
    _assert_sym_psd(ekf.P)


def test_a_place_deleted_by_the_match_ratio_is_mapped_again_only_from_closer() -> None:
    """With the near rule on, a landmark deleted by another rule leaves a suspect place.
    The laser stands 4.56 m from a post that the detector took for a rod and then misses:
    1 of 20 predicted visible scans matched, deleted by the match ratio before it ever
    came within the near range. Sightings of it from there afterwards map nothing (the
    hard hall mapped a 15 cm post again from 4.8 m after deleting it 2.6 m away); seen
    from closer than where it was deleted, the same place is mapped again (a rod that
    was hidden)."""
    cfg = SlamConfig(initial_sigma_xy_m=1e-3, initial_sigma_yaw_rad=1e-3,
                     landmark_near_range_m=2.6, landmark_min_near_match_ratio=0.5,
                     landmark_min_visible=20, landmark_min_match_ratio=0.3)
    ekf = EkfSlam(cfg)
    post = np.array([5.0, 0.3])
    ekf.add_landmark(_z(ekf, post[None])[0])
    deleted_at = [k for k in range(30)
                  if ekf.observe(np.zeros((0, 2)), 0.04 * k).deleted]
    assert deleted_at == [18] and ekf.n_landmarks == 0  # its first sighting + 19 misses
    laser_range = _z(ekf, post[None])[0, 0]  # 4.56 m
    assert ekf.suspect_places() == pytest.approx(np.array([[*post, laser_range]]), abs=1e-6)
    assert ekf.clutter_places().shape == (0, 2)  # no near evidence: not clutter
    refused = 0
    for k in range(60):  # 2.4 s of sightings from where it was deleted
        refused += ekf.observe(_z(ekf, post[None]), 2.0 + 0.04 * k).clutter
    assert refused == 60 and ekf.n_landmarks == 0
    r = cfg.robot.wheel_radius_m
    for _ in range(10):  # drive 0.28 m towards it: the laser 4.27 m from it
        ekf.predict(0.028 / r, 0.028 / r)
    assert _z(ekf, post[None])[0, 0] < laser_range - 0.25
    refused = mapped = 0
    for k in range(10):
        rep = ekf.observe(_z(ekf, post[None]), 10.0 + 0.04 * k)
        refused += rep.clutter
        mapped += len(rep.initialized)
    assert refused == 0 and mapped == 1 and ekf.n_landmarks == 1
    assert ekf.landmarks() == pytest.approx(post[None], abs=0.02)
    _assert_sym_psd(ekf.P)
    ekf.reset()
    assert ekf.suspect_places().shape == (0, 3)


def test_without_the_near_rule_no_place_is_remembered() -> None:
    """The default profile (near rule off): the same deletion leaves no place, and the
    landmark is mapped again from afar as before."""
    cfg = SlamConfig(initial_sigma_xy_m=1e-3, initial_sigma_yaw_rad=1e-3,
                     landmark_min_visible=20, landmark_min_match_ratio=0.3)
    ekf = EkfSlam(cfg)
    post = np.array([5.0, 0.3])
    ekf.add_landmark(_z(ekf, post[None])[0])
    for k in range(30):
        ekf.observe(np.zeros((0, 2)), 0.04 * k)
    assert ekf.n_landmarks == 0 and ekf.place_memory().shape == (0, 3)
    for k in range(10):
        ekf.observe(_z(ekf, post[None]), 2.0 + 0.04 * k)
    assert ekf.n_landmarks == 1

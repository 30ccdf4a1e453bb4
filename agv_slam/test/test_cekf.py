"""Compressed EKF against the plain EKF on the same inputs, and its accumulators by hand."""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np
import pytest

from agv_slam.cekf import AreaConfig, CompressedEkf
from agv_slam.ekf import EkfSlam, SlamError
from agv_slam.slam_config import SlamConfig
from tests.support import evaluation as ev


@dataclass
class _Step:
    d_r: float
    d_l: float
    z: np.ndarray  # (m, 2) range, bearing


def _corridor(n_steps: int, seed: int, ghost: bool = True) -> tuple[SlamConfig, list[_Step]]:
    """An out-and-back drive along two rows of rods (y = ±4.5 m, x = 0 … 30 m): 0.5 m/s,
    10 Hz, detections of every rod within 8 m (beyond the profile's 7.5 m: matches there
    count, misses do not) and ±85° with noise; a ghost rod seen for 20 scans near the start
    (mapped, then retired by its misses)."""
    rng = np.random.default_rng(seed)
    cfg = ev.slam_config(landmarks=ev.FULL_LOOKS, landmarks__tentative_min_span_s=0.0,
                     landmarks__tentative_max_speed_m_s=0.0)
    xs = np.arange(0.0, 30.01, 2.5)
    rods = np.concatenate([np.column_stack([xs + 0.3 * rng.uniform(-1, 1, xs.size),
                                            np.full(xs.size, y)]) for y in (-4.5, 4.5)])
    r, s = cfg.robot.wheel_radius_m, cfg.robot.half_separation_m
    mx, my, myaw = (cfg.robot.laser_mount_x_m, cfg.robot.laser_mount_y_m,
                    cfg.robot.laser_mount_yaw_rad)
    dt, v = 0.1, 0.5
    pose = np.array([cfg.initial_x_m, cfg.initial_y_m, cfg.initial_yaw_rad])
    steps = []
    for t in range(n_steps):
        # out along y = 0 for 24 m, a half circle of radius 1.5 m, back along y = 3
        turn = 480 <= t < 480 + round(math.pi * 1.5 / (v * dt))
        w = v / 1.5 if turn else 0.0
        d_r, d_l = (v + w * s) * dt / r, (v - w * s) * dt / r
        ds, dth = 0.5 * r * (d_r + d_l), r * (d_r - d_l) / (2 * s)
        pose = pose + np.array([ds * math.cos(pose[2] + 0.5 * dth),
                                ds * math.sin(pose[2] + 0.5 * dth), dth])
        th = pose[2]
        sx = pose[0] + math.cos(th) * mx - math.sin(th) * my
        sy = pose[1] + math.sin(th) * mx + math.cos(th) * my
        pts = rods if not (ghost and 30 <= t < 50) else np.vstack((rods, [[6.0, 1.5]]))
        d = pts - (sx, sy)
        rng_m = np.hypot(d[:, 0], d[:, 1])
        b = np.arctan2(d[:, 1], d[:, 0]) - th - myaw
        b = np.arctan2(np.sin(b), np.cos(b))
        seen = (rng_m < 8.0) & (np.abs(b) < 1.48)
        z = np.column_stack([rng_m[seen], b[seen]])
        z = z + rng.normal(0.0, [cfg.noise.range_sigma_m, cfg.noise.bearing_sigma_rad], size=z.shape)
        noise = rng.normal(0.0, 0.002, size=2)
        steps.append(_Step(d_r + noise[0], d_l + noise[1], z))
    return cfg, steps


def _mapped(n_steps: int, seed: int) -> tuple[SlamConfig, EkfSlam]:
    """A plain filter run along a ghost-free corridor of ``n_steps``."""
    cfg, steps = _corridor(n_steps, seed, ghost=False)
    e = EkfSlam(cfg)
    for k, st in enumerate(steps):
        e.predict(st.d_r, st.d_l)
        e.observe(st.z, 0.1 * k)
    return cfg, e


def _assert_same(c: CompressedEkf, e: EkfSlam, tol: float = 1e-9) -> None:
    assert c.n_landmarks == e.n_landmarks
    x, P = c.x, c.P
    assert x.shape == e.x.shape
    dx = np.abs(x - e.x)
    dx[2] = abs(math.remainder(float(x[2] - e.x[2]), 2 * math.pi))
    assert float(dx.max()) <= tol
    assert float(np.abs(P - e.P).max()) <= tol * max(1.0, float(np.abs(e.P).max()))
    assert np.array_equal(P, P.T)
    assert float(np.linalg.eigvalsh(P).min()) > -1e-12


def _run_pair(cfg: SlamConfig, steps: list[_Step], area: AreaConfig
              ) -> tuple[CompressedEkf, EkfSlam, int, int]:
    """Both filters on the same steps; compared after every global update the CEKF made
    (a switch) and at the end. Returns the filters, switches and landmarks deleted."""
    e = EkfSlam(cfg)
    c = CompressedEkf(cfg, area)
    deleted = 0
    for k, st in enumerate(steps):
        e.predict(st.d_r, st.d_l)
        c.predict(st.d_r, st.d_l)
        re = e.observe(st.z, 0.1 * k)
        rc = c.observe(st.z, 0.1 * k)
        assert len(rc.updated) == len(re.updated)
        assert len(rc.initialized) == len(re.initialized)
        assert rc.deleted == re.deleted
        deleted += re.deleted
        if k % 25 == 0:  # the map read between global updates (B = X_B0 + P_A0Bᵀ θ)
            before = c.global_updates
            np.testing.assert_allclose(c.landmarks(), e.landmarks(), rtol=0, atol=1e-9)
            assert c.global_updates == before
        if c.needs_switch() or k == len(steps) - 1:
            c.switch()
            _assert_same(c, e)
    return c, e, c.switches, deleted


def test_cekf_equals_ekf_over_switches_with_new_and_deleted_landmarks() -> None:
    cfg, steps = _corridor(1100, seed=3)
    c, e, switches, deleted = _run_pair(cfg, steps, AreaConfig(9.0, 3.0, 12.0))
    assert switches >= 10  # 55 m of driving, a switch every ~3 m
    assert deleted >= 1  # the ghost
    assert e.n_landmarks == 26  # every rod, once
    # the return leg re-observed the rods mapped on the way out (from B, after switches)
    assert c.active.n_landmarks < e.n_landmarks


@pytest.mark.parametrize("overrides", [{"noise.calibrate_odometry": True},
                                       {"batch_update": False, "association.method": "nn"},
                                       {"joseph_update": True}])
def test_cekf_equals_ekf_variants(overrides: dict[str, object]) -> None:
    cfg, steps = _corridor(500, seed=5)
    cfg = ev.slam_config(overrides, base=cfg)
    _, _, switches, _ = _run_pair(cfg, steps, AreaConfig(9.0, 2.0, 11.0))
    assert switches >= 5


def test_whole_map_active_skips_the_accumulators() -> None:
    """With every landmark in A (no B) the accumulators are not kept; the filter is still
    the plain one, across switches and new landmarks."""
    cfg, steps = _corridor(300, seed=9)
    c, e, switches, _ = _run_pair(cfg, steps, AreaConfig(9.0, 3.0, 1000.0))
    assert switches >= 3 and e.n_landmarks > 10
    assert not c.accumulators.tracking
    np.testing.assert_array_equal(c.accumulators.psi, 0.0)


def test_merge_inside_the_area_is_recorded() -> None:
    """A fusion of two active landmarks (an update on A only) reaches B exactly."""
    cfg, e = _mapped(200, seed=7)
    c = CompressedEkf.from_filter(e, AreaConfig(5.0, 1.0, 6.0))
    assert 0 < c.active.n_landmarks < e.n_landmarks
    a, b = c.accumulators.ids[0], c.accumulators.ids[1]
    c.predict(0.1, 0.1)
    e.predict(0.1, 0.1)
    c.active.fuse_landmarks(0, 1)
    e.fuse_landmarks(a, b)
    c.global_update()
    _assert_same(c, e)


def test_accumulator_identities_by_hand() -> None:
    """Robot + one landmark in A, one landmark in B: Φ, Ψ, θ of one prediction and one
    update equal the textbook terms, and recover the plain EKF's P_AB, P_BB, X_B."""
    cfg = SlamConfig(initial_sigma_xy_m=0.05, initial_sigma_yaw_rad=0.02)
    e = EkfSlam(cfg)
    e.add_landmark([3.0, 0.2])  # near: A
    e.add_landmark([30.0, -0.1])  # far: B
    e.predict(0.4, 0.3)
    c = CompressedEkf.from_filter(e, AreaConfig(5.0, 1.0, 6.0))
    assert c.accumulators.ids == [0]
    A = np.arange(5)
    B = np.array([5, 6])
    P0, x0 = e.P.copy(), e.x.copy()
    # prediction: F_A by hand (the plain EKF's A_x on the robot rows)
    d_r, d_l = 0.5, 0.2
    _, F_R, _ = e.motion_jacobians(d_r, d_l)
    F = np.eye(5)
    F[:3, :3] = F_R
    e.predict(d_r, d_l)
    c.predict(d_r, d_l)
    np.testing.assert_allclose(c.accumulators.phi, F, atol=1e-12)
    # update with landmark 0: H_A, S, K, ν by hand at the predicted estimate
    zhat, HR, HL = e.predicted_observations([0])
    H = np.hstack((HR[0], HL[0]))
    Pp = e.P.copy()
    S = H @ Pp[:5, :5] @ H.T + e.measurement_covariance()
    z = zhat[0] + np.array([0.02, -0.01])
    nu = z - zhat[0]
    K = Pp[:5, :5] @ H.T @ np.linalg.inv(S)
    e.update_batch([0], [z])
    c.update_batch([0], [z])
    Si = np.linalg.inv(S)
    phi = (np.eye(5) - K @ H) @ F
    psi = F.T @ H.T @ Si @ H @ F
    theta = F.T @ H.T @ Si @ nu
    np.testing.assert_allclose(c.accumulators.phi, phi, atol=1e-12)
    np.testing.assert_allclose(c.accumulators.psi, psi, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(c.accumulators.theta, theta, rtol=1e-9, atol=1e-12)
    # the identities against the plain EKF
    P_AB0, P_BB0 = P0[np.ix_(A, B)], P0[np.ix_(B, B)]
    np.testing.assert_allclose(e.P[np.ix_(A, B)], phi @ P_AB0, atol=1e-14)
    np.testing.assert_allclose(e.P[np.ix_(B, B)], P_BB0 - P_AB0.T @ psi @ P_AB0, atol=1e-14)
    np.testing.assert_allclose(e.x[B], x0[B] + P_AB0.T @ theta, atol=1e-12)
    # and the CEKF's global update applies them
    _assert_same(c, e, tol=1e-12)


def test_out_of_area_landmark_forces_a_switch() -> None:
    cfg = SlamConfig()
    e = EkfSlam(cfg)
    e.add_landmark([3.0, 0.2])
    e.add_landmark([30.0, -0.1])
    c = CompressedEkf.from_filter(e, AreaConfig(5.0, 1.0, 6.0))
    c.predict(0.3, 0.3)
    n_sw = c.switches
    c.update_batch([0], [[3.0, 0.2]])
    assert c.switches == n_sw
    with pytest.raises(SlamError, match="out of the active area"):
        c.update_batch([1], [[30.0, -0.1]])
    assert c.switches == n_sw + 1


def test_switch_rule_distance_and_reach() -> None:
    cfg = SlamConfig()
    e = EkfSlam(cfg)
    e.add_landmark([11.0, 0.0])  # 11.45 m from the robot centre: B for a 10 m area
    c = CompressedEkf.from_filter(e, AreaConfig(reach_m=9.0, switch_distance_m=3.0,
                                                active_radius_m=10.0))
    assert c.active.n_landmarks == 0
    assert not c.needs_switch()
    # 2.6 m forward: within the switch distance, but the B landmark is now within reach
    r = cfg.robot.wheel_radius_m
    c.predict(2.6 / r, 2.6 / r)
    assert c.needs_switch()
    c.switch()
    assert c.active.n_landmarks == 1 and not c.needs_switch()
    with pytest.raises(SlamError):
        AreaConfig(reach_m=9.0, switch_distance_m=3.0, active_radius_m=8.0)


def test_from_filter_copies() -> None:
    cfg, e = _mapped(60, seed=1)
    before = copy.deepcopy(e)
    c = CompressedEkf.from_filter(e)
    c.predict(0.2, 0.2)
    c.switch()
    np.testing.assert_array_equal(e.x, before.x)  # the source filter is not touched
    np.testing.assert_array_equal(e.P, before.P)


def test_reset_set_map_and_config() -> None:
    cfg, steps = _corridor(150, seed=2, ghost=False)
    c = CompressedEkf(cfg, AreaConfig(5.0, 1.0, 6.0))
    for k, st in enumerate(steps):
        c.predict(st.d_r, st.d_l)
        c.observe(st.z, 0.1 * k)
    assert c.n_landmarks > c.active.n_landmarks > 0
    lms = c.landmarks()
    cov = c.P[3:, 3:].copy()
    c.reset()
    assert c.n_landmarks == 0 and c.active.n_landmarks == 0
    np.testing.assert_array_equal(c.pose(), [cfg.initial_x_m, cfg.initial_y_m,
                                              cfg.initial_yaw_rad])
    c.set_map(lms, cov)
    np.testing.assert_allclose(c.landmarks(), lms, atol=1e-12)
    assert 0 < c.active.n_landmarks < c.n_landmarks  # the area around the start pose
    e = EkfSlam(cfg)
    e.set_map(lms, cov)
    _assert_same(c, e, tol=1e-12)
    c.set_config(ev.slam_config({"noise.range_sigma_m": 0.05}, base=cfg))
    assert c.active.config.noise.range_sigma_m == 0.05
    assert c.active.config.landmarks.max_count == cfg.landmarks.max_count - (c.n_landmarks
                                                                - c.active.n_landmarks)


def test_pipeline_opt_in_equals_plain_on_a_lap() -> None:
    """``compressed_ekf`` in the pipeline: the same estimates as the plain filter on a
    synthetic lap of the demo hall (area smaller than the hall, so B is not empty)."""
    from tests.support import evaluation as ev

    # reach 7.5 + 1.5 = 9.0 m, switch at 0.5 m from the area's centre: a 9.5 m area
    area = {"compressed.switch_distance_m": 0.5}
    lap = ev.synthetic_lap(ev.lap_config(), np.random.default_rng(4), duration_s=40.0)
    plain = ev.run_pipeline(lap, ev.lap_config(area))
    comp = ev.run_pipeline(lap, ev.lap_config(area, estimator="compressed_ekf"))
    c = comp.pipeline.ekf
    assert isinstance(c, CompressedEkf)
    assert c.switches >= 5
    assert c.active.n_landmarks < c.n_landmarks  # some of the map is in B
    ok = np.isfinite(plain.poses[:, 0])
    assert np.array_equal(ok, np.isfinite(comp.poses[:, 0])) and ok.sum() > 1000
    np.testing.assert_allclose(comp.poses[ok], plain.poses[ok], rtol=0, atol=1e-9)
    np.testing.assert_allclose(comp.covariances[ok], plain.covariances[ok], rtol=0, atol=1e-12)
    np.testing.assert_allclose(comp.landmarks, plain.landmarks, rtol=0, atol=1e-9)
    np.testing.assert_allclose(comp.landmark_covariances, plain.landmark_covariances,
                               rtol=0, atol=1e-12)


def test_reseat_robot_as_the_plain_filter() -> None:
    cfg, steps = _corridor(300, seed=6, ghost=False)
    e = EkfSlam(cfg)
    c = CompressedEkf(cfg, AreaConfig(9.0, 1.0, 10.0))
    for k, st in enumerate(steps):
        for f in (e, c):
            f.predict(st.d_r, st.d_l)
            f.observe(st.z, 0.1 * k)
    pose, cov = np.array([1.0, -0.5, 0.3]), np.diag([0.04, 0.04, 0.01])
    switches = c.switches
    e.reseat_robot(pose, cov)
    c.reseat_robot(pose, cov)
    assert c.switches == switches + 1  # a new area around the re-seated robot
    assert 0 < c.active.n_landmarks < c.n_landmarks
    np.testing.assert_array_equal(c.pose(), e.pose())
    _assert_same(c, e)

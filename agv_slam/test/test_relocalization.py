"""Global relocalization: hand-built constellations, then the default hall from simulated scans."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from agv_hw_sim.lidar import beam_angles
from agv_hw_sim.sim_core import AgvSimulator, SimConfig
from agv_hw_sim.world import World, default_world
from agv_msgs_py.geometry import wrap_angle
from agv_slam.detector import detect_landmarks
from agv_slam.detector_base import DetectorConfig
from agv_slam.map_file import LandmarkMap
from agv_slam.observation_model import predict_range_bearing
from agv_slam.relocalization import ConstellationMatcher, RelocalizationParams
from agv_slam.slam_config import SlamConfig
from agv_slam.slam_pipeline import SlamPipeline
from tests.support.evaluation import slam_config

PARAMS = RelocalizationParams()
MOUNT = PARAMS.laser_mount


def _scan_of(landmarks: np.ndarray, pose: tuple[float, float, float], visible: list[int],
             rng: np.random.Generator | None = None) -> np.ndarray:
    z = predict_range_bearing(np.array(pose), landmarks[visible], MOUNT)[0]
    if rng is not None:
        z = z + rng.normal(0.0, 1.0, z.shape) * (PARAMS.range_sigma_m, PARAMS.bearing_sigma_rad)
    return z


def _pose_error(a: np.ndarray, b: tuple[float, float, float]) -> tuple[float, float]:
    return float(np.hypot(a[0] - b[0], a[1] - b[1])), abs(wrap_angle(float(a[2] - b[2])))


ASYM = np.array([[4.0, 0.0], [5.0, 2.5], [3.0, -2.0], [6.5, -1.0], [2.5, 1.5], [-3.0, 4.0]])


def test_an_asymmetric_constellation_is_found_exactly() -> None:
    pose = (0.3, -0.2, 0.25)
    z = _scan_of(ASYM, pose, [0, 1, 2, 3, 4])
    res = ConstellationMatcher(ASYM, None, PARAMS).match(z)
    assert res.status == "found" and res.best is not None
    dxy, dyaw = _pose_error(res.best.pose, pose)
    assert dxy < 1e-9 and dyaw < 1e-9  # noise-free detections: Gauss-Newton converges
    assert res.best.matches == ((0, 0), (1, 1), (2, 2), (3, 3), (4, 4))
    assert res.best.missed == 0 and res.best.nis < 1e-12


def test_outliers_are_left_out_and_noise_stays_within_the_covariance() -> None:
    rng = np.random.default_rng(2)
    pose = (0.3, -0.2, 0.25)
    z = _scan_of(ASYM, pose, [0, 1, 2, 3, 4], rng)
    z = np.vstack([z[:2], [[2.0, 0.9]], z[2:], [[5.5, -0.4]]])  # two clutter detections
    res = ConstellationMatcher(ASYM, None, PARAMS).match(z)
    assert res.status == "found" and res.best is not None
    assert {d for d, _ in res.best.matches} == {0, 1, 3, 4, 5}
    assert [lm for _, lm in res.best.matches] == [0, 1, 2, 3, 4]
    e = res.best.pose - np.array(pose)
    e[2] = wrap_angle(float(e[2]))
    assert float(e @ np.linalg.solve(res.best.covariance, e)) < 16.27  # chi2(3) 99.9 %
    assert res.best.nis <= res.best.nis_bound


def test_a_square_is_ambiguous_until_a_prior_picks_one_of_its_four_turns() -> None:
    square = np.array([[2.0, 2.0], [-2.0, 2.0], [-2.0, -2.0], [2.0, -2.0]])
    pose = (-0.45, 0.0, 0.0)  # the laser at the centre: all four rods in view
    z = _scan_of(square, pose, [0, 3])
    z = np.vstack([z, _scan_of(square, pose, [1, 2])])
    wide = dataclasses.replace(PARAMS, half_fov_rad=math.pi)
    res = ConstellationMatcher(square, None, wide).match(z)
    assert res.status == "ambiguous" and len(res.hypotheses) == 4
    yaws = sorted(round(math.degrees(wrap_angle(float(h.pose[2])))) % 360 for h in res.hypotheses)
    assert yaws == [0, 90, 180, 270]
    prior = (np.array([0.0, 0.0, 0.3]), np.diag([100.0, 100.0, 0.3 ** 2]))
    res = ConstellationMatcher(square, None, wide).match(z, prior)
    assert res.status == "found" and res.best is not None
    assert _pose_error(res.best.pose, pose)[0] < 1e-9


def test_rods_a_wrong_pose_predicts_visible_count_against_it() -> None:
    tri = np.array([[3.0, 0.0], [4.0, 1.5], [5.0, -1.0]])
    # the same triangle again 20 m away, with a fourth rod beside it
    twin = tri + (20.0, 0.0)
    lms = np.vstack([tri, twin, [[23.5, 0.2]]])
    z = _scan_of(lms, (0.0, 0.0, 0.0), [0, 1, 2])
    res = ConstellationMatcher(lms, None, PARAMS).match(z)
    assert res.status == "found" and res.best is not None and res.best.missed == 0
    assert _pose_error(res.best.pose, (0.0, 0.0, 0.0))[0] < 1e-9
    assert [h.missed for h in res.hypotheses] == [0, 1]  # the twin predicts rod 6 visible


def test_too_few_detections_or_landmarks_give_none() -> None:
    m = ConstellationMatcher(ASYM, None, PARAMS)
    assert m.match(_scan_of(ASYM, (0.0, 0.0, 0.0), [0, 2])).status == "none"
    assert ConstellationMatcher(ASYM[:2], None, PARAMS).match(
        _scan_of(ASYM, (0.0, 0.0, 0.0), [0, 1, 2])).status == "none"


# --- the default hall, simulated scans --------------------------------------------------------
RELOC_S = 5.0  # sim seconds allowed
N_STARTS = 10


def _free(world: World, p: np.ndarray) -> bool:
    """At least 0.8 m from the walls, rods and boxes (the AGV is 1.0 m x 0.6 m)."""
    x0, y0, x1, y1 = -10.0, -6.0, 10.0, 6.0
    if not (x0 + 0.8 < p[0] < x1 - 0.8 and y0 + 0.8 < p[1] < y1 - 0.8):
        return False
    if np.min(np.hypot(*(world.rod_positions - p[:2]).T)) < 0.8:
        return False
    a, b = world.segments[:, :2], world.segments[:, 2:4]
    d = b - a
    t = np.clip(np.einsum("ij,ij->i", p[:2] - a, d) / np.einsum("ij,ij->i", d, d), 0.0, 1.0)
    return bool(np.min(np.hypot(*(a + t[:, None] * d - p[:2]).T)) > 0.8)


def _random_starts(world: World, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out: list[np.ndarray] = []
    while len(out) < N_STARTS:
        p = np.array([rng.uniform(-10, 10), rng.uniform(-6, 6), rng.uniform(-math.pi, math.pi)])
        if _free(world, p):
            out.append(p)
    return out


def _relocalize(world: World, start: np.ndarray, cfg: SlamConfig, seed: int,
                turn_rad_s: float) -> tuple[float | None, np.ndarray, np.ndarray, str]:
    """Sim core (wheels, encoders, LMS) + detector + pipeline in localization mode without a
    start pose; the AGV stands or turns in place. Returns when it was localized (sim s after
    the first scan), the estimate and the truth then, the last relocalization status."""
    sim_cfg = SimConfig(seed=seed, initial_x_m=float(start[0]), initial_y_m=float(start[1]),
                        initial_yaw_rad=float(start[2]))
    sim = AgvSimulator(sim_cfg, world)
    det_cfg = DetectorConfig()
    angles = beam_angles(sim_cfg.laser)
    rods = world.rod_positions  # the map: the rods, 1 mm standard deviation
    pipe = SlamPipeline(cfg, start_map=LandmarkMap(rods, np.eye(2 * rods.shape[0]) * 1e-6))
    phys_ns = round(1e9 / sim_cfg.physics_rate_hz)
    js_every = round(sim_cfg.physics_rate_hz / sim_cfg.joint_states_rate_hz)
    scan_every = round(sim_cfg.physics_rate_hz / sim_cfg.laser.rate_hz)
    t_first = None
    for k in range(math.ceil((RELOC_S + 0.2) * sim_cfg.physics_rate_hz)):
        sim.step(phys_ns * 1e-9, 0.0, turn_rad_s)
        if (k + 1) % js_every == 0:
            enc = sim.encoder_angles()
            pipe.on_wheel_state(sim.time_ns, float(enc[0]), float(enc[1]))
            if pipe.localized and t_first is not None:
                return ((sim.time_ns - t_first) * 1e-9, pipe.ekf.pose(), sim.pose.copy(),
                        "found")
        if (k + 1) % scan_every == 0:
            pts = detect_landmarks(sim.scan().astype(np.float32), float(np.float32(angles[0])),
                                   float(np.float32(sim_cfg.laser.resolution_rad)), det_cfg,
                                   scan_range_min=sim_cfg.laser.min_range_m,
                                   scan_range_max=sim_cfg.laser.max_range_m)
            t_first = sim.time_ns if t_first is None else t_first
            pipe.on_landmarks(sim.time_ns, np.asarray(pts, dtype=float).reshape(-1, 2))
            if (sim.time_ns - t_first) * 1e-9 > RELOC_S:
                break
    last = pipe.ekf.last_relocalization  # type: ignore[union-attr]
    return None, pipe.ekf.pose(), sim.pose.copy(), last.status if last else "none"


def _report(label: str, results: list[tuple[float | None, np.ndarray, np.ndarray, str]]
            ) -> tuple[int, int]:
    good = wrong = 0
    lines = []
    for t, est, true, status in results:
        dxy, dyaw = _pose_error(est, tuple(true))  # type: ignore[arg-type]
        ok = t is not None and dxy < 0.05 and dyaw < math.radians(2.0)
        good += ok
        wrong += t is not None and not ok
        lines.append(f"  start {np.round(true, 2)}: "
                     + (f"{t:.2f} s, error {1e3 * dxy:.1f} mm {math.degrees(dyaw):.2f} deg"
                        if t is not None else f"not found ({status})"))
    print(f"\n{label}: {good}/{len(results)} within {RELOC_S:g} s, {wrong} wrong\n"
          + "\n".join(lines))
    return good, wrong


def _config(**kw: object) -> SlamConfig:
    kw = {"initial_sigma_xy_m": 1e3, "initial_sigma_yaw_rad": math.pi, **kw}
    return slam_config(mode="localization", map__file="in-memory",
                       **kw)  # type: ignore[arg-type]


def symmetric_hall() -> World:
    """The default hall with its two symmetry-breaking rods put back: point-symmetric."""
    w = default_world()
    rods = w.rods.copy()
    rods[0, :2] = (-2.0, -5.0)   # the mirror of (2, 5)
    rods[10, :2] = (-8.0, 2.0)   # the mirror of (8, -2)
    return dataclasses.replace(w, rods=rods)


def _max_mirror_gap(rods: np.ndarray) -> float:
    """How far the rods turned by 180 deg about the hall's centre land from the nearest rod."""
    mirrored = -rods
    return float(np.max(np.min(np.hypot(*(mirrored[:, None] - rods[None]).transpose(2, 0, 1)),
                               axis=1)))


def test_the_default_hall_has_no_point_symmetry() -> None:
    assert _max_mirror_gap(default_world().rod_positions) > 0.9
    assert _max_mirror_gap(symmetric_hall().rod_positions) < 1e-12


def test_a_point_symmetric_hall_stays_ambiguous_from_rods_alone() -> None:
    world = symmetric_hall()
    results = [_relocalize(world, s, _config(), 100 + i, turn_rad_s=0.8)
               for i, s in enumerate(_random_starts(world, 11))]
    good, wrong = _report("point-symmetric hall, no prior", results)
    assert good == 0 and wrong == 0  # never a guess: both twins explain every scan
    assert sum(r[3] == "ambiguous" for r in results) >= 9


@pytest.mark.parametrize(("hall", "prior_yaw_sigma", "turn"), [
    ("default", 0.0, 0.8),     # unknown start, turning in place
    ("symmetric", 0.5, 0.8),   # a symmetric hall: heading known within ~30 deg resolves it
])
def test_relocalization_from_random_starts_within_5_s(hall: str, prior_yaw_sigma: float,
                                                       turn: float) -> None:
    world = symmetric_hall() if hall == "symmetric" else default_world()
    starts = _random_starts(world, 7)
    rng = np.random.default_rng(3)
    results = []
    for i, s in enumerate(starts):
        kw: dict[str, object] = {}
        if prior_yaw_sigma:
            kw = {"initial_yaw_rad": wrap_angle(float(s[2] + rng.uniform(-0.5, 0.5))),
                  "initial_sigma_yaw_rad": prior_yaw_sigma}
        results.append(_relocalize(world, s, _config(**kw), 200 + i, turn))
    good, wrong = _report(f"{hall} hall, prior yaw sigma {prior_yaw_sigma}", results)
    assert good >= 9 and wrong == 0


# --- the per-scan budget ----------------------------------------------------------------------
def _field(n: int, seed: int) -> np.ndarray:
    """``n`` rods scattered over a 40 m × 40 m field (no lattice: a jittered grid)."""
    rng = np.random.default_rng(seed)
    side = int(math.ceil(math.sqrt(n)))
    g = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)[:n]
    return g * (40.0 / side) + rng.uniform(-0.8, 0.8, (n, 2))


def _visible_scan(landmarks: np.ndarray, pose: tuple[float, float, float],
                  rng: np.random.Generator) -> np.ndarray:
    from agv_slam.association import predicted_visible

    zhat = predict_range_bearing(np.array(pose), landmarks, MOUNT)[0]
    vis = predicted_visible(zhat, PARAMS.max_range_m, PARAMS.half_fov_rad,
                            PARAMS.occlusion_radius_m)
    return _scan_of(landmarks, pose, np.flatnonzero(vis).tolist(), rng)


def test_a_search_in_slices_decides_as_the_whole_search_and_keeps_to_its_budget() -> None:
    """However the votes are spread over calls, the decision is the same; each call does
    at most its budget of votes (verifications and scores counted at their cost)."""
    from agv_slam import relocalization as rl

    L = _field(150, 4)
    pose = (20.3, 19.1, 0.7)
    z = _visible_scan(L, pose, np.random.default_rng(5))
    m = ConstellationMatcher(L, None, PARAMS)
    whole = m.match(z)
    search = m.start(z)
    calls, budget = 0, 10
    while True:
        before = search._next
        done = search.advance(budget)
        assert search._next - before <= budget
        calls += 1
        if done:
            break
    assert calls > 3 and search.votes > 3 * budget
    sliced = search.result()
    assert sliced.status == whole.status == "found"
    assert sliced.best is not None and whole.best is not None
    assert np.array_equal(sliced.best.pose, whole.best.pose)
    assert _pose_error(sliced.best.pose, pose)[0] < 0.05
    with pytest.raises(ValueError, match="not done"):
        m.start(z).result()
    assert rl.VERIFY_COST_BASE > rl.PRESCORE_COST >= 1


def test_the_votes_skipped_by_their_support_change_no_decision(monkeypatch: pytest.MonkeyPatch
                                                              ) -> None:
    """A vote's support (detections within seed_radius_m of some landmark at its pose,
    vectorized) bounds the set of pairs it gives; skipping the votes whose support cannot
    reach min_inliers or the best score so far less the margin decides as the search that
    pairs every vote, on scans of a dense field, with far fewer pairings."""
    from agv_slam import relocalization as rl

    L = _field(400, 9)
    rng = np.random.default_rng(11)
    m = ConstellationMatcher(L, None, PARAMS)
    calls = {"n": 0}
    assign = rl.ConstellationMatcher._assign

    def counted(self: ConstellationMatcher, *a: object) -> object:
        calls["n"] += 1
        return assign(self, *a)  # type: ignore[arg-type]

    for pose in ((20.3, 19.1, 0.7), (8.2, 31.0, -2.4), (33.0, 6.5, 1.9)):
        z = _visible_scan(L, pose, rng)
        search = m.start(z)
        poses = search._vote_poses(0, search.votes)
        support = search._support(poses)
        seed_r = np.full(search._q.shape[0], PARAMS.seed_radius_m)
        for v in range(0, search.votes, 7):
            assert len(m._assign(poses[v], search._q, seed_r)) <= support[v]
        calls["n"] = 0
        monkeypatch.setattr(rl.ConstellationMatcher, "_assign", counted)
        pruned = m.match(z)
        pruned_calls, calls["n"] = calls["n"], 0
        monkeypatch.setattr(rl.RelocalizationSearch, "_support",
                            lambda self, poses: np.full(poses.shape[0], 10 ** 6))
        full = m.match(z)
        monkeypatch.undo()
        print(f"\n{search.votes} votes: {pruned_calls} pairings with the skips, {calls['n']} without")
        assert full.status == pruned.status == "found"
        assert full.best is not None and pruned.best is not None
        assert np.array_equal(full.best.pose, pruned.best.pose)
        assert [h.pose.tolist() for h in full.hypotheses] == \
            [h.pose.tolist() for h in pruned.hypotheses]
        assert _pose_error(pruned.best.pose, pose)[0] < 0.05
        assert calls["n"] > search.votes // 2  # without the skips nearly every vote is paired
        assert pruned_calls < calls["n"] // 2


def test_a_localizer_searching_over_several_scans_carries_the_pose_found_to_the_current_scan(
        ) -> None:
    """The robot drives while the search runs over many scans: the pose found for the scan
    the search started on is moved by the odometry since, so it is where the robot is."""
    from agv_slam import relocalization as rl
    from agv_slam.localization import Localizer

    L = _field(400, 7)
    n = L.shape[0]
    cfg = slam_config(mode="localization", map__file="field.yaml", initial_sigma_xy_m=1e3,
                     initial_sigma_yaw_rad=math.pi,
                     noise__wheel_var_per_rad=1e-12, noise__wheel_floor_rad=1e-9)
    loc = Localizer(cfg, LandmarkMap(L, 1e-6 * np.eye(2 * n)))
    r, s = cfg.robot.wheel_radius_m, cfg.robot.half_separation_m
    rng = np.random.default_rng(8)
    pose = np.array([20.3, 19.1, 0.7])
    d_r, d_l = 0.02 / r, 0.019 / r  # a gentle left curve, 2 cm per scan
    scans = 0
    while not loc.localized and scans < 3000:
        loc.observe(_visible_scan(L, tuple(pose), rng), 0.05 * scans)
        scans += 1
        if loc.localized:
            break
        loc.predict(d_r, d_l)  # the true robot moves the same (noise-free odometry)
        ds, dth = 0.5 * r * (d_r + d_l), 0.5 * r * (d_r - d_l) / s
        pose = pose + [ds * math.cos(pose[2] + dth / 2), ds * math.sin(pose[2] + dth / 2), dth]
    # the search spanned many scans: at 20 Hz a scan's share is VOTES_PER_S / 20 votes
    assert scans > 10 and rl.VOTES_PER_S * 0.05 < rl.MAX_VOTES_PER_SCAN
    assert loc.localized
    dxy, dyaw = _pose_error(loc.pose(), tuple(pose))
    assert dxy < 0.05 and dyaw < 0.02

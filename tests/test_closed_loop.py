"""The in-process closed loop (bringup/closed_loop.py): hand-checked cases, determinism,
the metrics schema of ``make demo``, and its closed-loop behaviour over seeds."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agv_hw_sim.world import World
from agv_msgs_py.config import ConfigError
from bringup import closed_loop as cl

REPO = Path(__file__).resolve().parents[1]
#: A 6 m straight line from the demo start, with no sensor or wheel noise.
EXACT = {"backstepping_tracker.trajectory": "line", "backstepping_tracker.length_m": 6.0,
         "backstepping_tracker.origin_y_m": -3.0, "agv_sim.laser.range_sigma_m": 0.0,
         "agv_sim.encoder.ticks_per_rev": 10_000_000, "agv_sim.drive.slip_sigma": 0.0}


def test_a_straight_line_with_exact_odometry_and_no_landmarks_has_no_slam_error() -> None:
    """No rods: the EKF runs on the wheel increments alone, which are exact (10^7 ticks a
    turn, no slip, true geometry = nominal), so its pose is the true pose to the encoder's
    quantization (6e-7 rad a tick = 6e-8 m at r = 0.1 m), whatever the loop's delays."""
    setup = cl.load_setup(overrides=EXACT)
    setup = dataclasses.replace(cl.seeded_setup(setup, 0, start_error=False),
                                world=World(name="empty"))
    res = cl.run_closed_loop(setup)
    assert res.status == "finished"
    slam = res.metrics["slam_pose"]
    assert slam["samples"] > 700  # 50 Hz over the 15 s line
    assert slam["max_m"] < 1e-6
    assert slam["yaw_rmse_rad"] < 1e-6
    # the tracker drove the line: tracking error of the exact pose only (delays, ramps)
    assert res.metrics["tracking"]["max_m"] < 2e-3
    assert res.metrics["landmarks"]["estimated"] == 0


def test_exact_sensors_on_a_straight_line_give_a_millimetre_map() -> None:
    """Noise-free scans and exact odometry in the default hall: the SLAM pose error is the
    detector's centre estimate of a rod from its beams, a few millimetres (2.8 mm RMS
    measured), far below the noisy demo's."""
    res = cl.run_closed_loop(cl.seeded_setup(cl.load_setup(overrides=EXACT), 0,
                                             start_error=False))
    assert res.status == "finished"
    assert res.metrics["slam_pose"]["rmse_m"] < 5e-3
    assert res.metrics["landmarks"]["rmse_m"] < 6e-3
    assert res.metrics["landmarks"]["spurious"] == 0


def test_the_lyapunov_function_does_not_increase_from_an_offset_start() -> None:
    """Eq. (6): V0 = e1²/2 + e2²/2 + (1 − cos e3)/k2 is non-increasing along the closed loop
    of Eq. (4)-(5). The AGV starts 5 cm beside and 0.05 rad across the line and tracks the
    true pose; in discrete time (50 Hz commands held, a motor lag) V0 may rise by a rounding
    of the continuous law, here at most 1e-5 of V0(0) a step, and decays to < 1e-3 of it."""
    setup = cl.seeded_setup(cl.load_setup(overrides=EXACT, pose_source="ground_truth"), 0,
                            start_error=False)
    setup = dataclasses.replace(setup, sim=dataclasses.replace(
        setup.sim, initial_y_m=-2.95, initial_yaw_rad=0.05))
    res = cl.run_closed_loop(setup)
    v = res.lyapunov
    assert v.size > 700
    v0 = float(v[0])
    assert v0 == pytest.approx(0.5 * 0.05 ** 2 + (1 - math.cos(0.05)) / setup.tracker.k2,
                               rel=0.05)
    assert np.max(np.diff(v)) <= 1e-5 * v0
    assert v[-1] < 1e-3 * v0


def test_a_run_is_deterministic_for_its_seed() -> None:
    short = {"backstepping_tracker.trajectory": "line", "backstepping_tracker.length_m": 4.0,
             "backstepping_tracker.origin_y_m": -3.0}
    setup = cl.load_setup(overrides=short)
    a = cl.run_closed_loop(cl.seeded_setup(setup, 7))
    b = cl.run_closed_loop(cl.seeded_setup(setup, 7))
    c = cl.run_closed_loop(cl.seeded_setup(setup, 8))
    assert json.dumps(a.metrics, sort_keys=True, default=str) == json.dumps(
        b.metrics, sort_keys=True, default=str)
    assert np.array_equal(a.run.slam.poses, b.run.slam.poses)
    assert not np.array_equal(a.run.slam.poses, c.run.slam.poses)


def test_the_metrics_have_the_schema_of_make_demo() -> None:
    """Every key of a make-demo metrics.json (docs/results/demo_metrics.json) but those of the bag
    and the wall clock is in the loop's metrics, with the same nesting."""
    demo = json.loads((REPO / "docs" / "results" / "demo_metrics.json").read_text())
    res = cl.run_closed_loop(cl.seeded_setup(cl.load_setup(overrides={
        "backstepping_tracker.trajectory": "line", "backstepping_tracker.length_m": 3.0,
        "backstepping_tracker.origin_y_m": -3.0}), 1))
    for key in set(demo) - {"bag", "wall_time_s", "world", "tum", "messages"}:
        assert key in res.metrics, key
        if isinstance(demo[key], dict) and key != "odometry_calibration":
            assert set(demo[key]) <= set(res.metrics[key]), key


def test_seeds_draw_the_start_the_walkers_and_the_geometry() -> None:
    base = cl.load_setup(profile="hard")
    a = cl.seeded_setup(base, 1, geometry_error=0.01)
    b = cl.seeded_setup(base, 2, geometry_error=0.01)
    assert a.sim.seed == 1 and b.sim.seed == 2
    assert a.sim.initial_pose.tolist() != b.sim.initial_pose.tolist()
    assert np.abs(a.sim.initial_pose - base.sim.initial_pose).max() < 0.01  # the EKF's σ
    ga, gb = a.sim.true_geometry, b.sim.true_geometry
    assert ga != gb
    for g in (ga, gb):
        for k in (g.left_wheel_radius_scale, g.right_wheel_radius_scale,
                  g.wheel_separation_scale):
            assert 0.99 <= k <= 1.01
    assert [w.start_m for w in a.world.walkers] != [w.start_m for w in b.world.walkers]
    assert cl.seeded_setup(base, 1).sim.true_geometry == base.sim.true_geometry


def test_bad_setups_name_what_is_wrong() -> None:
    with pytest.raises(ConfigError, match="ekf_slam.no_such_parameter"):
        cl.load_setup(overrides={"ekf_slam.no_such_parameter": 1})
    with pytest.raises(ConfigError, match="nodex"):
        cl.load_setup(overrides={"nodex.k1": 1.0})
    with pytest.raises(ConfigError, match="backstepping_tracker.k1"):
        cl.load_setup(overrides={"backstepping_tracker.k1": -1.0})
    with pytest.raises(cl.LoopError, match="profile"):
        cl.load_setup(profile="nope")
    with pytest.raises(cl.LoopError, match="detection_latency_s"):
        cl.LoopTiming(detection_latency_s=math.nan)
    with pytest.raises(cl.LoopError, match="geometry_error"):
        cl.seeded_setup(cl.load_setup(), 0, geometry_error=-0.1)


def test_the_chi2_band_of_one_run() -> None:
    lo, hi = cl.NEES_BAND
    assert cl.chi2_3_cdf(lo) == pytest.approx(0.025, abs=1e-9)
    assert cl.chi2_3_cdf(hi) == pytest.approx(0.975, abs=1e-9)
    assert (lo, hi) == pytest.approx((0.2158, 9.3484), abs=1e-4)  # tables of χ²₃
    s = cl.nees_summary(np.arange(6.0), np.array([1.0, 2.0, 3.0, 20.0, 0.1, np.nan]), 2.0)
    assert s["samples"] == 5
    assert s["in_band_share"] == pytest.approx(3 / 5)
    assert s["series"] == pytest.approx([1.5, 11.5, 0.1])


@pytest.mark.parametrize("seed", [11, 12])  # 50 seeds: make sweep
def test_the_default_lap_meets_the_demo_targets(seed: int) -> None:
    """The demo lap with SLAM in the loop, seeded: every target of make demo."""
    res = cl.run_closed_loop(cl.seeded_setup(cl.load_setup(), seed))
    m = res.metrics
    assert res.status == "finished"
    assert m["targets_missed"] == []
    assert m["landmarks"]["passed_mapped_exactly_once"] is True
    assert m["landmarks"]["spurious"] == 0
    assert m["tracking"]["rmse_m"] < 0.01
    assert 0.05 < m["nees"]["mean"] < 9.0  # not wildly over/under-confident


@pytest.mark.parametrize("relay", [cl.ScanRelay(drop_every=2), cl.ScanRelay(delay_s=0.1)],
                         ids=["drop_every_second", "delay_100ms"])
def test_a_lossy_or_late_scan_link_keeps_slam_and_tracking_within_bounds(
        relay: cl.ScanRelay) -> None:
    """Scans lost (every second one) or 100 ms (sim) late between agv_sim and the detector:
    the lap still ends, SLAM within 3 cm of the truth and tracking within 6 cm, every
    passed rod mapped once. (Over DDS, tests/test_reliability_faults.py relays /scan late.)"""
    setup = dataclasses.replace(cl.seeded_setup(cl.load_setup(), 31), scan_relay=relay)
    res = cl.run_closed_loop(setup)
    m = res.metrics
    assert res.status == "finished"
    if relay.drop_every:
        assert res.run.counts["/landmarks"] <= 0.5 * res.run.counts["/scan"] + 1
    assert m["slam_pose"]["max_m"] < 0.03 and m["tracking"]["max_m"] < 0.06
    assert m["landmarks"]["passed_mapped_exactly_once"] is True
    assert m["landmarks"]["spurious"] == 0


def test_bad_scan_relays_name_the_field() -> None:
    with pytest.raises(cl.LoopError, match="drop_every"):
        cl.ScanRelay(drop_every=1)
    with pytest.raises(cl.LoopError, match="delay_s"):
        cl.ScanRelay(delay_s=-0.1)


def test_a_run_cut_short_reports_a_timeout() -> None:
    """A run whose trajectory cannot end in the sim time it is given stops with a
    timeout status that names it, and the metrics say so."""
    res = cl.run_closed_loop(cl.load_setup(), max_sim_s=5.0)
    assert res.status.startswith("timeout")
    assert any("timeout" in t for t in res.metrics["targets_missed"])


def test_the_loop_imports_no_rclpy_and_no_message_package() -> None:
    """A pure module: a fresh interpreter that runs a short loop has loaded no rclpy and
    no ROS message package."""
    code = (
        "import sys\n"
        "from bringup import closed_loop as cl\n"
        "cl.run_closed_loop(cl.load_setup(), max_sim_s=1.0)\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('rclpy', 'sensor_msgs', "
        "'geometry_msgs', 'nav_msgs', 'std_msgs', 'rosgraph_msgs', 'visualization_msgs'))\n"
        "print(','.join(bad))\n")
    src = [str(REPO)] + [str(REPO / p) for p in ("agv_msgs_py", "agv_hw_sim", "agv_slam",
                                                "agv_control")]
    path = os.pathsep.join(p for p in [*src, os.environ.get("PYTHONPATH", "")] if p)
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, env={**os.environ, "PYTHONPATH": path}, cwd=REPO)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.strip() == "", f"the loop pulled in: {res.stdout.strip()}"


# --- the closed-loop accuracy of make demo, in process (the DDS tests check the wiring) ---
FIGURE_EIGHT = {"backstepping_tracker.trajectory": "figure_eight",
                "backstepping_tracker.length_m": 6.0, "backstepping_tracker.width_m": 3.0,
                "backstepping_tracker.origin_x_m": -2.0, "backstepping_tracker.origin_y_m": -3.0,
                "backstepping_tracker.origin_yaw_rad": 0.0}


@pytest.mark.parametrize("seed", [21])
def test_a_figure_eight_with_slam_meets_the_demo_targets(seed: int) -> None:
    """The figure eight in the default hall: every target, 14 rods passed within 8 m
    (bringup/metrics.rods_in_view on its path), each mapped once."""
    res = cl.run_closed_loop(cl.seeded_setup(cl.load_setup(overrides=FIGURE_EIGHT), seed))
    m = res.metrics
    assert res.status == "finished"
    assert m["targets_missed"] == []
    assert m["landmarks"]["passed_within_range"] >= 14
    assert m["landmarks"]["passed_mapped_exactly_once"] is True
    assert m["landmarks"]["duplicates"] == 0 and m["landmarks"]["spurious"] == 0


#: Seeds of the hard-profile runs below (the first four; make sweep runs 50: its pass rates
#: and spreads are docs/results/sweep.md).
HARD_SEEDS = range(4)
#: The calibration after one lap: radii within 0.4 %, separation within 2.5 % of the body
#: (50 seeds of make sweep: at most 0.26 % and 1.6 % off), the radii's σ below 0.2 %.
RADIUS_SCALE_TOL, SEPARATION_SCALE_TOL = 0.004, 0.025


@pytest.fixture(scope="module")
def hard_runs() -> list[cl.LoopResult]:
    base = cl.load_setup(profile="hard")
    return [cl.run_closed_loop(cl.seeded_setup(base, s)) for s in HARD_SEEDS]


def test_the_hard_profile_maps_every_rod_once_and_no_clutter(
        hard_runs: list[cl.LoopResult]) -> None:
    """Table legs, posts and the walking person never enter the map; every rod passed is
    mapped exactly once; the trajectory ends (no false 'lost' stops the AGV)."""
    for res in hard_runs:
        lm = res.metrics["landmarks"]
        assert res.status == "finished", res.metrics["loop"]["slam_health_changes"]
        assert lm["passed_mapped_exactly_once"] is True, (res.metrics["loop"]["seed"], lm)
        assert lm["spurious"] == 0 and lm["on_clutter"] == 0, lm
        assert not any(level >= 2 for _, level, _ in res.metrics["loop"]["slam_health_changes"])


def test_the_hard_profile_tracks_within_its_spread(hard_runs: list[cl.LoopResult]) -> None:
    """With 0.5 % slip, 1° beams and 2 cm noise the error varies by seed (docs/results/
    sweep.md: tracking RMSE median 2.0 cm, p95 5.9 cm over 50 seeds): the median of these
    seeds within the 3 cm target, no run's tracking max above 16 cm (none of 50 was)."""
    track = [r.metrics["tracking"]["rmse_m"] for r in hard_runs]
    slam = [r.metrics["slam_pose"]["rmse_m"] for r in hard_runs]
    assert float(np.median(track)) <= 0.03, track
    assert float(np.median(slam)) <= 0.03, slam
    assert max(r.metrics["tracking"]["max_m"] for r in hard_runs) <= 0.16
    # the filter knows its error: the mean pose NEES over the runs near its 3 dof
    assert 1.0 < float(np.mean([r.metrics["nees"]["mean"] for r in hard_runs])) < 6.0


def test_the_hard_profile_calibrates_the_wheel_geometry(hard_runs: list[cl.LoopResult]) -> None:
    for res in hard_runs:
        cal = res.metrics["odometry_calibration"]
        assert cal["samples"] >= 10, cal
        assert cal["left_radius_true"] == 1.004 and cal["separation_true"] == 1.012
        for name, tol in (("left_radius", RADIUS_SCALE_TOL), ("right_radius", RADIUS_SCALE_TOL),
                          ("separation", SEPARATION_SCALE_TOL)):
            assert abs(cal[f"{name}_error"]) <= tol, (name, cal)
        assert cal["left_radius_sigma"] < 0.002 and cal["right_radius_sigma"] < 0.002


# --- localization on a saved map, in process (the DDS test keeps the relocalized case) ---
@pytest.fixture(scope="module")
def saved_map(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A map of the default hall from one SLAM lap with SLAM in the loop (map = world)."""
    from agv_slam.map_file import save_map

    res = cl.run_closed_loop(cl.seeded_setup(cl.load_setup(), 31))
    assert res.landmark_map is not None and res.landmark_map.landmarks.shape[0] == 16
    return save_map(res.landmark_map, tmp_path_factory.mktemp("map") / "hall.yaml")


@pytest.mark.parametrize("known_start", [True, False])
def test_localization_on_a_saved_map_tracks_the_lap_within_a_centimetre(
        saved_map: Path, known_start: bool) -> None:
    """mode localization: the map is fixed (the published one is the loaded one), the pose
    error stays within 1 cm over the whole lap; from an unknown start the AGV stands until
    the first scans relocalize it (the tracker gets no pose before)."""
    from agv_slam.map_file import load_map

    over = {"ekf_slam.mode": "localization", "ekf_slam.map.file": str(saved_map)}
    if not known_start:  # a start σ wider than the hall: searched for, the truth at nominal
        over.update({"ekf_slam.initial_sigma_xy_m": 1e3, "ekf_slam.initial_sigma_yaw_rad": math.pi})
    res = cl.run_closed_loop(cl.seeded_setup(cl.load_setup(overrides=over), 32,
                                             start_error=known_start))
    m = res.metrics
    assert res.status == "finished"
    assert m["slam_pose"]["max_m"] <= 0.01, m["slam_pose"]
    assert m["targets_missed"] == []
    the_map = load_map(saved_map)
    assert res.landmark_map is not None
    assert np.array_equal(res.landmark_map.landmarks, the_map.landmarks)
    first_pose_s = float(res.run.slam.t[0])
    if known_start:
        assert first_pose_s < 0.05
    else:
        assert 0.0 < first_pose_s <= 5.0  # relocalized from the first scans


@pytest.mark.parametrize("overrides", [{}, {k: v for k, v in FIGURE_EIGHT.items()}],
                         ids=["default_loop", "figure_eight"])
def test_perfect_pose_tracking_within_2cm(overrides: dict[str, object]) -> None:
    """The tracker on /ground_truth: the true pose within 2 cm of the reference after the
    first 5 s, and at rest where the trajectory ends (the DDS wiring of the same case:
    tests/test_tracker_topics.py)."""
    res = cl.run_closed_loop(cl.seeded_setup(cl.load_setup(overrides=overrides,
                                                           pose_source="ground_truth"), 41))
    assert res.status == "finished"
    tr = res.metrics["tracking"]
    assert tr["max_m"] < 0.02, tr
    assert tr["e3_rmse_rad"] < 0.01
    end = res.run.ground_truth.poses[-1]
    ref_end = res.run.reference.poses[-1]
    assert float(np.hypot(*(end[:2] - ref_end[:2]))) < 0.02


# --- paths given at run time (the follow_path action's core), SLAM in the loop ---
#: Two goals on the demo lap in the default hall: at 8 s (AGV at cruise on the lower side) a
#: path up the right end and back along the top, preempted at 22 s by a path down the left
#: side. Both inside the rods' rectangle (±8 m × ±5 m).
GOALS = (cl.GoalEvent(8.0, ((5.5, -2.5), (6.5, 0.0), (5.0, 2.5), (0.0, 3.0), (-4.0, 2.5))),
         cl.GoalEvent(22.0, ((0.0, 3.5), (-4.0, 3.5), (-6.0, 1.0), (-5.5, -2.0)), 0.4))


@pytest.mark.parametrize("seed", [32])
def test_paths_given_at_run_time_meet_the_demo_targets(seed: int) -> None:
    """The demo lap, then two paths given under way as follow_path goals (the second
    preempts the first): the first ends PREEMPTED at 22 s, the second REACHED within 2 cm of
    its last pose; every target of make demo holds over the whole run (tracking against
    whichever reference ran, SLAM in the loop) and no command ever stopped the AGV at a
    switch."""
    setup = dataclasses.replace(cl.seeded_setup(cl.load_setup(), seed), goals=GOALS)
    res = cl.run_closed_loop(setup)
    m = res.metrics
    assert res.status == "finished"
    codes = [(round(t, 2), e.code.name) for t, e in res.goal_ends]
    assert codes[0] == (22.0, "PREEMPTED") and codes[1][1] == "REACHED" and len(codes) == 2
    assert res.goal_ends[1][1].distance_to_goal_m < 0.02
    assert m["targets_missed"] == []
    assert m["landmarks"]["spurious"] == 0
    assert set(res.tracker_statuses) <= {"waiting", "tracking", "finished"}
    gt = res.run.ground_truth
    speed = np.hypot(*np.diff(gt.poses[:, :2], axis=0).T) / np.diff(gt.t)
    switching = (gt.t[1:] > 8.5) & (gt.t[1:] < 23.0)
    assert speed[switching].min() > 0.1  # under way through both switches

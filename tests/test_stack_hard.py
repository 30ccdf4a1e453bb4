"""The whole stack in closed loop on the hard profile: clutter, wrong wheel geometry, slip.

Design notes: ``docs/design.md`` (tests/test_stack_hard.py).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bringup import demo, profiles, report
from bringup import metrics as mt
from bringup import supervisor as sv

pytestmark = [pytest.mark.integration, pytest.mark.slow]

RATE = 1.0  # sim seconds per wall second, as tests/test_stack_closed_loop.py
START_TIMEOUT_S = 60.0
#: Bounds with margin over what the hard demo and this test measured (README; 0.75-2x on a
#: machine at load 13-29): tracking RMSE 2.1-3.0 cm (max 5.4-12.2: load, following-error
#: stops), SLAM RMSE 1.7-2.7 cm (max 3.6-5.0), landmark RMSE 1.4-2.4 cm; wheel radii within
#: 0.04-0.2 % after one lap; the separation only to its σ of 0.75 % (one lap of 0.5 % slip
#: cannot tell more, docs/design.md): measured 0.6-1.3 % off, bound 3 σ.
TRACKING_RMSE_M, TRACKING_MAX_M = 0.045, 0.16
SLAM_RMSE_M, SLAM_MAX_M = 0.04, 0.08
LANDMARK_RMSE_M = 0.035
RADIUS_SCALE_TOL, SEPARATION_SCALE_TOL = 0.004, 0.025


def test_hard_profile_closed_loop_tracks_maps_no_clutter_and_calibrates(
        ros_domain: int, tmp_path: Path) -> None:
    profile = profiles.PROFILES["hard"]
    assert profile.world is not None
    params_file = profiles.write_profile_params(profile, sv.DEFAULT_PARAMS_FILE,
                                                tmp_path / "stack.yaml")
    args = demo.parse_args(["--params-file", str(params_file), "--rate", str(RATE),
                            "--world", str(profile.world), "--output", str(tmp_path),
                            "--domain-id", str(ros_domain),
                            "--start-timeout", str(START_TIMEOUT_S)])
    stack = sv.load_stack(params_file)
    assert stack["agv_sim"]["true_geometry.wheel_separation_scale"] == 1.012
    assert stack["agv_sim"]["laser.resolution_rad"] == pytest.approx(np.radians(1.0))
    assert stack["ekf_slam"]["calibrate_odometry"] is True
    plan = demo.make_plan(args, stack)
    try:
        demo.run_stack(plan, args, params_file)
    finally:
        for log in sorted((tmp_path / "logs").glob("*.log")):
            tail = log.read_text(errors="replace").splitlines()[-6:]
            print(f"----- {log.name} (tail) -----\n" + "\n".join(tail))

    from agv_hw_sim.world import load_world

    world = load_world(profile.world)
    run = report.load_run(plan.bag)
    m = report.compute_metrics(run, np.asarray(world.rod_positions),
                               np.asarray(world.segments),
                               report.SensorSetup.from_params_file(str(params_file)),
                               world=world)
    print("\n[hard] " + report.format_summary(m))

    assert np.linalg.norm(run.reference.poses[-1, :2] - np.asarray(plan.end_pose[:2])) < 2e-3
    tr, sl, lm = m["tracking"], m["slam_pose"], m["landmarks"]
    assert tr["samples"] > 20 * (plan.duration_s - 5.0)
    assert tr["rmse_m"] <= TRACKING_RMSE_M and tr["max_m"] <= TRACKING_MAX_M, tr
    assert sl["rmse_m"] <= SLAM_RMSE_M and sl["max_m"] <= SLAM_MAX_M, sl
    assert lm["rmse_m"] <= LANDMARK_RMSE_M, lm
    # every rod once; nothing else: no table leg, post or walker in the map
    assert lm["passed_mapped_exactly_once"] is True and lm["duplicates"] == 0
    assert lm["spurious"] == 0 and lm["estimated"] == len(world.rod_positions), lm
    on_clutter = mt.clutter_landmarks(run.landmarks, world.posts,
                                      [w.path for w in world.walkers])
    assert on_clutter.size == 0, run.landmarks[on_clutter]
    assert lm["on_clutter"] == 0
    # the calibration, from /slam/status, against the simulated body
    cal = m["odometry_calibration"]
    assert cal["samples"] >= 10, cal
    for name, tol in (("left_radius", RADIUS_SCALE_TOL), ("right_radius", RADIUS_SCALE_TOL),
                      ("separation", SEPARATION_SCALE_TOL)):
        assert abs(cal[f"{name}_error"]) <= tol, (name, cal)
    assert cal["left_radius_true"] == 1.004 and cal["separation_true"] == 1.012
    # the radii are known to 0.1 % (from 2 %) after one lap
    assert cal["left_radius_sigma"] < 0.002 and cal["right_radius_sigma"] < 0.002

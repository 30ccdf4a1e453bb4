# The hard profile: an overlay on bringup/stack.yaml (`python bringup/demo.py --profile hard`,
# `make demo DEMO_ARGS="--profile hard"`). demo.py merges it over the base params file into
# <output>/stack.yaml (bringup/profiles.py) and drives the hard hall
# (agv_hw_sim/worlds/hard_world.yaml: 12 cm table-leg pairs, 10-30 cm posts, a box, a walking
# person). Only what differs from stack.yaml is here.
#
# The simulated robot is not the robot the other nodes are told about: its left wheel is
# 0.4 % larger, its right wheel 0.3 % smaller and its wheel separation 1.2 % wider than
# robot.* says, and its wheels slip (0.5 % per metre rolled, a random walk). ekf_slam
# calibrates the three scale factors online (calibrate_odometry) and publishes them in
# /slam/status; report.py compares them with agv_sim's true_geometry.
agv_sim:
  ros__parameters:
    true_geometry:
      left_wheel_radius_scale: 1.004
      right_wheel_radius_scale: 0.997
      wheel_separation_scale: 1.012
    drive:
      slip_sigma: 0.005              # 0.5 % of each metre rolled (random walk per wheel)
    laser:
      resolution_rad: 0.017453292519943295   # 1 deg -> 181 beams
      range_sigma_m: 0.02
      dropout_probability: 0.01      # no return (+inf)
      nan_probability: 0.01          # invalid beam (NaN)

landmark_detector:
  ros__parameters:
    range_sigma_m: 0.02              # the laser's: weighs the circle fit of the diameter

ekf_slam:
  ros__parameters:
    calibrate_odometry: true
    calibration_initial_sigma: 0.02  # 2 %: the drawing's values are off by up to 1.2 %
    calibration_random_walk_sigma: 1.0e-4
    wheel_noise_var_per_rad: 2.5e-4  # = 0.5 % slip per metre at r = 0.1 m (0.005^2 / 0.1)
    range_sigma_m: 0.025             # rod centres from 2 cm beams at 1 deg
    # At 1 deg a 12 cm leg or a 10 cm post is hit by 1-2 beams beyond ~2 m and can pass as a
    # rod; within ~2.3 m it gets 3+ beams and the detector rejects it (a 15 cm post from
    # 4 m). A 5 cm rod spans more than one beam spacing within 2.86 m, so within 2.6 m it is
    # matched in 90-100 % of the scans (measured; the person hides one now and then). A
    # landmark predicted visible that close in 20 scans or more (landmark_min_visible) and
    # matched in fewer than half of them is clutter mapped from afar: deleted, and its place
    # kept so that it is not mapped again.
    landmark_near_range_m: 2.6
    landmark_min_near_match_ratio: 0.5
    # ... judged no sooner than 1.5 s after the first scan that close: the walking person
    # crosses the line of sight to a rod in ~0.7 s, and one that did so right after the rod
    # was mapped hid it in half of its first 20 near scans (10/21 matched: deleted for good,
    # a run where ekf_slam came up late; a 10 cm post is matched in 19/39 there). Counting
    # 40 scans instead let a table leg seen close for fewer than 40 scans stay (measured).
    landmark_near_min_span_s: 1.5
    # The walking person's legs move at 0.2-1.8 m/s (and linger where the person turns): a
    # new landmark needs sightings within 15 cm spanning 1.5 s (a rod: all the time in view).
    min_tentative_span_s: 1.5
    # Match starvation (lost) over 25 detection sets (1 s at 25 Hz), judged from 20 predicted
    # visible: at 1 deg a rod beyond ~3 m falls between two beams for many scans in a row,
    # so 3 sets (the default) latched lost on correct poses (1 of 12 matched, 2.5 cm off;
    # the AGV stood until the test timed out). Replays of 9 hard-profile bags: the worst
    # share matched over 25 sets was 0.20 (0.08 over 3 sets), and a kidnap simulated on
    # the same sequences (no match after it) latches after 0.84 s median, 0.96 s at most.
    match_window: 25
    match_min_visible: 20

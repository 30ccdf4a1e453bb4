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
/**/agv_sim:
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

/**/landmark_detector:
  ros__parameters:
    range_sigma_m: 0.02              # the laser's: weighs the circle fit of the diameter

/**/ekf_slam:
  ros__parameters:
    noise:
      calibrate_odometry: true
      calibration_initial_sigma: 0.02  # 2 %: the drawing's values are off by up to 1.2 %
      wheel_var_per_rad: 2.5e-4        # = 0.5 % slip per metre at r = 0.1 m (0.005^2 / 0.1)
      range_sigma_m: 0.025             # rod centres from 2 cm beams at 1 deg
    # The 1 deg laser and the hall's clutter (12 cm legs, posts): a rod beyond ~3 m falls
    # between two beams in many scans, and from afar a leg passes for a rod
    # (docs/results/detection_profile.md, make detection-profile; repeated runs differ by
    # up to 0.02: the laps follow the estimate).
    landmarks:
      range_edges_m: [0.2, 2.6, 4.0, 6.0, 7.5]
      detection_probability: [0.975, 0.855, 0.535, 0.409]  # rods, hard hall, 3 laps
      false_probability: [0.0004, 0.0011, 0.0012, 0.0011]  # lone detections
      clutter_probability: [0.236, 0.602, 0.818, 0.934]    # its most rod-like post
      # A new landmark needs sightings spanning 0.5 s: the walking person's legs stand still
      # for less (docs/results/knobs.md: 0.5 s against 0, 1.0 and 1.5 s over 50 seeds).
      tentative_min_span_s: 0.5
    consistency:
      # A rod missed at 1 deg stays likelier missed for 2 s (make detection-profile, miss memory)
      look_interval_s: 2.0

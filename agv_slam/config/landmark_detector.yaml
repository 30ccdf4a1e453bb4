# Shipped defaults of the landmark_detector node (agv_slam.detector.DetectorConfig);
# slam_offline reads the same section. `landmark_detector --help` lists every parameter.
/**/landmark_detector:
  ros__parameters:
    method: cluster              # cluster (default) | spike (the paper's rule)
    rod_diameter_m: 0.05         # paper Sec. 3: 5 cm metal rods
    min_range_m: 0.05
    max_range_m: 8.0             # beams beyond count as no return
    robot:                  # the robot description every node shares (a stack: /** section)
      wheel_radius_m: 0.1           # r, paper Eq. (1)
      wheel_separation_m: 0.5       # 2s
      left_wheel_joint: left_wheel_joint
      right_wheel_joint: right_wheel_joint
      laser_frame: laser            # '' = any frame_id
      laser_mount_x_m: 0.45         # in base_link
      laser_mount_y_m: 0.0
      laser_mount_yaw_rad: 0.0
      frame_prefix: ''              # 'agv1/' -> agv1/odom, agv1/base_link, agv1/laser
      map_frame: map               # never prefixed (shared by the robots of one hall)
    range_sigma_m: 0.01          # laser range noise: weighs the circle fit in the diameters
    diameter_tolerance_m: 0.005  # rods: rod_diameter_m within this of the beams' bounds
    spike_threshold_m: 0.5
    spike_one_side_threshold_m: 0.3
    spike_merge_gap_m: 0.1
    cluster_gap_m: 0.05
    cluster_breakpoint_angle_rad: 0.17453292519943295   # 10 deg
    max_skipped_beams: 1
    cluster_line_tolerance_m: 0.03
    diagnostics:            # /diagnostics (DiagnosticArray): '<node>: <task>' statuses
      period_s: 1.0           # heartbeat [s, wall]; a level change goes out at once
      stale_timeout_s: 1.0    # an input silent this long is ERROR (optional inputs WARN)
      window_s: 5.0           # rate / latency window [s, wall]
      hardware_id: ''         # '' = the namespace ('agv' in the root namespace)

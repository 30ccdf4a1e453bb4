# Shipped defaults of the ekf_slam node (agv_slam.slam_config.SlamConfig): every parameter,
# by section; slam_offline reads the same section. `ekf_slam --help` and docs/parameters.md
# list each with its range. What is not here is a constant of the code (docs/design.md).
/**/ekf_slam:
  ros__parameters:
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
    estimator: ekf                          # ekf (the paper's) | compressed_ekf (large maps; its
                                            # area: the sensor's range + 4.5 m) | smoother
                                            # (GTSAM fixed-lag, pairings revisable over lag_s)
    mode: mapping                           # mapping | localization (map.file fixed, robot only)
    initial_x_m: 0.0                        # Initial x in map [m]
    initial_y_m: 0.0                        # Initial y in map [m]
    initial_yaw_rad: 0.0                    # Initial yaw in map [rad]
    initial_sigma_xy_m: 0.001               # Initial position standard deviation [m]; localization:
                                            # wider than the map's spacing resolves -> searched for
                                            # (relocalization with it as the prior; 1000: anywhere)
    initial_sigma_yaw_rad: 0.001            # Initial yaw standard deviation [rad] (3.14: any)
    noise:                  # motion (paper Eq. 7) and observation (Eq. 8) noise
      wheel_var_per_rad: 0.00025            # [rad^2/rad] wheel-increment variance per rad turned
      range_sigma_m: 0.015                  # [m]
      bearing_sigma_rad: 0.005              # [rad]
      calibrate_odometry: false             # (k_L, k_R, k_s) after the pose, before the landmarks
      calibration_initial_sigma: 0.01       # initial sigma of each scale factor (1 %)
    association:
      gate_chi2: 9.21034037197618           # chi^2(2 dof) 99 % association gate
    landmarks:              # visibility, the detection profile, candidates (agv_slam.landmark_evidence)
      range_edges_m: [0.2, 2.0, 4.0, 6.0, 7.5]      # [m] bins; below the detector's max_range_m
      detection_probability: [1.0, 1.0, 0.997, 0.848]  # Pd per bin (simulator, 3 laps)
      false_probability: [0.0, 0.0, 0.0, 0.0]          # Pf per bin (floored at 1e-3)
      clutter_probability: [0.0, 0.0, 0.0, 0.0]        # Pc per bin (0: no clutter known)
      half_fov_rad: 1.48                    # [rad] of the laser's 180 deg
      tentative_radius_m: 0.15              # [m] a detection this close sights a candidate
      tentative_timeout_s: 2.0              # [s] a candidate not sighted this long is dropped
      tentative_min_span_s: 0.0             # [s] sightings must span this long (0: any)
      tentative_max_speed_m_s: 0.0          # [m/s] sightings drifting faster: moving (0: off)
      min_separation_m: 0.1                 # [m] closer to a landmark: no new one; closer landmarks merge
      max_count: 1000                       # landmarks the state may hold
    map:                    # maps and localization (docs/maps.md)
      file: ''                              # landmark map YAML loaded at start ('' = none)
      save_file: ''                         # saved here on shutdown and by ~/save_map ('': not on
                                            # shutdown; ~/save_map writes map.file)
      recover_when_lost: true               # mapping: relocalize on the own map when lost
    smoother:               # estimator smoother only (agv_slam/smoother.py)
      lag_s: 5.0            # [s] poses younger than this stay revisable; older marginalized
    timing:                 # see agv_slam.slam_pipeline (timing policy)
      detection_latency_s: 0.1              # [s] detections this late are applied at their stamp
      transform_tolerance_s: 0.1            # [s] map -> odom future-dated by this
    consistency:            # /slam/status: when the filter is lost (agv_slam.consistency)
      lost_covariance_trace_m2: 1.0         # [m^2] position covariance trace above -> lost (ERROR)
      look_interval_s: 0.2                  # [s] lost test: sets closer are part of one look
    outputs:
      publish_rate_hz: 2.0                  # Rate of /slam/path and /slam/markers
      publish_tf: true                      # map -> odom, odom -> base_link on /tf (docs/tf.md)
      publish_laser_tf: true                # base_link -> laser on /tf_static (mount params)
    diagnostics:            # /diagnostics (DiagnosticArray): '<node>: <task>' statuses
      period_s: 1.0           # heartbeat [s, wall]; a level change goes out at once
      stale_timeout_s: 1.0    # an input silent this long is ERROR (optional inputs WARN)
      window_s: 5.0           # rate / latency window [s, wall]
      hardware_id: ''         # '' = the namespace ('agv' in the root namespace)

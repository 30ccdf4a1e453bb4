# Shipped defaults of the ekf_slam node (agv_slam.slam_config.SlamConfig); slam_offline reads
# the same section. `ekf_slam --help` lists every parameter with its range.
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
    wheel_noise_var_per_rad: 0.00025        # [rad^2/rad] wheel-increment variance per rad turned
    wheel_noise_floor_rad: 0.0005           # [rad] std floor of every wheel increment
    range_sigma_m: 0.015                    # [m]
    bearing_sigma_rad: 0.005                # [rad]
    joseph_update: false                    # Joseph-form covariance update
    # Online odometry calibration: scale factors of the wheel radii and separation as states
    calibrate_odometry: false               # (k_L, k_R, k_s) after the pose, before the landmarks
    calibration_initial_sigma: 0.01         # initial sigma of each scale factor (1 %)
    calibration_random_walk_sigma: 0.0001   # [1/sqrt(m)] drift per sqrt of the metres rolled
    association_gate_chi2: 9.21034037197618 # chi^2(2 dof) 99 % association gate
    new_landmark_chi2: 30.0                 # chi^2 beyond which a detection is new
    min_landmark_separation_m: 0.1          # closer to a landmark: no new one; landmarks closer: merged
    association_method: jcbb                # jcbb (joint compatibility) | nn (nearest neighbour)
    jcbb_max_pairs: 60                      # more compatible pairs in a scan -> nn (bounded cost)
    jcbb_max_nodes: 2000                    # branch-and-bound budget per scan (best so far beyond)
    jcbb_unique: false                      # true: a pairing the scan does not decide is ambiguous
    batch_update: true                      # one stacked update per scan (false: sequential)
    # Landmarks: predicted visible (field of view, the profile's ranges, not occluded), and
    # their existence from the detection profile (docs/results/detection_profile.md)
    landmarks:
      range_edges_m: [0.2, 2.0, 4.0, 6.0, 7.5]      # [m] bins; below the detector's max_range_m
      detection_probability: [1.0, 1.0, 0.997, 0.848]  # Pd per bin (simulator, 3 laps)
      false_probability: [0.0, 0.0, 0.0, 0.0]          # Pf per bin (floored at 1e-3)
      look_interval_s: 0.2                  # [s] closer looks count as a fraction of one
      max_log_odds: 12.0                    # existence log-odds bound
      confirm_log_odds: 4.6                 # a candidate enters the map (99 %)
      retire_log_odds: -4.6                 # a landmark leaves it (1 %)
    visibility_half_fov_rad: 1.48           # [rad] of the laser's 180 deg
    occlusion_radius_m: 0.05                # [m] a nearer landmark this close to the line of sight hides
    tentative_radius_m: 0.15                # [m] a detection this close sights a candidate
    tentative_timeout_s: 2.0                # [s] a candidate not sighted this long is dropped
    tentative_min_span_s: 0.0               # [s] sightings must span this long (0: any)
    tentative_max_speed_m_s: 0.0            # [m/s] sightings drifting faster: moving (0: off)
    max_landmarks: 1000                     # Landmarks the state may hold
    initial_landmark_capacity: 32           # Preallocated landmark slots
    # Maps and localization (docs/maps.md)
    mode: mapping                           # mapping | localization (map_file fixed, robot only)
    map_file: ''                            # landmark map YAML loaded at start ('' = none)
    save_map_file: ''                       # where ~/save_map writes ('' = map_file)
    save_map_on_shutdown: false             # save the map when the node stops
    initial_pose_known: true                # localization: start at initial_* (false: relocalize)
    localization_landmark_covariance: true  # map landmark covariance in the innovation covariance
    relocalize_after_missed_scans: 50       # scans without a match (2+ visible) -> lost (0: never)
    relocalization_min_matches: 3           # detections a relocalized pose must explain
    relocalization_ambiguity_margin: 1      # best score must beat the next distinct pose by this
    relocalization_confirmations: 5         # scans confirming a found pose before it is taken
    relocalization_prior_sigma_xy_m: 0.0    # [m] prior around initial_x/y_m (0: unknown)
    relocalization_prior_sigma_yaw_rad: 0.0 # [rad] prior around initial_yaw_rad (0: unknown)
    initial_x_m: 0.0                        # Initial x in map
    initial_y_m: 0.0                        # Initial y in map
    initial_yaw_rad: 0.0                    # Initial yaw in map
    initial_sigma_xy_m: 0.001               # Initial position standard deviation
    initial_sigma_yaw_rad: 0.001            # Initial yaw standard deviation
    detection_latency_s: 0.1                # [s] see agv_slam.slam_pipeline (timing policy)
    max_predict_step_s: 0.1                 # A longer joint-state gap is predicted in steps
    max_plausible_wheel_speed_rad_s: 24.0   # faster = encoder reset/jump -> resync
    time_jump_reset_s: 1.0                  # [s] a bigger step back in time resets
    # Consistency monitor -> /slam/status (DiagnosticStatus; the tracker stops on ERROR)
    nis_window: 50                          # updates in the windowed NIS test
    nis_min_updates: 20                     # before the window is judged
    nis_probability: 0.999                  # chi^2(2 n) quantile: above -> inconsistent (ERROR)
    lost_covariance_trace_m2: 1.0           # [m^2] position covariance trace above -> lost (ERROR)
    late_share_warn: 0.2                    # share of late-dropped detections -> WARN (overload)
    match_window: 3                         # detection sets in the match-starvation test
    match_established_min: 10               # matches that make a landmark established
    match_min_visible: 6                    # established landmarks predicted visible to judge
    min_match_share: 0.1                    # fewer matched -> ERROR lost (latched: a kidnap)
    freeze_map_on_error: true               # no new landmarks while ERROR
    path_max_length: 2000                   # Poses kept in /slam/path
    path_min_spacing_m: 0.05                # Distance between stored path poses
    publish_rate_hz: 2.0                    # Rate of /slam/path and /slam/markers
    marker_n_sigma: 2.0                     # Landmark ellipses in /slam/markers
    publish_tf: true                        # map -> odom, odom -> base_link on /tf (docs/tf.md)
    publish_laser_tf: true                  # base_link -> laser on /tf_static (mount params)
    transform_tolerance_s: 0.1              # map -> odom future-dated by this [s]
    diagnostics:            # /diagnostics (DiagnosticArray): '<node>: <task>' statuses
      period_s: 1.0           # heartbeat [s, wall]; a level change goes out at once
      stale_timeout_s: 1.0    # an input silent this long is ERROR (optional inputs WARN)
      window_s: 5.0           # rate / latency window [s, wall]
      hardware_id: ''         # '' = the namespace ('agv' in the root namespace)

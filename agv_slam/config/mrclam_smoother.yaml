# estimator smoother (GTSAM fixed-lag smoother, agv_slam/smoother.py) on the UTIAS MRCLAM
# robots: the values of agv_slam/config/mrclam.yaml (the sensor and Dataset 1's statistics,
# pooled over the five robots; none from barcodes, none from one robot) and the back end.
# `make eval-real EVAL_ARGS="--params-file agv_slam/config/mrclam_smoother.yaml"`.
/**/ekf_slam:
  ros__parameters:
    estimator: smoother
    # Pairings of the last 30 s stay revisable: the heading sigma grows over the 20-47 s gaps
    # without a measurement, so the first wrong pairing after one is contradicted by the
    # sightings of the next tens of seconds (2.8 frames/s: ~85 pose keys in the window).
    smoother:
      lag_s: 30.0
    # Virtual diff-drive that mrclam_to_mcap turns (v, omega) into: any r, 2s reproduce the
    # motion exactly; 2s = 1 m makes the per-wheel random walk below give the heading and
    # distance drift measured on the data (see the design notes), not the robot's 0.26 m.
    robot:
      wheel_radius_m: 0.035
      wheel_separation_m: 1.0
      laser_frame: camera                   # /landmarks frame_id written by mrclam_to_mcap
      laser_mount_x_m: 0.0                  # the camera is at the robot centre
      laser_mount_y_m: 0.0
      laser_mount_yaw_rad: 0.0
    # c [rad^2/rad]: c*r/(2s) = 0.0115 rad^2 of heading per radian turned, 2*c*r/(2s)^2 =
    # 0.023 rad^2 per metre, c*r/2 = 0.0058 m^2 per metre along: covers the (v, omega)
    # drift (0.045 rad median in 5 s, 0.11 rad in 20 s; 3 cm in 5 s). Over 30 s windows the
    # pose NEES of this model is 3.3 on average (chi^2(3): 3), heading NEES 1.09 (1).
    noise:
      wheel_var_per_rad: 0.329
      range_sigma_m: 0.12                     # inliers: 0.07 m at 1-2 m ... 0.19 m beyond 4 m
      bearing_sigma_rad: 0.03                 # inliers 0.015-0.02 rad; + up to 0.04 s stamp error
    # 99.9 % gate (chi^2 2 dof): after the 20-47 s gaps without any measurement the heading
    # error reaches 2.4 sigma of the odometry model (30 s heading NEES p95 4.4 vs 3.84).
    association:
      gate_chi2: 13.8
    # Visibility as the camera sees: |bearing| <= 0.58 rad in all 33947 measurements (a
    # landmark in 0.55-0.6 rad is seen in 14 % of frames, below 0.5 rad in ~50 %); ranges
    # 0.87 m and up, a landmark nearer than 1 m seen in 7 % of frames, 4-5 m in 36 %.
    landmarks:
      range_edges_m: [1.0, 2.0, 3.0, 4.5]
      detection_probability: [0.637, 0.579, 0.503]  # Dataset 1, 5 robots, Vicon truth
      false_probability: [0.0, 0.0, 0.0009]  # lone detections (not the other robots)
      half_fov_rad: 0.5
      # A landmark needs 5 sightings within 0.3 m (2.5 sigma_range) spanning 6 s whose
      # least-squares line moves slower than 0.03 m/s: the other robots drive at 0.067 m/s
      # (median of |v|), 0.4 m in 6 s; a static landmark's fitted speed has sigma ~0.02 m/s
      # there. Gaps of 5 s between sightings of a landmark are common (2.8 frames/s, each
      # sees a landmark in view with p ~ 0.5). Real landmarks are >= 0.3 m apart, so no new one
      # within 0.25 m of another.
      tentative_radius_m: 0.3
      tentative_timeout_s: 5.0
      tentative_min_span_s: 6.0
      tentative_max_speed_m_s: 0.03
      min_separation_m: 0.25
    consistency:
      # The smoother's pose covariance is the absolute one: it does not gain the heading
      # information an EKF's linearization invents (robot 5: sigma_theta 0.37 rad before and
      # after re-observing its first 3 landmarks; the EKF's fell to 0.03). The map inherits
      # the 0.3-0.4 rad heading sigma of the first 44-60 s without a landmark; at the lab's
      # ~6 m from the start that is ~2.2 m per axis (trace ~10 m^2). The EKF's 1 m^2 declared
      # a consistent estimate lost and froze its map (robot 5 from 110 s on).
      lost_covariance_trace_m2: 25.0
      # A landmark the camera missed stays likelier missed for 20 s (make detection-profile)
      look_interval_s: 20.0

# backstepping_tracker — shipped defaults (every parameter; `backstepping_tracker --help` lists them).
#
# Control law (paper Eq. 6):  V = V_r cos e3 + k1 e1,   w = w_r + k2 V_r e2 + k3 sin e3
# Tuning from the linearized error dynamics at cruise speed V_r:
#   omega_n = V_r * sqrt(k2)          zeta = k3 / (2 * V_r * sqrt(k2))          k1 ~ 2 zeta omega_n
# Defaults at V_r = 0.5 m/s: omega_n = 1.5 rad/s, zeta = 0.8, k1 = 2.0.
# Raise k2 for a stiffer lateral response (more wheel saturation at large initial errors), keep
# zeta in 0.7..1 by scaling k3 with V_r sqrt(k2). Gains and limits may be changed at run time;
# negative or non-finite values are rejected with the reason, k2 must be > 0 (Eq. 4).
#
# Time: node clock (set use_sim_time: true with /clock from agv_sim or a bag). Trajectory time
# starts at the first valid pose (+ start_delay_s) and PAUSES while the pose is stale
# (> pose_timeout_s), non-finite or lost (covariance trace > max_pose_covariance_trace), and on a
# latched safety stop (following error, pose jump, estimator error): the AGV gets zero at once
# and re-joins the reference from rest, at the nearest point ahead, once the pose is trustworthy.
# After the trajectory: brake to zero within the acceleration limits, then publish zero.
#
# When commands are computed (docs/timing.md): one command per new pose, in the pose callback
# (ekf_slam publishes one pose per stamp, the scan-corrected one at scan stamps: pose ->
# /cmd_vel about 1 ms, scan -> /cmd_vel a few ms). The period is irregular (the core integrates,
# limits acceleration and times the feedforward with the actual interval). A watchdog at rate_hz
# computes one when no pose arrived since its last tick: when poses stop /cmd_vel goes on at
# rate_hz and a stale pose brakes within pose_timeout_s + one period.
# Reversing references (V_r < 0) are handled by the law (Lyapunov argument is sign-free); the
# trajectory library generates forward motion only.
/**/backstepping_tracker:
  ros__parameters:
    pose_topic: slam/odom           # nav_msgs/Odometry (relative: in the node's namespace); ground_truth for a perfect-pose run
    estimator_status_topic: slam/status  # DiagnosticStatus of the pose source ('' = none)
    rate_hz: 50.0                   # watchdog: the /cmd_vel rate when no pose comes [Hz]
    cmd_vel_stamped: false          # TwistStamped instead of Twist
    start_delay_s: 0.0              # [s] after the first valid pose
    pose_timeout_s: 0.25            # [s] older pose -> zero, trajectory time paused
    max_pose_covariance_trace: 1.0  # [m^2 + rad^2] above -> lost -> zero
    latency_compensation: true      # propagate the pose to the command time with its own twist
    feedforward_lead_s: 0.05        # [s] (V_r, w_r) lead = drive's motor time constant (0: ideal)

    # Safety that does not trust the estimator (latched stops, docs/safety.md); 0 disables one.
    max_following_error_m: 0.15     # |(e1, e2)| limit (may not grow > half of it during a re-join)
    max_heading_error_rad: 0.6      # |e3| limit, same rule
    max_pose_jump_m: 0.1            # pose vs the previous one moved along its own twist
    max_pose_jump_rad: 0.2
    resume_delay_s: 0.5             # trustworthy pose this long, AGV at rest, before a re-join
    rest_speed_m_s: 0.02            # at rest: |V| and |w| of the pose twist below these
    rest_angular_speed_rad_s: 0.05
    max_rejoin_offset_m: 0.5        # re-join (and start) only this close to the trajectory
    # Overload: poses later than latency_budget_s scale the closed loop (reference speed, k1, k3)
    # by budget / latency (largest latency over latency_window_s); 0 disables.
    latency_budget_s: 0.15
    latency_window_s: 2.0

    k1: 2.0                         # [1/s]
    k2: 9.0                         # [1/m^2]
    k3: 2.4                         # [1/s]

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
    max_wheel_speed_rad_s: 12.0     # V and w scaled together (curvature kept) above this
    max_linear_accel_m_s2: 1.0      # command acceleration limits
    max_angular_accel_rad_s2: 8.0   # r * max wheel accel / s (agv_msgs_py.robot)

    # Trajectory: line | circle | figure_eight | rounded_rectangle | waypoints (read-only).
    # Default: the demo loop, 12 m x 6 m centred at (0, 0), corner radius 1.5 m, counter-clockwise
    # from (0, -3) heading +x, 0.5 m/s cruise with raised-cosine ramps from and to rest.
    trajectory: rounded_rectangle
    cruise_speed_m_s: 0.5
    ramp_accel_m_s2: 0.25           # peak acceleration of the start/stop ramps
    laps: 1                         # closed shapes only
    clockwise: false
    origin_x_m: 0.0                 # pose of the shape's frame in the map
    origin_y_m: 0.0
    origin_yaw_rad: 0.0
    length_m: 12.0                  # line length; rectangle / figure-eight x extent
    width_m: 6.0                    # rectangle / figure-eight y extent
    corner_radius_m: 1.5            # rounded_rectangle
    radius_m: 3.0                   # circle (starts at (0, -R) heading +x)
    # waypoints: flat [x0, y0, x1, y1, ...] or a file (CSV "x, y" lines, or YAML
    # "waypoints: [[x, y], ...]"); C2 spline, timed within cruise speed, ramp_accel_m_s2 and
    # max_lateral_accel_m_s2, from rest to rest.
    # waypoints: [0.0, 0.0, 4.0, 0.0, 6.0, 2.0]   (default: none; rcl cannot parse an empty list)
    waypoints_file: ''
    waypoints_closed: false
    max_lateral_accel_m_s2: 0.3
    path_step_m: 0.05               # /reference_path spacing and waypoint timing grid [m]
    diagnostics:            # /diagnostics (DiagnosticArray): '<node>: <task>' statuses
      period_s: 1.0           # heartbeat [s, wall]; a level change goes out at once
      stale_timeout_s: 1.0    # an input silent this long is ERROR (optional inputs WARN)
      window_s: 5.0           # rate / latency window [s, wall]
      hardware_id: ''         # '' = the namespace ('agv' in the root namespace)

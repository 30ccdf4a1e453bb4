# The whole stack's parameters: one ROS params YAML, a section per node (the node names the
# supervisor gives: `-r __node:=<section>`). Shipped as the default of `make demo` and of
# bringup/supervisor.py; pass another with `--params-file`. Every parameter left out keeps the
# node's own default (`ros2 run <pkg> <exe> --help`, <pkg>/config/<node>.yaml).
#
# One robot: the robot description (robot.*: wheel radius, wheel separation, joint names, laser
# frame and mount; agv_msgs_py.robot_description) is set once, in the /** section, which rcl
# applies to every node; agv_sim, landmark_detector, ekf_slam and backstepping_tracker read it,
# the others ignore it. Set no robot.* in a node's own section. The initial pose of the sim and
# of the EKF is the trajectory's start, (0, -3, 0) for the demo loop; demo.py sets both from the
# trajectory so a --trajectory override stays consistent. The simulator is the time source
# (/clock at real_time_factor x wall time, set by `demo.py --rate`); every other node runs on
# sim time.
/**:
  ros__parameters:
    robot:
      wheel_radius_m: 0.1            # r, paper Eq. (1)
      wheel_separation_m: 0.5        # 2s
      left_wheel_joint: left_wheel_joint
      right_wheel_joint: right_wheel_joint
      laser_frame: laser             # frame_id of /scan and /landmarks
      laser_mount_x_m: 0.45          # LMS at the front of the 1.0 m AGV, in base_link
      laser_mount_y_m: 0.0
      laser_mount_yaw_rad: 0.0
      frame_prefix: ''               # 'agv1/' -> agv1/odom, agv1/base_link, agv1/laser (supervisor --namespace)
      map_frame: map                 # shared by the robots of one hall; never prefixed

/**/record:
  ros__parameters:
    use_sim_time: true
    output: out/demo/demo.mcap       # demo.py sets <output>/demo.mcap
    topics: []                       # every topic discovered ...
    exclude_topics: ["/rosout", "/parameter_events"]   # ... but these
    compression: zstd
    flush_period_s: 5.0

/**/agv_sim:
  ros__parameters:
    use_sim_time: false              # it publishes /clock itself
    publish_clock: true
    real_time_factor: 1.5            # demo.py --rate (60 s wall for the 70 s loop)
    physics_rate_hz: 200.0
    joint_states_rate_hz: 50.0
    cmd_timeout_s: 0.5               # [s] after a command's stamp (TwistStamped) -> brake
    use_twist_stamped: true          # as diff_drive_controller in Jazzy: stale commands time out
    world_file: ''                   # '' = built-in hall (agv_hw_sim/worlds/default_world.yaml)
    initial_x_m: 0.0                 # = trajectory start
    initial_y_m: -3.0
    initial_yaw_rad: 0.0
    seed: 0
    laser:                           # sub-configurations are prefixed parameters: laser.*
      fov_rad: 3.141592653589793     # 180 deg
      resolution_rad: 0.008726646259971648   # 0.5 deg -> 361 beams
      rate_hz: 25.0
      range_sigma_m: 0.01

/**/robot_state:                     # the URDF of robot.* on /robot_description, wheels on /tf
  ros__parameters:
    use_sim_time: true

/**/live_view:                       # make demo's Foxglove WebSocket server (demo.py --live-view-port)
  ros__parameters:
    use_sim_time: true               # log times on the sim clock, as the messages' stamps
    host: 127.0.0.1                  # loopback: a control surface of a moving machine
    allow_client_publish: false

/**/landmark_detector:
  ros__parameters:
    use_sim_time: true
    method: cluster                  # cluster | spike (the paper's rule)
    rod_diameter_m: 0.05             # paper Sec. 3
    max_range_m: 8.0

/**/ekf_slam:
  ros__parameters:
    use_sim_time: true
    initial_x_m: 0.0                 # = trajectory start
    initial_y_m: -3.0
    initial_yaw_rad: 0.0

/**/backstepping_tracker:
  ros__parameters:
    use_sim_time: true
    pose_topic: slam/odom            # demo.py --pose-source ground_truth -> ground_truth (relative: in the namespace)
    cmd_vel_stamped: true            # TwistStamped, stamped with the command time
    rate_hz: 50.0
    pose_timeout_s: 0.5              # [s] sim time; 0.33 s of wall time at 1.5x
    k1: 2.0
    k2: 9.0
    k3: 2.4
    trajectory: rounded_rectangle    # demo loop: 12 m x 6 m, corner radius 1.5 m, from (0, -3)
    cruise_speed_m_s: 0.5
    ramp_accel_m_s2: 0.25
    laps: 1
    length_m: 12.0
    width_m: 6.0
    corner_radius_m: 1.5

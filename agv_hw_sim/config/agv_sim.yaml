# Shipped defaults of the `agv_sim` node (agv_hw_sim.sim_node); equal to the defaults of
# agv_hw_sim.sim_core.SimConfig and its sub-configurations (checked by test_sim_core.py).
# Use: ros2 run agv_hw_sim agv_sim --ros-args --params-file <this file>
# Sub-configurations are ROS parameters with a prefix: robot.*, true_geometry.*, drive.*,
# encoder.*, laser.*.
# robot.* is the robot description every node shares (agv_msgs_py.robot_description); a stack
# sets it once in its params file's /** section (bringup/stack.yaml).
/**/agv_sim:
  ros__parameters:
    # timing: the sim publishes /clock and is the time source (it never uses sim time)
    physics_rate_hz: 200.0        # physics step in sim time [Hz]
    joint_states_rate_hz: 50.0    # /joint_states and /ground_truth [Hz]
    real_time_factor: 1.0         # sim seconds per wall second
    publish_clock: true           # false: stamps follow the system clock
    cmd_timeout_s: 0.5            # brake to zero without /cmd_vel for this long [s]
    use_twist_stamped: false      # true: /cmd_vel is geometry_msgs/TwistStamped
    # start of the demo loop (rounded rectangle, counter-clockwise from (0, -3))
    initial_x_m: 0.0
    initial_y_m: -3.0
    initial_yaw_rad: 0.0
    seed: 0                       # noise generators (LMS, encoder slip, wheel slip)
    world_file: ""                # "" = built-in hall, agv_hw_sim/worlds/default_world.yaml
    robot:                  # the robot description every node shares (a stack: /** section)
      wheel_radius_m: 0.1           # r, paper Eq. (1)
      wheel_separation_m: 0.5       # 2s
      left_wheel_joint: left_wheel_joint
      right_wheel_joint: right_wheel_joint
      laser_frame: laser            # frame_id of /scan
      laser_mount_x_m: 0.45         # in base_link
      laser_mount_y_m: 0.0
      laser_mount_yaw_rad: 0.0
      frame_prefix: ''              # 'agv1/' -> agv1/odom, agv1/base_link, agv1/laser
      map_frame: map               # never prefixed (shared by the robots of one hall)
    true_geometry:          # the simulated body vs robot.* (what the other nodes are told)
      left_wheel_radius_scale: 1.0  # true left radius / robot.wheel_radius_m
      right_wheel_radius_scale: 1.0
      wheel_separation_scale: 1.0   # true separation / robot.wheel_separation_m
    drive:
      max_wheel_speed_rad_s: 12.0 # 1.2 m/s at the rim
      max_wheel_accel_rad_s2: 20.0
      motor_time_constant_s: 0.05 # first-order lag
      slip_sigma: 0.0             # wheel slip: relative sigma of the rolled distance per 1 m
    encoder:
      ticks_per_rev: 4096
      slip_sigma: 0.0             # relative slip per physics step
    laser:
      fov_rad: 3.141592653589793  # 180 deg ahead
      resolution_rad: 0.008726646259971648  # 0.5 deg -> 361 beams
      min_range_m: 0.05
      max_range_m: 20.0
      range_sigma_m: 0.01         # Gaussian range noise
      dropout_probability: 0.0
      nan_probability: 0.0        # beams reported NaN (invalid)
      rate_hz: 25.0
    diagnostics:            # /diagnostics (DiagnosticArray): '<node>: <task>' statuses
      period_s: 1.0           # heartbeat [s, wall]; a level change goes out at once
      stale_timeout_s: 1.0    # an input silent this long is ERROR (optional inputs WARN)
      window_s: 5.0           # rate / latency window [s, wall]
      hardware_id: ''         # '' = the namespace ('agv' in the root namespace)

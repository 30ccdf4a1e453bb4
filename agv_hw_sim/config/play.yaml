# Defaults of the `play` node (agv_hw_sim/play_node.py); `input` must be given.
/**/play:
  ros__parameters:
    input: ""                  # the MCAP file to play (required)
    rate: 1.0
    loop: false
    topics: []                 # empty = every topic in the bag
    publish_clock: true        # /clock from the bag's log times (other nodes: use_sim_time)
    clock_rate_hz: 100.0
    start_delay_s: 1.0         # discovery time before the first message
    playback_duration_s: 0.0   # bag time to play, 0 = all (ros2 bag play --playback-duration)
    wait_for_subscribers: false

# Defaults of the `record` node (agv_hw_sim/record_node.py); every key is documented by
# `ros2 run agv_hw_sim record --help`.
/**/record:
  ros__parameters:
    output: ""                 # '' = ./recording_<date>_<time>.mcap; a directory gets that name
    topics: []                 # empty = every discovered topic
    exclude_topics: ["/rosout", "/parameter_events"]
    chunk_size_bytes: 1048576  # 1 MiB uncompressed, as rosbag2's MCAP plugin
    compression: zstd          # zstd | lz4 | none
    flush_period_s: 5.0        # finish a chunk at least every 5 s: a SIGKILL loses <= 5 s
    discovery_period_s: 0.5

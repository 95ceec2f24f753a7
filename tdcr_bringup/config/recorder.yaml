# Recorder node parameters (tdcr_bringup recorder). One bag per run of the node.
# "/**/<name>" matches the node in any namespace (the graphs run it in /tdcr).
/**/recorder:
  ros__parameters:
    # The bag is created as <output_dir>/<bag_name>; an empty bag_name gives tdcr_<date>_<time>.
    output_dir: bags
    bag_name: ""
    # mcap (default, as ros2 bag record) or sqlite3.
    storage: mcap
    # zstd compression (mcap: compressed chunks, which rosbag2's mcap plugin reads).
    compress: true
    # The episode's tags (YAML text or the path of a YAML file), stored in the bag metadata, e.g.
    # "{trajectory: O, speed: 1.0, controller: jacobian_hybrid, day: 0, payload: 0.0, noise: {kind: none}}"
    tags: ""
    # Topics, relative to the node's namespace (/tdcr); the last two are recorded when present.
    topics: [motor_state, tip_pose, motor_command, reference, controller_status, driver_status]
    # [bytes] that must stay free on the output's file system: below it the recorder does not
    # start, and a running recording stops with its bag closed (0: no check).
    min_free_space: 67108864

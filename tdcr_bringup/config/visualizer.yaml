# Visualizer node parameters (tdcr_bringup visualizer): markers and paths for rviz2 / Foxglove.
# "/**/<name>" matches the node in any namespace (the graphs run it in /tdcr).
/**/visualizer:
  ros__parameters:
    rate: 5.0                 # [Hz] of every visualization topic (it shares the robot PC with the loop)
    trace_points: 500         # tip and reference traces keep this many points (10 s of ticks)
    backbone_timeout: 0.5     # [s] without a driver `backbone` message the PCC shape from motor_state is drawn

# Jacobian baseline controller parameters (SI units). Write floats as floats (0.0, not 0).
# Gains tuned on the simulated robot: docs/baselines.md.
# "/**/<name>" matches the node in any namespace (the graphs run it in /tdcr).
/**/jacobian_controller:
  ros__parameters:
    mode: hybrid               # feedback, feedforward, hybrid, or pd (the data-collection law)
    k_p: 4.0                   # [1/s] feedback gain on the pose error
    k_ff: 1.0                  # [-] feedforward gain on the reference velocity
    k_d: 0.0                   # [-] derivative gain on the error rate (pd only)
    rotation_weight: 0.057     # [m/rad] weight of rotation against position (0.057: 1 deg ~ 1 mm; 0: position only)
    damping: 1.0               # [-] damped least-squares inverse of the PCC Jacobian
    constraint_mode: rescale   # rescale (keeps both invariants exactly) or clip (the paper's literal clip)
    geometry_file: ""          # YAML with a `geometry` section for the PCC model; empty: tdcr_core's robot_geometry.yaml

    # Safety (tdcr_controller.controller_loop): any of these gives zero velocity and a reason
    # on controller_status.
    pose_timeout: 0.05         # [s] a tick's tip_pose must arrive this soon (> the bridge's decision_timeout)
    input_timeout: 0.1         # [s] motor_state older than this: hold
    reference_timeout: 0.1     # [s] reference window older than this (by stamp): hold
    check_period: 0.02         # [s] how often the timeouts are checked (one control period DT)
    workspace:                 # the tip must stay inside, else fault until re-enabled
      shape: cylinder          # cylinder or box
      center: [0.0, 0.0]       # [m] cylinder axis (x, y) in tdcr_base
      radius: 0.25             # [m]
      z_min: 0.3               # [m]
      z_max: 0.9               # [m]
      box_min: [-0.25, -0.25, 0.3]   # [m] used when shape is box
      box_max: [0.25, 0.25, 0.9]

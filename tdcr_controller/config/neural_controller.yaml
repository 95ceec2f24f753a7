# Neural controller node parameters (SI units). Write floats as floats (0.0, not 0).
# "/**/<name>" matches the node in any namespace (the graphs run it in /tdcr).
/**/neural_controller:
  ros__parameters:
    # Exported model directory (tdcr_training.export): dynamics.pt, policy.pt, metadata.json.
    # Empty: the node refuses to start. The demo and launch files set it.
    model_dir: ""
    constraint_mode: rescale   # rescale (keeps both invariants exactly) or clip (the paper's literal clip)
    threads: 1                 # torch CPU threads for the per-tick forward passes
    # The model watch: the tip mismatch_limit [m] from the dynamics model's one-step prediction
    # on mismatch_ticks ticks in a row faults the loop (a payload, a robot unlike the data's).
    mismatch_limit: 0.003
    mismatch_ticks: 3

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

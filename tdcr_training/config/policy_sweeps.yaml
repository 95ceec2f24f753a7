# Sweeps of the cpu policy preset (tdcr_training.policy_sweep, docs/neural_policy.md): each row is
# train_policy through a dynamics model (--model) with the preset plus the sweep's `set`, the row's
# `set` (train_policy's key=value overrides) and train.seed=seed, then measured on the simulated
# robot. The sweeps up to `batch` ran through the payload-free model
# (tdcr_bringup/models/cpu_payload_free) on the payload-free campaign; payload_data through the
# shipped model on the campaign with payloads; payload_free_control through a model trained as
# the shipped one on the payload-free campaign (docs/neural_policy.md).
delay:
  column: "`actuation.max_delay`"   # the longest command delay drawn in training [ticks]
  set: [loss.rotation_tolerance=2.6179939e-3]  # the preset's rotation tolerance when it ran: 0.15 deg
  rows:
    - {label: "1 (the preset)", seed: 0, set: []}
    - {label: "2", seed: 0, set: [actuation.max_delay=2]}
    - {label: "3", seed: 0, set: [actuation.max_delay=3]}
    - {label: "4", seed: 0, set: [actuation.max_delay=4]}
    - {label: "5", seed: 0, set: [actuation.max_delay=5]}
    - {label: "5", seed: 1, set: [actuation.max_delay=5]}
    - {label: "5", seed: 2, set: [actuation.max_delay=5]}
    - {label: "5, held share 0.2", seed: 0,
       set: [actuation.max_delay=5, "train.reference_mix={recorded: 0.3, measured: 0.3, library: 0.2, held: 0.2}"]}
    - {label: "8", seed: 0, set: [actuation.max_delay=8]}
    - {label: "12", seed: 0, set: [actuation.max_delay=12]}
    - {label: "5, 72 epochs", seed: 0, set: [actuation.max_delay=5, train.epochs=72]}
    - {label: "5, 72 epochs", seed: 1, set: [actuation.max_delay=5, train.epochs=72]}
    - {label: "5, N_r 250", seed: 0, set: [actuation.max_delay=5, train.n_rollout=250]}
    - {label: "5, N_r 250", seed: 1, set: [actuation.max_delay=5, train.n_rollout=250]}
rotation_tolerance:
  column: rotation tolerance        # loss.rotation_tolerance [rad per axis]
  set: [loss.rotation_tolerance=2.6179939e-3]  # the preset's rotation tolerance when it ran: 0.15 deg
  rows:
    - {label: "0.2 deg (3.4906585e-3)", seed: 0, set: [loss.rotation_tolerance=3.4906585e-3]}
    - {label: "0.2 deg", seed: 1, set: [loss.rotation_tolerance=3.4906585e-3]}
    - {label: "0.17 deg (2.9670597e-3)", seed: 0, set: [loss.rotation_tolerance=2.9670597e-3]}
    - {label: "0.15 deg (the preset)", seed: 0, set: []}
    - {label: "0.15 deg", seed: 1, set: []}
    - {label: "0.15 deg", seed: 2, set: []}
    - {label: "0.14 deg (2.4682682e-3, twice the weight of 0.2 deg)", seed: 0, set: [loss.rotation_tolerance=2.4682682e-3]}
    - {label: "0.1 deg (1.7453293e-3)", seed: 0, set: [loss.rotation_tolerance=1.7453293e-3]}
command_change_tolerance:
  column: command-change tolerance  # loss.command_change_tolerance [m/s per motor and tick]
  set: [loss.rotation_tolerance=2.6179939e-3]  # the preset's rotation tolerance when it ran: 0.15 deg
  rows:
    - {label: "u_max / 250 (the preset)", seed: 0, set: []}
    - {label: "u_max / 125", seed: 0, set: [loss.command_change_tolerance=1.00530964914873e-04]}
    - {label: "u_max / 25", seed: 0, set: [loss.command_change_tolerance=5.0265482e-04]}
rollout:
  column: "N_r (`train.n_rollout`)"  # closed-loop steps through the dynamics model per training window
  set: [loss.rotation_tolerance=2.6179939e-3]  # the preset's rotation tolerance when it ran: 0.15 deg
  rows:
    - {label: "100 (the preset)", seed: 0, set: []}
    - {label: "100", seed: 1, set: []}
    - {label: "250 (the paper's)", seed: 0, set: [train.n_rollout=250]}
    - {label: "250", seed: 1, set: [train.n_rollout=250]}
robustness:
  column: robustness term  # sensing noise (`sensing`), the terms on the position error's derivatives (`loss.position_*_tolerance`)
  set: [loss.rotation_tolerance=2.6179939e-3]  # the preset's rotation tolerance when it ran: 0.15 deg
  rows:
    - {label: "none (the preset)", seed: 0, set: []}
    - {label: "sensing 0.2 mm / 0.2 deg", seed: 0,
       set: [sensing.tip_position_noise=2.0e-4, sensing.tip_rotation_noise=3.4906585e-3]}
    - {label: "rate tolerance 1.26 mm/s (2 pi x 1 Hz x tol_p)", seed: 0, set: [loss.position_rate_tolerance=1.2566371e-3]}
    - {label: "both", seed: 0,
       set: [sensing.tip_position_noise=2.0e-4, sensing.tip_rotation_noise=3.4906585e-3,
             loss.position_rate_tolerance=1.2566371e-3]}
    - {label: "both", seed: 1,
       set: [sensing.tip_position_noise=2.0e-4, sensing.tip_rotation_noise=3.4906585e-3,
             loss.position_rate_tolerance=1.2566371e-3]}
    - {label: "both, rate tolerance 0.63 mm/s (0.5 Hz)", seed: 0,
       set: [sensing.tip_position_noise=2.0e-4, sensing.tip_rotation_noise=3.4906585e-3,
             loss.position_rate_tolerance=6.2831853e-4]}
    - {label: "both, rate tolerance 2.51 mm/s (2 Hz)", seed: 0,
       set: [sensing.tip_position_noise=2.0e-4, sensing.tip_rotation_noise=3.4906585e-3,
             loss.position_rate_tolerance=2.5132741e-3]}
    - {label: "both, delay draws up to 3 ticks", seed: 0,
       set: [sensing.tip_position_noise=2.0e-4, sensing.tip_rotation_noise=3.4906585e-3,
             loss.position_rate_tolerance=1.2566371e-3, actuation.max_delay=3]}
    - {label: "sensing, acceleration tolerance 7.90 mm/s^2 ((2 pi x 1 Hz)^2 x tol_p)", seed: 0,
       set: [sensing.tip_position_noise=2.0e-4, sensing.tip_rotation_noise=3.4906585e-3,
             loss.position_acceleration_tolerance=7.8956835e-3]}
    - {label: "sensing, acceleration tolerance 7.90 mm/s^2", seed: 1,
       set: [sensing.tip_position_noise=2.0e-4, sensing.tip_rotation_noise=3.4906585e-3,
             loss.position_acceleration_tolerance=7.8956835e-3]}
    - {label: "none (the preset)", seed: 1, set: []}
    - {label: "sensing 0.2 mm / 0.2 deg", seed: 1,
       set: [sensing.tip_position_noise=2.0e-4, sensing.tip_rotation_noise=3.4906585e-3]}
    - {label: "rate tolerance 1.26 mm/s (2 pi x 1 Hz x tol_p)", seed: 1, set: [loss.position_rate_tolerance=1.2566371e-3]}
    - {label: "both, rate tolerance 2.51 mm/s (2 Hz)", seed: 1,
       set: [sensing.tip_position_noise=2.0e-4, sensing.tip_rotation_noise=3.4906585e-3,
             loss.position_rate_tolerance=2.5132741e-3]}
batch:
  column: "`train.batch_size`"   # training samples per update, at the preset's 900 updates
  set: [loss.rotation_tolerance=2.6179939e-3]  # the preset's rotation tolerance when it ran: 0.15 deg
  rows:
    - {label: "32 (the preset)", seed: 0, set: []}
    - {label: "32 (the preset)", seed: 1, set: []}
    - {label: "32 (the preset)", seed: 2, set: []}
    - {label: "128", seed: 0, set: [train.batch_size=128]}
    - {label: "128", seed: 1, set: [train.batch_size=128]}
    - {label: "128", seed: 2, set: [train.batch_size=128]}
payload_data:
  column: policy   # through the dynamics model trained on the campaign with payloads
  rows:
    - {label: "the preset", seed: 0, set: []}
    - {label: "the preset", seed: 1, set: []}
    - {label: "rotation tolerance 0.15 deg (2.6179939e-3)", seed: 0, set: [loss.rotation_tolerance=2.6179939e-3]}
    - {label: "rotation tolerance 0.15 deg", seed: 1, set: [loss.rotation_tolerance=2.6179939e-3]}
    - {label: "rotation tolerance 0.15 deg", seed: 2, set: [loss.rotation_tolerance=2.6179939e-3]}
    - {label: "rate tolerance 1.26 mm/s (1 Hz), 0.15 deg", seed: 0,
       set: [loss.rotation_tolerance=2.6179939e-3, loss.position_rate_tolerance=1.2566371e-3]}
payload_free_control:
  column: policy   # through a dynamics model trained as the shipped one on the campaign without payloads
  rows:
    - {label: "the preset", seed: 0, set: []}
    - {label: "the preset", seed: 1, set: []}

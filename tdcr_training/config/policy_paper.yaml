# Neural control policy training, the paper's settings (GPU scale), SI units.
# The policy is trained by backpropagation through the frozen dynamics model of --model.
policy:
  hidden: 1024             # encoder and GRU width
  hidden_input: last       # dynamics hidden state the policy sees: last (top layer) or all (flattened)
  max_delta_fraction: 0.25 # |a_t - a_{t-1}| <= this * u_max per motor and tick
loss:                      # each term is (error / tolerance)^2: weight 1 / tolerance^2 (docs/neural_policy.md)
  discount: 0.98           # lambda
  position_tolerance: 2.0e-4         # m per axis: the simulated mocap's position noise (plant.yaml mocap)
  rotation_tolerance: 2.4682682e-3   # rad per axis: 0.141 deg, its rotation noise / sqrt(2) (docs/neural_policy.md)
  command_change_tolerance: 5.0265482e-5  # m/s per motor and tick: u_max / 250, full range in 5 s
shift:                     # random shifts of the reference (policy.ShiftConfig)
  position_bias: 0.020     # m, uniform +-
  rotation_bias: 0.1       # rad, uniform +-
  sine_amplitude: 0.025    # m, at most
  sine_max_hz: 0.25
  jump_rate: 0.002         # random-walk jumps per step
  jump_size: 0.010         # m
train:
  n_warmup: null           # N_i, true steps that warm up the dynamics hidden state from h = 0 (null: the model's)
  n_rollout: 250           # N_r, closed-loop steps through the dynamics model
  batch_size: 256
  lr: 1.0e-5
  weight_decay: 3.0e-4
  grad_clip: 2.0
  epochs: 100
  batches_per_epoch: 200
  seed: 0
  max_bad_batches: 20      # abort after this many consecutive non-finite batches
  constraint_mode: rescale
  reference_mix:           # where each window's reference comes from (probabilities, normalised)
    recorded: 0.4          # the reference recorded in the dataset
    measured: 0.4          # the poses the robot actually reached (always feasible)
    library: 0.2           # random trajectories of tdcr_core.trajectories
data:
  path: null               # dataset directory (tdcr_training.dataset)
  train_split: train
  val_split: test
  val_windows: 512         # fixed validation windows evaluated after every epoch

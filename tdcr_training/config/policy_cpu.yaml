# Neural control policy training sized for a laptop CPU (minutes on 2 cores), SI units.
# Same structure as the paper preset: narrower, shorter horizon, larger learning rate.
policy:
  hidden: 128
  hidden_input: last
  max_delta_fraction: 0.25
loss:
  discount: 0.98
  position_weight: 1.0e+3
  rotation_weight: 40.0
  smoothness_weight: 1.0e+7
shift:
  position_bias: 0.020
  rotation_bias: 0.1
  sine_amplitude: 0.025
  sine_max_hz: 0.25
  jump_rate: 0.002
  jump_size: 0.010
train:
  n_warmup: null
  n_rollout: 100
  batch_size: 32
  lr: 1.0e-3
  weight_decay: 0.0
  grad_clip: 2.0
  epochs: 15
  batches_per_epoch: 40
  seed: 0
  max_bad_batches: 20
  constraint_mode: rescale
  reference_mix:
    recorded: 0.4
    measured: 0.4
    library: 0.2
data:
  path: null
  train_split: train
  val_split: test
  val_windows: 64

# Neural control policy training sized for 2 CPU cores (6 minutes at one torch thread), SI units.
# Same structure as the paper preset: narrower, shorter horizon, larger learning rate.
policy:
  hidden: 128
  hidden_input: last
  max_delta_fraction: 0.25
loss:                      # each term is (error / tolerance)^2: weight 1 / tolerance^2 (docs/neural_policy.md)
  discount: 0.98           # lambda
  position_tolerance: 2.0e-4         # m per axis: the simulated mocap's position noise (plant.yaml mocap)
  rotation_tolerance: 2.4682682e-3   # rad per axis: 0.141 deg, its rotation noise / sqrt(2) (docs/neural_policy.md)
  command_change_tolerance: 5.0265482e-5  # m/s per motor and tick: u_max / 250, full range in 5 s
shift:                     # smaller than the paper's (+-20 mm bias, 25 mm sine), which suit a robot with ~25 mm errors:
  position_bias: 0.005     # here the errors to correct are millimetres
  rotation_bias: 0.05
  sine_amplitude: 0.010
  sine_max_hz: 0.25
  jump_rate: 0.002
  jump_size: 0.005
  rotation_axes: bending   # no offset about the tip's own axis: tendons cannot twist the tip
actuation:                 # the dynamics model receives the commands scaled and delayed (policy.ActuationConfig)
  gain_min: 0.8
  gain_max: 1.6
  max_delay: 1             # ticks; longer draws carry payloads but settle slower (docs/neural_policy.md)
train:
  n_warmup: null
  n_rollout: 100          # N_r: 250 in the paper; at equal updates 250 tracks no better and rings more (docs/neural_policy.md)
  batch_size: 32
  lr: 1.0e-3
  lr_decay: cosine         # from lr to lr / 10 over the epochs
  weight_decay: 0.0
  grad_clip: 2.0
  epochs: 36
  batches_per_epoch: 25
  seed: 0
  max_bad_batches: 20
  constraint_mode: rescale
  reference_mix:
    recorded: 0.35
    measured: 0.35
    library: 0.2
    held: 0.1              # set points: where the steady state lies
data:
  path: null
  train_split: train
  val_split: test
  val_windows: 64

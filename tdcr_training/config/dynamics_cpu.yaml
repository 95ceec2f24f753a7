# Dynamics model training sized for 2 CPU cores (15 minutes at two torch threads): same
# structure as the paper preset, narrower, with a larger learning rate; 40 x 64 updates of 256
# windows.
model:
  variant: MultiResGRU
  hidden: 128
  layers: 2
  dropout: 0.1
train:
  n_warmup: 50
  n_rollout: 50
  batch_size: 256
  lr: 1.0e-3
  weight_decay: 0.0
  grad_clip: 2.0
  epochs: 40
  seed: 0
  windows_per_epoch: 16384
  window_stride: 1
  max_bad_batches: 20
  loss_weights:
    l: 8.0e+5
    v: 8.0e+4
    p: 1500.0
    phi: 12.0
data:
  path: null
  train_split: train
  val_split: test
  val_windows: 512

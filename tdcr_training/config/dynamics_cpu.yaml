# Dynamics model training sized for a laptop CPU: minutes, not days. Same structure as the
# paper preset, narrower and shorter, with a larger learning rate.
model:
  variant: MultiResGRU
  hidden: 128
  layers: 2
  dropout: 0.1
train:
  n_warmup: 50
  n_rollout: 50
  batch_size: 64
  lr: 1.0e-3
  weight_decay: 0.0
  grad_clip: 2.0
  epochs: 20
  seed: 0
  windows_per_epoch: 4096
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

# Dynamics model training, the paper's settings (GPU scale).
# 3 stacked LayerNorm-GRU cells of width 1024 plus the head's hidden layer make the paper's
# "4-layer RNN" (the reference code's structure, ~17 M parameters).
model:
  variant: MultiResGRU   # MultiResGRU ResGRU ResGRU_TF MultiGRU GRU MultiResLSTM MultiResRNN ResMLP
  hidden: 1024
  layers: 3
  dropout: 0.3
train:
  n_warmup: 50           # N_i, true steps that warm up the hidden state from h = 0
  n_rollout: 50          # N_r, auto-regressive steps in the loss
  batch_size: 512        # global batch (split over data-parallel processes)
  lr: 1.0e-5
  weight_decay: 3.0e-4   # Adam's L2 penalty
  grad_clip: 2.0         # max global gradient norm
  epochs: 100            # the paper: 100 on train, 200 on the smaller subsets
  seed: 0
  windows_per_epoch: null  # null: every start position (every window_stride steps) once per epoch
  window_stride: 1
  max_bad_batches: 20    # abort after this many consecutive batches with non-finite loss or gradients
  loss_weights:          # per-group MSE weights in SI (reference: l 0.8/mm^2, v 0.08/(mm/s)^2, p 0.0015/mm^2, phi 12/rad^2)
    l: 8.0e+5
    v: 8.0e+4
    p: 1500.0
    phi: 12.0
data:
  path: null             # dataset directory (tdcr_training.dataset)
  train_split: train     # train, small, 2days or clean
  val_split: test
  val_windows: 4096      # evenly spaced validation windows evaluated after every epoch

# Recipe v8 (issue 23, session 9): the shipped model (recipe v6, resnet18_half at 128 px),
# warm-started from its own ONNX file and trained on engine VERSION 5 renders: labels in the
# canonical face frame, identity proportions of the canonical face (docs/CONVENTIONS.md).
# The warm start is what the repo holds (asgpose.models.onnx_weights: BatchNorm folded into
# the convolutions, read back exactly), so the run does not need a work folder that a new
# machine would not have. Launched as
#   CONFIG=configs/recipe_v8_cpu.yaml RUN_NAME=recipe_v8 DATA_TAG=v5 \
#     TRAIN_SET="train.init_from=$PWD/app/models/asgpose_default.onnx" scripts/train_default.sh
# (init_from is passed at launch because config paths are relative to the work folder; the
# file it warm-started from is the one shipped at the run's start, sha256 in the run's log).
# Everything else as recipe v6 (configs/default_cpu.yaml), except a lower peak lr (the weights
# are trained already) and a shorter warm-up.
seed: 0
model:
  name: asg
  backbone: resnet18_half
  input_size: 128
  pretrained: null
  target: asg
  adaptive: true
  lam: 10.0
  eta: 10.0
  lambda_min: 5.0
data:
  train:
    - {format: csv, root: synth/train_v5_128}
  val: {format: csv, root: synth/val_v5_128}
  val_limit: null
  monitor: []
  select: val.mae
  aug: {flip: true, zoom: [0.6, 1.15], shift: 0.1}
  pipeline: auto
train:
  epochs: 14
  epoch_samples: 48000
  batch_size: 64
  optimizer: adamw
  lr: 5.0e-4
  weight_decay: 0.05
  schedule: cosine
  warmup_steps: 200
  lr_min_ratio: 0.01
  amp: auto
  channels_last: auto
  checkpoint_every_steps: 200
  val_batch_size: 128
  threads: 2
  ema_decay: 0.999

# Recipe v9 (issue 23, session 10): recipe v8 (the shipped model warm-started from its own
# ONNX file, engine VERSION 5 renders) at scale: 200,000 unique renders instead of 48,000 and
# 900,000 samples instead of 240,000 (recipe v8 ran 5 epochs of 48,000 and its real yaw was
# still falling, 9.25 -> 8.74 on the monitor; EXPERIMENTS.md "Session 10"). The renders are the
# 48,000 of recipe v8 (seed 0) plus 152,000 more (seed 1, split train: identities disjoint from
# the val split as for seed 0). Launched as
#   CONFIG=configs/recipe_v9_cpu.yaml RUN_NAME=recipe_v9 DATA_TAG=v5 \
#     EXTRA_TRAIN="train_v5s1_128:152000:1" \
#     TRAIN_SET="train.init_from=$PWD/app/models/asgpose_default.onnx" scripts/train_default.sh
# and resumed by the same line (the overrides are in last.pt's config by then). The run was
# started as 14 epochs and shortened by a stop and a resume with TRAIN_SET="train.epochs=N"
# to fit the session: to 11 at epoch 1 step 1,042, to 9 at epoch 3 step 1,052 (the cosine
# follows the new total from then on); this file says 9.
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
    - {format: csv, root: synth/train_v5s1_128}
  val: {format: csv, root: synth/val_v5_128}
  val_limit: null
  monitor: []
  select: val.mae
  aug: {flip: true, zoom: [0.6, 1.15], shift: 0.1}
  pipeline: auto
train:
  epochs: 9
  epoch_samples: 100000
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

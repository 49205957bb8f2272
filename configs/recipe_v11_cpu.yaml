# Recipe v11 (issue 23, session 12): the shipped file (recipe v10) fine-tuned on 300,000
# unique engine VERSION 7 renders (seeds 0, 1, 2; issue 23's "data at scale"), against
# recipe v10's 100,000 seen 9 times. Recipe v10's real-face monitor stayed flat after its
# first epoch while the synthetic MAEV kept falling: more of the same renders fit the renders,
# not real faces, so this recipe tests more unique renders at a lower rate, each seen ~1.7x.
# Warm-started from the shipped ONNX (asgpose.models.onnx_weights), so it runs from the repo
# alone. Launched as
#   CONFIG=configs/recipe_v11_cpu.yaml RUN_NAME=recipe_v11 DATA_TAG=v7 N_TRAIN=100000 \
#     EXTRA_TRAIN="train_v7s1_128:100000:1 train_v7s2_128:100000:2" \
#     TRAIN_SET="train.init_from=$PWD/app/models/asgpose_default.onnx" scripts/train_default.sh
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
    - {format: csv, root: synth/train_v7_128}
    - {format: csv, root: synth/train_v7s1_128}
    - {format: csv, root: synth/train_v7s2_128}
  val: {format: csv, root: synth/val_v7_128}
  val_limit: null
  monitor: []
  select: val.maev
  aug: {flip: true, zoom: [0.6, 1.15], shift: 0.1}
  pipeline: auto
train:
  epochs: 5
  epoch_samples: 100000
  batch_size: 64
  optimizer: adamw
  lr: 2.0e-4
  weight_decay: 0.05
  schedule: cosine
  warmup_steps: 100
  lr_min_ratio: 0.01
  amp: auto
  channels_last: auto
  checkpoint_every_steps: 200
  val_batch_size: 128
  threads: 2
  ema_decay: 0.999

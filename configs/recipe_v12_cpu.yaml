# Recipe v12 (issue 23, session 13): the shipped file (recipe v10, trained on VERSION 7)
# fine-tuned on 100,000 engine VERSION 8 renders (seed 0): VERSION 7's people with headwear on
# some heads and light matched to the background (issue 22). Recipe v11 showed that more
# unique VERSION 7 renders leave real yaw where it is, so this one changes what the renders
# show instead, at v11's rate. Warm-started from the shipped ONNX (asgpose.models.onnx_weights),
# so it runs from the repo alone. Launched (session 13, when recipe v10's file was the shipped
# one; now `git show 231ae69:app/models/asgpose_default.onnx > $ASGPOSE_WORK/v10.onnx`) as
#   CONFIG=configs/recipe_v12_cpu.yaml RUN_NAME=recipe_v12 DATA_TAG=v8 N_TRAIN=100000 \
#     TRAIN_SET="train.init_from=$PWD/app/models/asgpose_default.onnx" scripts/train_default.sh
# Shipped: real yaw 7.72 against 7.81 (MODEL_CARD.md).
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
    - {format: csv, root: synth/train_v8_128}
  val: {format: csv, root: synth/val_v8_128}
  val_limit: null
  monitor: []
  select: val.maev
  aug: {flip: true, zoom: [0.6, 1.15], shift: 0.1}
  pipeline: auto
train:
  epochs: 4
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

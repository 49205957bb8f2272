# Recipe v10 (issue 23, session 11): recipe v9's model fine-tuned on engine VERSION 7 renders,
# VERSION 6's faces and upper bodies framed by VERSION 3's rule (the face points facing the
# camera, asgpose.synth.render.facing_points_2d). Recipe v9 fixed pitch (VERSION 5's frame)
# but its real yaw plateaued at 8.4 (monitor) from epoch 6, the pattern VERSION 4's
# occlusion-based framing showed against VERSION 3's (EXPERIMENTS.md "Recipe v4 lengthened").
# Launched as
#   CONFIG=configs/recipe_v10_cpu.yaml RUN_NAME=recipe_v10 DATA_TAG=v7 N_TRAIN=100000 \
#     TRAIN_SET="train.init_from=$ASGPOSE_WORK/runs/recipe_v9/best.pt" scripts/train_default.sh
# recipe_v9/best.pt comes from configs/recipe_v9_cpu.yaml, itself warm-started from the
# shipped ONNX of the time, so the chain regenerates from the repo (no old checkout).
# Started as 7 epochs; lengthened to 9 at epoch 2, step ~470 (a stop and a resume with
# TRAIN_SET="train.epochs=9": the cosine follows the new total from then on) after epoch 1's
# real-face monitor read 7.97 yaw against recipe v9's 8.40; this file says 9.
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
  val: {format: csv, root: synth/val_v7_128}
  val_limit: null
  monitor: []
  select: val.maev
  aug: {flip: true, zoom: [0.6, 1.15], shift: 0.1}
  pipeline: auto
train:
  epochs: 9
  epoch_samples: 100000
  batch_size: 64
  optimizer: adamw
  lr: 3.0e-4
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

# Recipe v13 (issue 23, session 14): recipe v12's file fine-tuned again on the same 100,000
# engine VERSION 8 renders (seed 0), with three changes:
# - train.init_bn_calibration: the ONNX file's folded BatchNorms are rebuilt from 256
#   training images (asgpose.models.onnx_weights.calibrate_batchnorm), so the fine-tune
#   starts on the file's function instead of renormalising it (without it, this fine-tune
#   of recipe v12's file went from synthetic MAEV 5.93 to 7.65 in its first epoch; with it,
#   to 6.23);
# - model.landmarks: an auxiliary head regresses the renders' 21 face points (their
#   points.npy) and is dropped at export;
# - lr 5e-5 instead of 2e-4: a calibrated warm start starts on the file's function, and
#   2e-4 still took it 0.3 degrees of synthetic MAEV away from it in the first epoch.
# Shipped: real yaw 7.67 against recipe v12's 7.72 (MODEL_CARD.md; docs/EXPERIMENTS.md,
# "Session 14"; at lr 2e-4 the same recipe read 7.73 and was not shipped).
# Run (session 14) as `experiments/finetune_arm.sh WORK ftab_lm_cal_lr5e-5
# train.init_bn_calibration=true model.landmarks=21 model.landmark_weight=1.0 train.lr=0.00005`,
# whose data roots were synth/train_v8p_128 and synth/val_v8p_128: the renders of train_v8_128 and
# val_v8_128 again (the same bytes), with the points.npy that the engine now writes. With the
# shipped file being recipe v12's (sha256 4cb19fc1...), from the repo alone:
#   CONFIG=configs/recipe_v13_cpu.yaml RUN_NAME=recipe_v13 DATA_TAG=v8 N_TRAIN=100000 \
#     TRAIN_SET="train.init_from=$PWD/app/models/asgpose_default.onnx" scripts/train_default.sh start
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
  landmarks: 21
  landmark_weight: 1.0
data:
  train:
    - {format: csv, root: synth/train_v8_128}
  val: {format: csv, root: synth/val_v8_128}
  val_limit: null
  monitor: []
  select: val.maev
  aug: {flip: true, zoom: [0.6, 1.15], shift: 0.1}
  pipeline: batch
train:
  epochs: 2
  epoch_samples: 100000
  batch_size: 64
  optimizer: adamw
  lr: 5.0e-5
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
  init_bn_calibration: true

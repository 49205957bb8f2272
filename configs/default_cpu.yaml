# The default model asgapp ships: ResNet-18 at 128 px trained on CC0 synthetic data only
# (MakeHuman heads rendered by `asgpose synth`), on a 2-core CPU. scripts/train_default.sh
# renders the data and runs this config from the work folder: the data roots below are
# relative to it ($ASGPOSE_WORK, default /work/asgpose-work).
#
# Method: the paper's ASG-LDL (three lattice heads, KL + 0.2 MSE) with the project's
# well-posed target (target: asg, adaptive lambda/eta floored at lambda_min = 1 with a weak
# log-normal prior; see asgpose/models/asg_ldl.py). Optimiser as in the paper: Adam, lr 1e-4,
# x0.95 per pass over the data. No ImageNet initialisation (no weights may be downloaded).
#
# 128 px, not 112: at batch 32 a training step on this CPU measured the same speed at both
# sizes (about 15 img/s with other jobs loading the machine), so the larger input costs
# nothing measurable. One "epoch" is 16,000 samples, a third of the 48,000 rendered images,
# so that validation and best.pt come every ~15 min; lr_gamma = 0.95^(1/3) keeps the paper's
# x0.95 per full pass. 90 epochs = 30 passes.
seed: 0
model:
  name: asg
  backbone: resnet18
  input_size: 128
  pretrained: null
  target: asg
  adaptive: true
data:
  train:
    - {format: csv, root: synth/train_s0_128}
  val: {format: csv, root: synth/val_s0_128}
  val_limit: null
  # The real-face monitor (research-only AFLW, validation only) is added by the script when
  # ../shared is present: {format: aflw-yaw, root: .../aflw-yaw-val, name: aflw-yaw}.
  monitor: []
  # best.pt is chosen on the synthetic validation split only.
  select: val.mae
  # asgpose.datasets.augment defaults: shift 0.1, zoom 0.8-1.2, colour jitter, blur, noise.
  aug: {}
  num_workers: 2
train:
  epochs: 90
  epoch_samples: 16000
  batch_size: 32
  lr: 1.0e-4
  lr_gamma: 0.98305
  weight_decay: 0.0
  amp: auto
  channels_last: auto
  checkpoint_every_steps: 100
  val_batch_size: 64
  threads: 2

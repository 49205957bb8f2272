# Paper defaults (ECCV 2022 ASG-LDL): ResNet-18 at 224 px, Adam lr 1e-4, batch 64, 50 epochs,
# lr x0.95 per epoch. Relative paths are relative to the working directory.
#   asgpose train --config configs/resnet18_224.yaml --out runs/r18_224
# Override any key: --set epochs=3 --set data.val.root=data/synth/val
seed: 0
model:
  name: asg                 # asg | sg | asg_fixed | euler | quaternion | lie | matrix
  backbone: resnet18        # resnet18 | resnet50 | mobilenetv3 | mobilenetv3_small | tiny
  input_size: 224
  pretrained: null          # path to torchvision ImageNet weights (never downloaded)
  lattice_size: 600
  target: asg               # asg | sg | official
  adaptive: true
data:
  # Training sources, concatenated: {format, root} (formats of asgpose.datasets).
  train:
    - {format: csv, root: data/synth/train}
  # Validation set picks best.pt: a validation split you choose, never the benchmark test set.
  val: {format: csv, root: data/synth/val}
  val_limit: null
  # More validation sources, evaluated and logged every epoch under their name (never
  # trained on), e.g. [{format: aflw-yaw, root: ../shared/data/aflw-yaw-val, name: aflw-yaw}]
  monitor: []
  select: auto              # SOURCE.METRIC that picks best.pt (val.mae, aflw-yaw.yaw...)
  # asgpose.datasets.augment.AugmentConfig fields; {} = its defaults; null = no augmentation.
  aug: {}
  num_workers: 8
train:
  epochs: 50
  batch_size: 64
  lr: 1.0e-4
  weight_decay: 0.0
  lr_gamma: 0.95            # ExponentialLR, stepped once per epoch
  amp: auto                 # bf16 autocast on CUDA
  channels_last: auto       # on CUDA
  checkpoint_every_steps: 500
  epoch_samples: null        # samples per epoch; null = the whole training set
  val_batch_size: 128
  select_metric: auto       # mae (full pose) or yaw (yaw-only validation)

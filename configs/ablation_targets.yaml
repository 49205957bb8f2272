# Target ablation (issue "The ASG-LDL method as a library", item 4): the same small, CPU-cheap
# recipe for every target variant, so that only model.target / model.adaptive differ.
# experiments/ablation_targets.sh runs it once per variant with --set model.target=... and writes
# the table of docs/EXPERIMENTS.md. Data roots are relative to the working directory (the
# script runs from $ASGPOSE_WORK, default /work/asgpose-work).
#
# ResNet-18 at 64 px: the 128 px synthetic crops are re-cut by the loader at the model's
# input_size (PoseDataset -> augment_sample / crop.crop at size), so no data is re-rendered.
# Budget: epochs x epoch_samples images, one seeded sample order and one seeded augmentation
# per (seed, epoch, index), identical for every variant. No lr decay inside so short a run.
seed: 0
model:
  name: asg
  backbone: resnet18
  input_size: 64
  pretrained: null
  target: asg
  adaptive: true
data:
  train:
    - {format: csv, root: synth/train_s0_128}
  val: {format: csv, root: synth/val_s0_128}
  # Per-epoch monitor only; the table evaluates last.pt on the whole split separately.
  val_limit: 300
  monitor: []
  select: val.mae
  aug: {}
  num_workers: 0
train:
  epochs: 10
  epoch_samples: 2400
  batch_size: 32
  lr: 1.0e-3
  lr_gamma: 1.0
  weight_decay: 0.0
  amp: false
  channels_last: false
  checkpoint_every_steps: 0
  val_batch_size: 64
  threads: 1

# CPU-friendly run: ResNet-18 at 128 px (about 3x the 224 px throughput on a CPU), batch 32,
# 10 epochs, frequent checkpoints. Same method and optimiser as the paper.
#   asgpose train --config configs/resnet18_128_cpu.yaml --out runs/r18_128
seed: 0
model:
  name: asg
  backbone: resnet18
  input_size: 128
  pretrained: null
data:
  train:
    - {format: csv, root: data/synth/train}
  val: {format: csv, root: data/synth/val}
  val_limit: 1000
  aug: {}
  num_workers: 2
train:
  epochs: 10
  batch_size: 32
  lr: 1.0e-4
  lr_gamma: 0.95
  amp: auto
  channels_last: auto
  checkpoint_every_steps: 200
  val_batch_size: 64
  threads: null

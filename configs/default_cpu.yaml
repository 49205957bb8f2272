# The default model's recipe (v6): ASG-LDL on a half-width ResNet-18 at 128 px, trained from
# scratch on CC0 synthetic data only (MakeHuman heads rendered by `asgpose synth`), on a
# 2-core CPU in about 3.3 hours (over two sessions, resumed from last.pt). The shipped file
# is this recipe's run (runs/default_v6, best.pt = epoch 24; MODEL_CARD.md), exported by
# scripts/ship_default.py with its decode settings (temperature 0.1, flip averaging on by
# default): they are not training settings, so they live there, not here.
# scripts/train_default.sh runs this config from the work folder: the data roots below are
# relative to it ($ASGPOSE_WORK, default /work/asgpose-work).
#
# Why this recipe (measurements in docs/EXPERIMENTS.md, "default model"):
# * resnet18_half; precision amp: auto (bf16 autocast + channels-last only where the CPU has
#   AMX or AVX512-BF16; on an AMD EPYC with AVX2 bf16 ran 12x slower than fp32, issue 21).
#   Data: data.pipeline auto = the renders packed into a uint8 memory map and augmented per
#   batch in torch, no worker processes (README Numbers, bench_train_step.py).
#   Session 1's figures: a training step ran at 114 img/s at
#   batch 64 against 43 img/s for fp32 ResNet-18 (scripts/bench_train_step.py; the real run,
#   data loading included, averaged ~146 img/s). The first recipe (ResNet-18 fp32, Adam
#   1e-4 as in the paper) reached only 16 deg synthetic-val MAE after 80k samples: from
#   scratch, without ImageNet weights, that lr is far too small for the budget. The
#   paper's full-width ResNet-18 with this recipe, for the same training time (7 epochs
#   against 17: its loop runs 2.45x slower), reached the same real yaw (8.32 vs 8.30), a
#   worse synthetic MAEV (5.78 vs 5.05) and runs at 93 instead of 152 FPS in asgapp
#   (EXPERIMENTS.md, "Session 8").
# * AdamW lr 1.5e-3, 500 warm-up steps, cosine to 1 % over the fixed budget: the usual
#   from-scratch recipe; the budget is fixed by the session, so the schedule is too.
# * lambda_min 5: the adaptive lam, eta of the paper collapse onto their floor (the KL pulls
#   the target towards the broad prediction); floored at 5 the widest target is ~18 deg
#   instead of ~40, while lam, eta stay learned per sample as in the paper.
# * Augmentation: flips (yaw and roll change sign); zoom 0.6-1.15 of the protocol/detector
#   box (2.2x the face-point box), so that both the runtime's crop (zoom 1) and the tighter
#   real-face crops of aflw-yaw-val (face-point box 0.66 of the crop: zoom ~0.68) are well
#   inside the training range. Measured on an early checkpoint trained at zoom 0.65-1.25
#   (experiments/diagnose_framing.py): zooming the AFLW crops out to the runtime framing cut its
#   yaw MAE from 14.3 to 11.3 deg (profiles 33 -> 21): a large part of the real-face gap.
#   Colour jitter, blur and noise as asgpose.datasets.augment's defaults.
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
    # Recipe v6 trains on the VERSION 3 renders (commit 578b328's renderer), as the shipped
    # v3 model did: at the same 17 epochs the VERSION 4 renders (AFLW-like point visibility)
    # gave a better synthetic val but a worse real-face model, profiles 1-4 deg worse
    # (docs/EXPERIMENTS.md, "Session 5"). train_default.sh cannot render these with the
    # current engine: MODEL_CARD.md, "Reproduce", says how.
    - {format: csv, root: synth/train_v3_128}
  val: {format: csv, root: synth/val_v3_128}
  val_limit: null
  # The real-face monitor (research-only AFLW, validation only) is added by the script when
  # ../shared is present: {format: aflw-yaw, root: .../aflw-yaw-val, name: aflw-yaw}.
  monitor: []
  # best.pt is chosen on the synthetic validation split only.
  select: val.mae
  aug: {flip: true, zoom: [0.6, 1.15], shift: 0.1}
  num_workers: 2
train:
  # 30 epochs (v3: 17; about 3.3 h at 2.2 steps/s, so a run spans two sessions and resumes
  # from last.pt): the v3 run was still improving on both validation sets when its lr ran
  # out, and the model does not overfit the renders (train and val crops score alike).
  epochs: 30
  epoch_samples: 48000
  batch_size: 64
  optimizer: adamw
  lr: 1.5e-3
  weight_decay: 0.05
  schedule: cosine
  warmup_steps: 500
  lr_min_ratio: 0.01
  amp: auto
  channels_last: auto
  checkpoint_every_steps: 200
  val_batch_size: 128
  threads: 2
  # Weight average over ~1,000 steps: validation, the real-face monitor and best.pt use it.
  ema_decay: 0.999

model:
  name: fast
  width: 16
  stacks: 1
data:
  train:
  - path: data/ord71
    weight: 1.0
    synth:
      n: 3000
      seed: 71
      config: /work/main/configs/synth.yaml
      overrides: []
      workers: 2
    pixel_origin: centre
  - path: data/ord72
    weight: 1.0
    synth:
      n: 3000
      seed: 72
      config: /work/main/configs/synth.yaml
      overrides: []
      workers: 2
    pixel_origin: centre
  val:
    path: data/val
    weight: 1.0
    synth:
      n: 500
      seed: 2
      config: /work/main/configs/synth.yaml
      overrides: []
      workers: 2
    pixel_origin: centre
  epoch_samples: 2500
  val_samples: null
target:
  sigma_cells: 3.0
  offset_weight: 1.0
  positives: around
  positive_weight: 3.0
  hidden: spared
  spared_sigma_cells: null
optim:
  lr: 0.000125
  batch: 8
  epochs: 20
  plateau_patience: 2
  plateau_factor: 0.5
  schedule: cosine
  lr_final: 0.0
  grad_clip: 10.0
augment:
  rotation_deg: 180.0
  scale:
  - 0.9
  - 1.1
  shift_frac: 0.05
  brightness: 0.1
  contrast:
  - 0.75
  - 1.25
  noise_std: 0.02
  blur_sigma_px:
  - 0.0
  - 1.0
  flip: false
run:
  out: runs/ft18
  seed: 0
  threads: 2

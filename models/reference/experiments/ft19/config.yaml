model:
  name: fast
  width: 16
  stacks: 1
  context: true
data:
  train:
  - path: data/brrail100
    weight: 1.0
    synth:
      n: 2000
      seed: 100
      config: /work/main/configs/synth.yaml
      overrides:
      - unit.rail_corner_probability=1.0
      - unit.rail_corners=[BR]
      - unit.empty_fraction=0.0
      workers: 2
    pixel_origin: centre
  - path: data/ord101
    weight: 1.0
    synth:
      n: 2000
      seed: 101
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
  epochs: 8
  plateau_patience: 3
  plateau_factor: 0.5
  schedule: plateau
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
  out: runs/ft19
  seed: 0
  threads: 2

# Training of the corner network: python train/train.py --config configs/train.yaml
# Override any key on the command line: python train/train.py optim.epochs=3 run.out=runs/try
model:
  name: fast        # fast (stride 4 + offsets, ours) or paper (the published network)
  width: 16         # channels of the first level
data:
  # Rendered on first use from the seed (resumable), never committed.
  train:
    - path: data/train
      weight: 1.0
      synth: {n: 5000, seed: 1}
  val:
    path: data/val
    synth: {n: 500, seed: 2}
  epoch_samples: 5000
target:
  sigma_cells: 1.0      # heatmap Gaussian radius, output cells (4 px for fast, 1 px for paper)
  offset_weight: 1.0
  # The positives of a corner: "around", the 2 x 2 cells around it (one of them is
  # certain wherever the corner lies), or "nearest", the one cell it lies in (CornerNet's;
  # the paper's network needs it). See the README, "Why four positives".
  positives: around
optim:                  # the paper's: Adam, lr 1e-3, halved when the loss stalls, batch 8
  lr: 1.0e-3
  batch: 8
  epochs: 40            # 200,000 samples (the paper: 300 epochs of 560 images, 168,000)
  # The paper waits 15 of its epochs (8,400 samples) before halving; ours hold 5,000.
  plateau_patience: 2
  plateau_factor: 0.5
  schedule: plateau     # or cosine: lr falls to lr_final along half a cosine, per batch
  lr_final: 0.0         # the cosine's last rate
augment:
  rotation_deg: 180     # the unit turns: corner names never change
  scale: [0.9, 1.1]
  shift_frac: 0.05
  brightness: 0.1
  contrast: [0.75, 1.25]
  noise_std: 0.02
  blur_sigma_px: [0.0, 1.0]
  flip: false           # would mirror the product (names swapped): off
run:
  out: runs/fast
  seed: 0
  threads: 2

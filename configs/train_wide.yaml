# The wide belt's network (configs/cell_wide.yaml): the reference model fine-tuned on
# half the bundled training set and half the wide belt's first camera, where units are
# cut by the image's border. Start it from the reference:
#   python train/train.py --config configs/train_wide.yaml --init models/reference/model.pt
model:
  name: fast        # fast (stride 4 + offsets, ours) or paper (the published network)
  width: 16         # channels of the first level
data:
  # Rendered on first use from the seed (resumable), never committed.
  train:
    - path: data/train
      weight: 0.5
      synth: {n: 5000, seed: 1}
    - path: data/train_wide
      weight: 0.5
      synth: {n: 2000, seed: 21, config: configs/synth_wide.yaml}
  val:
    path: data/val_wide
    synth: {n: 300, seed: 22, config: configs/synth_wide.yaml}
  epoch_samples: 2500
target:
  sigma_cells: 1.0      # heatmap Gaussian radius, output cells (4 px for fast, 1 px for paper)
  offset_weight: 1.0
  # The positives of a corner: "around", the 2 x 2 cells around it (one of them is
  # certain wherever the corner lies), or "nearest", the one cell it lies in (CornerNet's;
  # the paper's network needs it). See the README, "Why four positives".
  positives: around
optim:                  # the paper's: Adam, lr 1e-3, halved when the loss stalls, batch 8
  lr: 2.5e-4
  batch: 8
  epochs: 8             # 20,000 samples, from the reference model (--init)
  # The paper waits 15 of its epochs (8,400 samples) before halving; ours hold 5,000.
  plateau_patience: 2
  plateau_factor: 0.5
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
  out: runs/wide
  seed: 0
  threads: 2

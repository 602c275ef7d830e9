# Synthetic images for the wide belt's network (configs/cell_wide.yaml): configs/synth.yaml
# with the wide cell. The images are the first guidance camera's, over half the belt:
# units anywhere on the belt are seen whole, cut by the image's border (straddling the
# seam to the other camera) or not at all, which the bundled training set never shows.
# Synthetic guidance-camera images of the mixed line: `mixline synth --config THIS`.
# Ranges are [min, max]: each image draws uniformly from them. Defaults cover a real
# line's variety; narrow them to study one effect. Paths are relative to this file
# (left out: the bundled configs/cell.yaml and configs/products.yaml).
cell: cell_wide.yaml
products: products.yaml

camera:
  # Working resolution: the network sees the 2592 x 1944 sensor at a quarter, 648 x 486.
  scale: 0.25
  # Antialiasing beyond the renderer's 4x multisampling: draw at s x s the resolution
  # and average down (2: 16 samples per pixel, about four times the time).
  supersample: 1
  # Hand-eye calibration is never exact: each image's camera pose is off by this much
  # (standard deviation per axis). Labels use the pose that rendered the image.
  pose_error: {rotation_deg: 0.15, translation_mm: 2.0}

unit:
  products: []            # [] = every type in the catalogue, equally often
  yaw_deg: [0, 360]
  tilt_max_deg: 1.0       # a unit never stands perfectly flat
  empty_fraction: 0.05    # images with no unit (false-positive tests)

scene:
  lights: [1, 4]
  light_height_mm: [1400, 3500]   # above the belt
  light_intensity: [0.5, 1.6]
  light_kelvin: [3000, 6500]
  ambient: [0.05, 0.35]
  shadow_probability: 0.5
  distractors: [0, 5]             # boxes, cables, tools on the belt
  occluder_probability: 0.25      # one of them over a corner
  neighbour_probability: 0.3      # part of another unit at the image border
  clutter: [3, 10]                # on the floor beyond the belt

sensor:
  exposure: [0.55, 1.25]
  gamma: [0.8, 1.25]
  blur_sigma_px: [0.0, 0.9]
  noise_std: [0.5, 3.5]           # read noise, grey levels
  shot_noise: [0.0, 0.08]         # variance per grey level
  vignetting: [0.0, 0.35]

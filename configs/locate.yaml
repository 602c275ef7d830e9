# The locate pipeline (mixline locate, the service): a guidance image in, targets out.
# Paths are relative to this file.
model: ../models/reference/model.onnx   # the corner network (mixline export writes one)
threads: 0                # onnxruntime's threads (0: one per core)
working_width_px: 648     # the network's input: the guidance image resized to this width
# The network run on the image turned by quarter turns, its outputs turned back and merged
# (inference.rotations): 1, 2 (0 and 180 deg) or 4 (0, 90, 180, 270), at one network run
# each. See the README, issue 4, for what 4 gains and costs.
views: 1
# 1-sigma of a corner at the working resolution, for the targets' uncertainty
# (the reference model's median error on held-out images, see the README).
corner_sigma_px: 0.5
# The pose: pnp (the paper's, 6-DoF from the 4 corners), plane (on the belt: x, y, yaw
# from 2 or more corners), edges (6-DoF, PnP's or the plane's refined on the top plate's
# outline in the image; needs the outline), or auto: edges where the outline is found,
# else plane. All that could be computed are reported. The cell uses edges: where the
# outline fails its checks, the corners alone are not to be trusted either. In the
# closed loop (250 units, seed 0) auto fell back on the plane for 2 units, and they
# were the two worst labels (4.9 and 3.7 mm; the next 1.7 mm).
pose: edges
outline_search_px: 2.0    # how far (working pixels) from the first pose the outline is sought
max_tilt_deg: 2.0         # a unit tilted more is not seated flat: no targets
size_tolerance_mm: 15.0   # the top plate as measured vs the product type's width and depth
height_tolerance_mm: 10.0 # the outline's pose: the plate's height above the belt vs the type's
# Fewer corners found: no targets. The plane pose and the outline fit can place a unit
# from 2, but from 2 the outline alone holds the pose and the far side is extrapolated:
# on 72 held-out units with a corner hidden (seed 5, an occluder in every image) the
# two worst errors (5.7 and 3.6 mm) came from 2 corners, and with 3 the 99th percentile
# fell from 4.2 to 2.2 mm (0.76 to 0.26 deg), 83 % of those units still placed.
min_corners: 3
# A corner found more than this many corner sigmas (corner_sigma_px) from where the
# outline fit puts it is set aside, and the pose fitted again without it; when that
# would leave fewer than min_corners, no targets. Such a corner is mostly one hidden
# by something: the network then peaks where the plate's edge meets the occluder.
stray_corner_sigma: 4.0
# In the outline fit, a corner further than this many corner sigmas from where the fit
# puts it pulls no harder than one this far (Huber's loss); null: a Gaussian prior,
# whose pull grows with the distance. For a network that finds hidden corners: a corner
# found 2-3 px off then moves the outline less, and the check above sees how far off it
# is. With 2, the reference network places the ten held-out sets as with null, but
# the wide belt's one-camera pipeline refuses more units (README, issue 5): null here.
corner_huber_sigma: null
# With a corner not found, the outline is fitted again with more of the two edges that
# meet there left out (recheck_reach of each one's length, measured along it, against 25 %
# in the pose's own fit); if the plate's corners move by more than recheck_mm between the
# two fits, whatever hides the corner also lies over those edges and the pose leans on
# it: no targets (0: no recheck). On six held-out sets (README) it refused 4 units,
# the worst with a corner hidden among them (6.4 mm and 0.81 deg off).
# The same limit holds for a corner found where the outline fit used neither of its
# two edges: the outline is fitted again without it (a hidden corner found where the
# plate's edge meets what hides it otherwise drags the pose unopposed: 6.1 mm and
# 1.8 deg off on seed 10).
recheck_reach: 0.5
recheck_mm: 3.0
# An outline fit whose covariance holds the plate's turn to no better than this (its
# largest 1-sigma rotation about the camera's axes, deg) is not trusted: with the two
# edges next to a corner not found lost against the unit's own side faces (a camera
# that sees the unit obliquely), the fit's tilt rests on two edges and three corners.
# Also the wide cell's (inference.multiview): every camera's own pipeline and the joint
# fit, which takes a unit a camera refused for the turn alone; null: not checked. On issue 5's ten sets
# it refused 1 of 873 units with four corners visible and 5 of 795 with a corner
# hidden, and the latter's p99 fell from 2.83 to 2.41 mm (docs/turn_check/RULE.md,
# the README).
max_turn_sigma_deg: 0.15
# true: with the pose from the outline (pose: edges), four corners found that are off a
# parallelogram on the belt's plane (1.2 % of |BL - TR| or more) have one put off: the
# lowest-scored is completed from the other three (inference.parallelogram), and the
# outline fit judges it as any corner (a tilted unit, which looks the same, is refused
# on the outline). `mixline eval --complete` scores corners so. It takes the network to
# issue 4's bar with four views, but the pipeline's own answer to a corner put off (set
# aside, three corners and the outline) places more units: on issue 5's seeds 4 and 16-19
# (1,049 units) it placed 3 fewer, the 99th percentiles within 0.01 mm and 0.001 deg
# (docs/parallelogram/RULE_locate.md, README.md). So false: corners as decoded.
complete_parallelogram: false

# A wide belt (2.2 m of usable width, twice configs/cell.yaml's) under two guidance
# cameras side by side across it: `guidance` over the half of the belt nearer the robot
# (belt y > 0), `guidance_2` over the far half (extra_guidance, below). Their fields
# overlap by about a unit's length, so that every unit on the belt, however it
# lies, is seen whole by one camera at least, and a unit across the belt's middle line
# (the seam) by a camera that sees its top plate's edges from above the plate.
#
# Why this layout. With two of the cell's cameras 1.1 m apart, their fields merely meet
# at the seam: a unit across it is seen two corners by each camera, and each camera
# sees its end of the plate from outside (the lip and the body, not the outline). The
# outline then holds the plate's turn about its length by the corners alone, and on
# 120 rendered units 47 % of such units were refused or off by 2-4 mm and 0.6-0.8 deg
# (README, "Several guidance cameras"). So the fields must overlap by the longest
# footprint on the belt, the diagonal of the largest type's top plate, 1034 mm:
# - each camera is turned 90 deg about its axis, its long side (39.2 deg either side)
#   across the belt, and hangs 1750 mm above it: at the tallest type's top plate
#   (1050 mm away) it sees 1.71 m across and 1.28 m along the belt (as a pinhole:
#   the lens's barrel distortion shows a little more);
# - the cameras are 700 mm apart, 350 mm either side of the belt's middle line, so
#   their fields overlap by 1.0 m at the tallest type's top plate, 1.3 m at the lowest;
# - along the belt the usable area is 1.2 m (1.3 m in configs/cell.yaml).
# On 4,000 footprints drawn over the usable area (every type, any yaw), all four top
# plate corners lay at least 24 px inside one camera's image for every one, inside
# both for 35 %. The pixel is 7 % coarser than configs/cell.yaml's camera's at 1638 mm.
# Everything else is the cell's (see configs/cell.yaml for the why of each value). The
# targets are not all in the arm's reach on the far half: this cell is for locating
# units across the seam.
cameras:
  # Guidance (eye-to-hand, "eth") camera, fixed above the belt, looking down.
  # Why this lens: the camera hangs 1638 mm above the belt, so the top plate of the
  # tallest type (large-955, 700 mm) is 938 mm from it. The whole usable area
  # (1300 x 1100 mm, below) must fit in the image at that distance: the short side
  # needs a half-angle of atan(550 / 938) = 30.4 deg, i.e. f <= 4.28 mm / 2 / tan(30.4 deg)
  # = 3.64 mm on this 5.70 x 4.28 mm sensor. A 3.5 mm C-mount lens for 1/2.5" sensors
  # (a common 5 MP machine-vision focal length) gives 31.4 deg (39.2 deg along the belt) and
  # 0.70 mm/px on the paper's 530 mm unit. Such a lens shows clear barrel distortion:
  # the k1, k2 below are typical of one, to be replaced by the calibrated values.
  guidance:
    model: The Imaging Source DMK 33GP031, monochrome, 2592 x 1944, 2.2 um pixels, GigE
    lens: 3.5 mm f/2.4 C-mount, 1/2.5" (fx = 3.5 mm / 2.2 um = 1591 px)
    resolution_px: [2592, 1944]
    K:
      - [1591.0, 0.0, 1291.3]
      - [0.0, 1591.0, 975.8]
      - [0.0, 0.0, 1.0]
    dist: [-0.115, 0.062, 0.0004, -0.0003, -0.012]   # k1, k2, p1, p2, k3
  # Inspection (eye-in-hand, "eih") camera on the gripper. Why this lens: it shows each
  # target from 250-270 mm; an 8 mm lens covers 192 x 144 mm there (a label with its
  # surroundings, or a valve cover with both nuts) at 0.074 mm/px, and has little
  # distortion. The 15 mm-radius sticker of the paper's Table 3 spans 400 px.
  inspection:
    model: The Imaging Source DFK 33GP006, colour, 2592 x 1944, 2.2 um pixels, GigE
    lens: 8 mm f/2.8 C-mount, 1/2" (fx = 8 mm / 2.2 um = 3636 px)
    resolution_px: [2592, 1944]
    K:
      - [3636.4, 0.0, 1296.2]
      - [0.0, 3636.4, 970.1]
      - [0.0, 0.0, 1.0]
    dist: [-0.041, 0.09, 0.0001, 0.0002, 0.0]

# Hand-eye calibration, the paper's section 4.3, re-orthonormalised on load (SVD: the
# nearest rotation). The printed T_base_eth is not a rotation to 4 decimals: its x and
# y columns are 92.3 deg apart, and the nearest rotation turns each axis by 1.6 deg
# (the camera then looks 0.02 deg off vertical instead of 1.6 deg). T_robot_eih moves
# by 0.2 deg.
# The first guidance camera: 350 mm towards the robot from the belt's middle line,
# 1750 mm above the belt, its image's x along the belt's y (across), its y along the
# belt's travel.
T_base_eth:
  matrix:
    - [-1.0, 0.0, 0.0, 360.0]
    - [0.0, 1.0, 0.0, -87.127]
    - [0.0, 0.0, -1.0, 1750.0]
    - [0.0, 0.0, 0.0, 1.0]
T_robot_eih:
  matrix:
    - [-0.0859, -0.0392, 0.9955, -0.503]
    - [-0.9959, -0.0322, -0.0847, -1.278]
    - [0.0288, -0.9987, -0.0418, 79.522]
    - [0.0, 0.0, 0.0, 1.0]

robot:
  model: Gree 6-axis arm (paper's Table 2)
  reach_mm: 1813
  repeatability_mm: 0.04
  # Standard D-H rows: link i = Rz(q_i + theta_offset) Tz(d) Tx(a) Rx(alpha).
  dh:
    - {theta_offset_deg: 0, d_mm: 450.1373, alpha_deg: 90, a_mm: 149.7985}
    - {theta_offset_deg: 90, d_mm: 0, alpha_deg: 0, a_mm: 860.4977}
    - {theta_offset_deg: 0, d_mm: 0, alpha_deg: 90, a_mm: 149.5159}
    - {theta_offset_deg: 0, d_mm: 790.0969, alpha_deg: -90, a_mm: 0}
    - {theta_offset_deg: 0, d_mm: 0, alpha_deg: 90, a_mm: 0}
    - {theta_offset_deg: 0, d_mm: 140.7968, alpha_deg: 0, a_mm: 0}
  # The paper gives no limits; these are typical of 20 kg / 1.8 m arms, in this table's
  # signs: q2 > 0 leans the upper arm back, q3 > 0 raises the forearm.
  joint_limits_deg:
    - [-170, 170]
    - [-150, 90]
    - [-75, 180]
    - [-200, 200]
    - [-125, 125]
    - [-360, 360]
  # Ready posture between units, and the default IK seed: forearm level, wrist bent
  # down by 60 deg.
  home_deg: [0, 0, 0, 0, 60, 0]

conveyor:
  # Belt frame: origin on the belt surface, on its middle line (the seam) between the
  # guidance cameras, 23 mm upstream of their view centres; x along travel (the base's
  # +y), z up. The belt surface is the base's z = 0 plane: the robot stands on a
  # pedestal at belt height.
  T_base_belt: {xyz_mm: [710.0, -110.0, 0.0], rpy_deg: [90, 0, 0]}
  # Where a unit's whole footprint stays while it is inspected (between the guide
  # rails across, between the stop and the entry light screen along the belt).
  usable_area:
    x_mm: [-600, 600]
    y_mm: [-1100, 1100]
  speed_mm_s: 0     # the paper's line stops the unit for inspection

light_screen:
  # A measured width or height this far from a type's nominal size still matches it.
  tolerance_mm: 15

extra_guidance:
  guidance_2:
    camera:
      model: The Imaging Source DMK 33GP031, monochrome, 2592 x 1944, 2.2 um pixels, GigE
      lens: 3.5 mm f/2.4 C-mount, 1/2.5" (fx = 3.5 mm / 2.2 um = 1591 px)
      resolution_px: [2592, 1944]
      K:
        - [1591.0, 0.0, 1291.3]
        - [0.0, 1591.0, 975.8]
        - [0.0, 0.0, 1.0]
      dist: [-0.115, 0.062, 0.0004, -0.0003, -0.012]   # k1, k2, p1, p2, k3
    T_base_eth:
      matrix:
        - [-1.0, 0.0, 0.0, 1060.0]
        - [0.0, 1.0, 0.0, -87.127]
        - [0.0, 0.0, -1.0, 1750.0]
        - [0.0, 0.0, 0.0, 1.0]

# A wide belt (2.2 m of usable width, twice configs/cell.yaml's) under two guidance
# cameras side by side across it, 1.1 m apart: `guidance` over the half of the belt
# nearer the robot (belt y > 0), `guidance_2` over the far half (extra_guidance,
# below). Each is the cell's guidance camera moved 550 mm along the belt's y; at the
# top plate of the tallest type each sees 1.1 m across, so their fields meet above the
# belt's middle line (the seam) and overlap below it. Everything else is the cell's
# (see configs/cell.yaml for the why of each value). The targets are not all in the
# arm's reach on the far half: this cell is for locating units across the seam.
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
T_base_eth:
  matrix:
    - [-0.000196, 1.000000, 0.000196, 186.631000]
    - [1.000000, 0.000196, -0.000246, -87.127000]
    - [-0.000246, 0.000196, -1.000000, 1637.661000]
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
  # Belt frame: origin on the belt surface below the guidance camera's view centre,
  # x along travel (the base's +y), z up. The belt surface is the base's z = 0 plane:
  # the robot stands on a pedestal at belt height, so the paper's unit (530 mm) has
  # its top plate 1.1 m below the camera.
  T_base_belt: {xyz_mm: [710.0, -110.0, 0.0], rpy_deg: [90, 0, 0]}
  # Where a unit's whole footprint stays while it is inspected (between the guide
  # rails across, between the stop and the entry light screen along the belt).
  usable_area:
    x_mm: [-650, 650]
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
        - [-0.000196, 1.000000, 0.000196, 1286.631000]
        - [1.000000, 0.000196, -0.000246, -87.127000]
        - [-0.000246, 0.000196, -1.000000, 1637.661000]
        - [0.0, 0.0, 0.0, 1.0]

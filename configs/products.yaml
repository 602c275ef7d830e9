# The product catalogue of the mixed line: air-conditioner outdoor units.
# Object frame (cell.md): origin at the top plate's bottom-left corner (front-left,
# seen from above with the front edge at the bottom), x along the width, y along the
# depth towards the back, z up; the body lies at -height_mm <= z <= 0. The corners are
# those of the flat top face, exactly width x depth over the body; the top plate's bend
# (edge_radius_mm) and lip (lip_mm, folded down) overhang the body by the edge radius.
# Features on a side face are placed in that face's (u, v) coordinates, mm:
#   front (y = 0) and back (y = depth): (x, z);  left (x = 0) and right (x = width): (y, z).
# The light screen measures (width_mm, height_mm): no two types may be within its
# tolerance (configs/cell.yaml) of each other.
# Targets: T_object_target puts the target frame on the face, z into the unit, y down;
# T_eih_target is where the inspection camera sees it (rpy_deg [180, 0, 0] = the paper's
# preset "(+/-180, 0, 0) deg": the camera's z along the target's, image rotated 180 deg).

products:
  - name: compact-700
    description: 1-fan split outdoor unit, 2.6 kW (the paper's 700 x 530 mm unit)
    width_mm: 700
    depth_mm: 285
    height_mm: 530
    top_plate:
      lip_mm: 15
      edge_radius_mm: 3
      marks:  # what tells front from back from above
        - {kind: logo, centre_mm: [112, 57], size_mm: [140, 45]}
        - {kind: label, centre_mm: [560, 200], size_mm: [110, 70]}
        - {kind: screw, centre_mm: [25, 265], size_mm: [12, 12]}
        - {kind: screw, centre_mm: [675, 265], size_mm: [12, 12]}
    material: {rgb_min: [0.80, 0.80, 0.78], rgb_max: [0.93, 0.93, 0.91], roughness: [0.35, 0.7], metallic: [0.0, 0.15]}
    fan_grilles:
      - {face: front, centre_mm: [250, -265], diameter_mm: 400}
    side_panel:
      face: right
      valve_cover: {face: right, centre_mm: [140, -400], size_mm: [150, 160]}
    handles:
      - {face: right, centre_mm: [140, -130], size_mm: [120, 40]}
      - {face: left, centre_mm: [140, -150], size_mm: [140, 40]}
    label: {face: front, centre_mm: [560, -95], size_mm: [90, 60]}
    targets:
      - name: front-label
        description: rating label on the front plate (the paper's target)
        T_object_target:
          matrix:
            - [1, 0, 0, 560]
            - [0, 0, 1, 0]
            - [0, -1, 0, -95]
            - [0, 0, 0, 1]
        T_eih_target:
          matrix:
            - [-1, 0, 0, 0]
            - [0, -1, 0, 0]
            - [0, 0, 1, 270]
            - [0, 0, 0, 1]
      - name: valve-nuts
        description: flare nuts of the two refrigerant valves behind the valve cover
        T_object_target: {xyz_mm: [700, 140, -400], rpy_deg: [90, 0, -90]}
        T_eih_target: {xyz_mm: [0, 0, 250], rpy_deg: [180, 0, 0]}

  - name: standard-780
    description: 1-fan split outdoor unit, 3.5 kW
    width_mm: 780
    depth_mm: 300
    height_mm: 570
    top_plate:
      lip_mm: 15
      edge_radius_mm: 3
      marks:  # what tells front from back from above
        - {kind: logo, centre_mm: [125, 60], size_mm: [156, 45]}
        - {kind: label, centre_mm: [624, 210], size_mm: [110, 70]}
        - {kind: screw, centre_mm: [25, 280], size_mm: [12, 12]}
        - {kind: screw, centre_mm: [755, 280], size_mm: [12, 12]}
    material: {rgb_min: [0.80, 0.80, 0.78], rgb_max: [0.93, 0.93, 0.91], roughness: [0.35, 0.7], metallic: [0.0, 0.15]}
    fan_grilles:
      - {face: front, centre_mm: [285, -290], diameter_mm: 440}
    side_panel:
      face: right
      valve_cover: {face: right, centre_mm: [150, -430], size_mm: [160, 170]}
    handles:
      - {face: right, centre_mm: [150, -140], size_mm: [120, 40]}
      - {face: left, centre_mm: [150, -160], size_mm: [140, 40]}
    label: {face: front, centre_mm: [640, -100], size_mm: [90, 60]}
    targets:
      - name: front-label
        description: rating label on the front plate
        T_object_target: {xyz_mm: [640, 0, -100], rpy_deg: [0, 0, -90]}
        T_eih_target: {xyz_mm: [0, 0, 270], rpy_deg: [180, 0, 0]}
      - name: valve-nuts
        description: flare nuts of the two refrigerant valves behind the valve cover
        T_object_target: {xyz_mm: [780, 150, -430], rpy_deg: [90, 0, -90]}
        T_eih_target: {xyz_mm: [0, 0, 250], rpy_deg: [180, 0, 0]}

  - name: medium-860
    description: 1-fan split outdoor unit, 5.0 kW
    width_mm: 860
    depth_mm: 330
    height_mm: 640
    top_plate:
      lip_mm: 18
      edge_radius_mm: 4
      marks:  # what tells front from back from above
        - {kind: logo, centre_mm: [138, 66], size_mm: [172, 45]}
        - {kind: label, centre_mm: [688, 231], size_mm: [110, 70]}
        - {kind: screw, centre_mm: [25, 310], size_mm: [12, 12]}
        - {kind: screw, centre_mm: [835, 310], size_mm: [12, 12]}
    material: {rgb_min: [0.84, 0.83, 0.78], rgb_max: [0.95, 0.94, 0.90], roughness: [0.3, 0.65], metallic: [0.0, 0.1]}
    fan_grilles:
      - {face: front, centre_mm: [320, -330], diameter_mm: 480}
    side_panel:
      face: right
      valve_cover: {face: right, centre_mm: [165, -480], size_mm: [170, 180]}
    handles:
      - {face: right, centre_mm: [165, -150], size_mm: [130, 45]}
      - {face: left, centre_mm: [165, -170], size_mm: [150, 45]}
    label: {face: front, centre_mm: [705, -110], size_mm: [100, 65]}
    targets:
      - name: front-label
        description: rating label on the front plate
        T_object_target: {xyz_mm: [705, 0, -110], rpy_deg: [0, 0, -90]}
        T_eih_target: {xyz_mm: [0, 0, 270], rpy_deg: [180, 0, 0]}
      - name: valve-nuts
        description: flare nuts of the two refrigerant valves behind the valve cover
        T_object_target: {xyz_mm: [860, 165, -480], rpy_deg: [90, 0, -90]}
        T_eih_target: {xyz_mm: [0, 0, 250], rpy_deg: [180, 0, 0]}

  - name: large-955
    description: 1-fan split outdoor unit, 7.1 kW, power cord clamped on the service side
    width_mm: 955
    depth_mm: 396
    height_mm: 700
    top_plate:
      lip_mm: 20
      edge_radius_mm: 4
      marks:  # what tells front from back from above
        - {kind: logo, centre_mm: [153, 79], size_mm: [191, 45]}
        - {kind: label, centre_mm: [764, 277], size_mm: [110, 70]}
        - {kind: screw, centre_mm: [25, 376], size_mm: [12, 12]}
        - {kind: screw, centre_mm: [930, 376], size_mm: [12, 12]}
    material: {rgb_min: [0.86, 0.84, 0.76], rgb_max: [0.96, 0.94, 0.88], roughness: [0.3, 0.6], metallic: [0.0, 0.1]}
    fan_grilles:
      - {face: front, centre_mm: [350, -360], diameter_mm: 520, blades: 4}
    side_panel:
      face: right
      valve_cover: {face: right, centre_mm: [198, -530], size_mm: [180, 200]}
    handles:
      - {face: right, centre_mm: [198, -160], size_mm: [140, 45]}
      - {face: left, centre_mm: [198, -180], size_mm: [160, 45]}
    label: {face: front, centre_mm: [790, -115], size_mm: [100, 70]}
    targets:
      - name: front-label
        description: rating label on the front plate
        T_object_target: {xyz_mm: [790, 0, -115], rpy_deg: [0, 0, -90]}
        T_eih_target: {xyz_mm: [0, 0, 270], rpy_deg: [180, 0, 0]}
      - name: valve-nuts
        description: flare nuts of the two refrigerant valves behind the valve cover
        T_object_target: {xyz_mm: [955, 198, -530], rpy_deg: [90, 0, -90]}
        T_eih_target: {xyz_mm: [0, 0, 250], rpy_deg: [180, 0, 0]}
      - name: power-cord
        description: power cord and its clamp below the valve cover
        T_object_target: {xyz_mm: [955, 80, -660], rpy_deg: [90, 0, -90]}
        T_eih_target: {xyz_mm: [0, 0, 250], rpy_deg: [180, 0, 0]}

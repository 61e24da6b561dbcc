# Asymmetric two targets: the sym2 layout with the left sphere clearly larger
# (1.5x the radius, 2.25x the image area). The larger one should win.
base: sym2
description: >
  sym2 with the left sphere larger (radius 0.9 m against 0.6 m), 13 m ahead and 4 m either side.
seed: 2
targets:
  - {id: left_large,  shape: sphere, radius_m: 0.9, color_rgb: [0, 200, 0], position_ned_m: [13.0, -4.0, -2.5]}
  - {id: right_small, shape: sphere, radius_m: 0.6, color_rgb: [0, 200, 0], position_ned_m: [13.0, 4.0, -2.5]}

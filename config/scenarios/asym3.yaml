# Asymmetric three targets (Fig. 2, last row, here with vision): two spheres placed
# symmetrically and a third next to the left one, so the left group is the stronger option.
base: sym2
description: >
  Two equal spheres 13 m ahead at +-4 m, and a third equal sphere 2.9 m from the left one
  (11.5 m ahead, 6.5 m left). All three are in view from the start; the left pair should win.
seed: 3
targets:
  - {id: left,       shape: sphere, radius_m: 0.6, color_rgb: [0, 200, 0], position_ned_m: [13.0, -4.0, -2.5]}
  - {id: right,      shape: sphere, radius_m: 0.6, color_rgb: [0, 200, 0], position_ned_m: [13.0, 4.0, -2.5]}
  - {id: left_outer, shape: sphere, radius_m: 0.6, color_rgb: [0, 200, 0], position_ned_m: [11.5, -6.5, -2.5]}

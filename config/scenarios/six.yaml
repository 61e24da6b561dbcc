# Six static green targets for sequential navigation (Fig. 5). Two are in view from the start
# (a first decision); the others lie further out and to the sides, so after reaching one the
# vehicle finds the next by turning. Targets vanish once reached (the run calls
# World.mark_reached), so the next decision is between the remaining ones.
description: >
  Six green targets (spheres and cubes of different sizes) spread over a 30 m x 34 m area;
  t1/t2 ahead in view from the start, t3-t6 further out, reachable by turning.
seed: 6
duration_s: 300
camera: {hfov_deg: 90}
targets:
  - {id: t1, shape: sphere, radius_m: 0.6, color_rgb: [0, 200, 0], position_ned_m: [12.0, -3.0, -2.5], vanish_on_reach: true}
  - {id: t2, shape: sphere, radius_m: 0.6, color_rgb: [0, 200, 0], position_ned_m: [14.0, 4.0, -2.5], vanish_on_reach: true}
  - {id: t3, shape: box, size_m: [1.0, 1.0, 1.0], color_rgb: [0, 200, 0], position_ned_m: [22.0, -11.0, -2.5], vanish_on_reach: true}
  - {id: t4, shape: sphere, radius_m: 0.8, color_rgb: [0, 200, 0], position_ned_m: [26.0, 10.0, -3.0], vanish_on_reach: true}
  - {id: t5, shape: box, size_m: [1.2, 1.2, 1.2], color_rgb: [0, 200, 0], position_ned_m: [8.0, -16.0, -2.5], vanish_on_reach: true}
  - {id: t6, shape: sphere, radius_m: 0.7, color_rgb: [0, 200, 0], position_ned_m: [6.0, 18.0, -2.0], vanish_on_reach: true}

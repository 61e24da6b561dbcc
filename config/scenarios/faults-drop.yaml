# sym2 with frame drops: 30 % of the frames lost at random for 15 s, then every 3rd for 10 s.
base: sym2
description: sym2 losing 30 % of frames at random (t = 8-14 s), then every 3rd (14-20 s).
faults:
  - {kind: frame_drop, at_s: 8, duration_s: 6, params: {probability: 0.3}}
  - {kind: frame_drop, at_s: 14, duration_s: 6, params: {every_nth: 3}}

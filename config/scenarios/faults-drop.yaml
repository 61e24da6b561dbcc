# sym2 with frame drops: 30 % of the frames lost at random for 15 s, then every 3rd for 10 s.
base: sym2
description: sym2 losing 30 % of frames at random (t = 18-33 s), then every 3rd (33-43 s).
faults:
  - {kind: frame_drop, at_s: 18, duration_s: 15, params: {probability: 0.3}}
  - {kind: frame_drop, at_s: 33, duration_s: 10, params: {every_nth: 3}}

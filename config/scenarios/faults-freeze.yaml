# sym2 with a camera freeze (no frames at all for 1.5 s) during the approach.
# Fault times are scenario time from SITL start; with the demo, take-off finishes by about 4 s and a target is reached by about 20 s.
base: sym2
description: sym2 with the camera stalled (no frames) for 1.5 s at t = 12 s.
faults:
  - {kind: camera_freeze, at_s: 12, duration_s: 1.5, params: {mode: stall}}

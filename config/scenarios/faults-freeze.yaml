# sym2 with a camera freeze (no frames at all for 1.5 s) during the approach.
# Fault times are scenario time from SITL start; take-off typically finishes by about 15 s.
base: sym2
description: sym2 with the camera stalled (no frames) for 1.5 s at t = 22 s.
faults:
  - {kind: camera_freeze, at_s: 22, duration_s: 1.5, params: {mode: stall}}

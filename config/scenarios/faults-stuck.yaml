# sym2 with a stuck camera: for 2 s the last image keeps arriving at the frame rate with its
# old capture time (new sequence numbers), as from a wedged capture driver.
base: sym2
description: sym2 with the camera stuck on one image (old capture time) for 2 s at t = 12 s.
faults:
  - {kind: camera_freeze, at_s: 12, duration_s: 2.0, params: {mode: stuck}}

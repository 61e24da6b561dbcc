# sym2 with a low-battery event at t = 12 s.
base: sym2
description: sym2 with the battery dropping to a low level at t = 12 s.
faults:
  - {kind: low_battery, at_s: 12}

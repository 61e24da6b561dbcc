# sym2 with a pilot mode switch away from offboard/guided at t = 12 s: the product must stop
# commanding and not take control back on its own.
base: sym2
description: sym2 with a pilot mode switch out of offboard/guided at t = 12 s.
faults:
  - {kind: mode_switch, at_s: 12}

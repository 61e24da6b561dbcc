# sym2 with a 2 s MAVLink link loss (both directions) mid-approach; the offboard-loss
# failsafe should fire. Vehicle-fault params are validated by the vehicle side.
base: sym2
description: sym2 with the MAVLink link lost for 2 s at t = 12 s.
faults:
  - {kind: link_loss, at_s: 12, duration_s: 2.0}

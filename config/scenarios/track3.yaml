# Three moving quadrotor-like targets (Fig. 6), for the optical-flow stage: small dark flat
# boxes 1 m above the vehicle's altitude, seen against the sky. Phases (scenario time):
#   0-20 s   hover in a line formation 8 m ahead, 1 m apart (time for take-off)
#   20-40 s  speed up and fly north together, 0.75 m/s at 40 s (formation)
#   40-55 s  c leaves: climbs 2 m and breaks off to the east; a and b keep flying north
#   55-80 s  a and b separate: a to the north-west, b to the north-east; c hovers far east
#   80 s on  each hovers at its last position
# Equal velocities at shared knots keep the formation exact.
description: >
  Three dark 0.8 m x 0.8 m x 0.3 m quadrotor-like boxes fly in formation ahead of the vehicle,
  then one leaves, then the other two separate.
seed: 7
duration_s: 150
targets:
  - id: a
    shape: box
    size_m: [0.8, 0.8, 0.3]
    color_rgb: [35, 35, 40]
    position_ned_m: [8.0, -1.0, -3.5]
    trajectory:
      kind: waypoints
      waypoints:
        - {t_s: 0,  offset_ned_m: [0.0, 0.0, 0.0]}
        - {t_s: 20, offset_ned_m: [0.0, 0.0, 0.0], velocity_ned_m_s: [0.0, 0.0, 0.0]}
        - {t_s: 40, offset_ned_m: [10.0, 0.0, 0.0], velocity_ned_m_s: [0.75, 0.0, 0.0]}
        - {t_s: 55, offset_ned_m: [21.25, 0.0, 0.0], velocity_ned_m_s: [0.75, 0.0, 0.0]}
        - {t_s: 80, offset_ned_m: [36.0, -10.0, 0.0]}
  - id: b
    shape: box
    size_m: [0.8, 0.8, 0.3]
    color_rgb: [35, 35, 40]
    position_ned_m: [8.0, 0.0, -3.5]
    trajectory:
      kind: waypoints
      waypoints:
        - {t_s: 0,  offset_ned_m: [0.0, 0.0, 0.0]}
        - {t_s: 20, offset_ned_m: [0.0, 0.0, 0.0], velocity_ned_m_s: [0.0, 0.0, 0.0]}
        - {t_s: 40, offset_ned_m: [10.0, 0.0, 0.0], velocity_ned_m_s: [0.75, 0.0, 0.0]}
        - {t_s: 55, offset_ned_m: [21.25, 0.0, 0.0], velocity_ned_m_s: [0.75, 0.0, 0.0]}
        - {t_s: 80, offset_ned_m: [38.0, 9.0, 0.0]}
  - id: c
    shape: box
    size_m: [0.8, 0.8, 0.3]
    color_rgb: [35, 35, 40]
    position_ned_m: [8.0, 1.0, -3.5]
    trajectory:
      kind: waypoints
      waypoints:
        - {t_s: 0,  offset_ned_m: [0.0, 0.0, 0.0]}
        - {t_s: 20, offset_ned_m: [0.0, 0.0, 0.0], velocity_ned_m_s: [0.0, 0.0, 0.0]}
        - {t_s: 40, offset_ned_m: [10.0, 0.0, 0.0], velocity_ned_m_s: [0.75, 0.0, 0.0]}
        - {t_s: 55, offset_ned_m: [18.0, 12.0, -2.0]}
        - {t_s: 80, offset_ned_m: [20.0, 28.0, -2.0]}

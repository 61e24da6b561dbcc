# sym2 without GPS: an indoor vehicle holding position on vision / motion capture. The autopilot
# sends LOCAL_POSITION_NED but no GPS_RAW_INT, GLOBAL_POSITION_INT or HOME_POSITION, and its
# SYS_STATUS has no GPS bit (computer-vision position instead), as a real PX4 / ArduPilot with
# external vision and no GPS. The companion flies it with `link.position_source: local` (the
# mission profile sets it).
base: sym2
description: >
  sym2 without GPS: local position only (vision / motion capture), no global position and no
  home position from the autopilot.
vehicle:
  gps: false

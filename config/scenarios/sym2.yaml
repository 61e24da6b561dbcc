# Symmetric two targets: the paper's hardware experiment and Fig. 4.
# Two equal green spheres, mirror images about the start heading (north), both inside the
# 90 deg FOV from the take-off point; the vehicle has to break the symmetry on its own.
description: >
  Two equal green spheres 13 m ahead, 4 m either side of the start heading, at flight altitude
  (2.5 m). Both are in view from the start (+-17 deg off the axis).
seed: 1
duration_s: 120
autopilot: px4
vehicle:
  start_ned_m: [0.0, 0.0, 0.0]
  start_yaw_deg: 0.0
  wind_ned_m_s: [0.0, 0.0, 0.0]
  velocity_noise_m_s: 0.02
  battery_capacity_s: 900
camera:
  width_px: 256
  height_px: 144
  hfov_deg: 90
  rate_hz: 15
  mount_pitch_deg: 0
  jpeg_quality: 90
targets:
  - {id: left,  shape: sphere, radius_m: 0.6, color_rgb: [0, 200, 0], position_ned_m: [13.0, -4.0, -2.5]}
  - {id: right, shape: sphere, radius_m: 0.6, color_rgb: [0, 200, 0], position_ned_m: [13.0, 4.0, -2.5]}

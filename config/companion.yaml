# The neuromorphic companion: service configuration.
#
# Check a file with `companion config check FILE`; run with `companion run --config FILE`.
# Every key is optional (the value shown is the default); an unknown key, a wrong type or a value
# out of range is an error that names the file, the key and what is allowed, and the service
# then does not start (so nothing is armed). Units are in the key names (_s, _m, _m_s, _deg,
# _hz, _px). These defaults work against the SITL (`python -m sitl ...`) on this machine.

camera:                       # where frames come from (companion.camera)
  kind: mjpeg                 # device | gstreamer | url | mjpeg | file | replay
  url: "http://127.0.0.1:5600/stream.mjpg"   # mjpeg: the SITL camera (instance N: port 5600+N)
  width_px: 256               # expected frame size; other sizes are resized. Must equal
  height_px: 144              #   controller.evidence_width x controller.evidence_height
  stall_timeout_s: 1.0        # recv() reports a stalled camera after this long without a frame
  max_frame_pixels: 8294400   # mjpeg: a part whose JPEG header declares more pixels (width x
                              #   height; 3840 x 2160) is dropped before decoding
  open_timeout_s: 5.0         # deadline for opening the camera at startup
  reconnect:                  # bounded back-off between reconnection attempts
    initial_delay_s: 0.2
    max_delay_s: 5.0
    factor: 2.0
    max_attempts: null        # null: retry forever

evidence:                     # frame -> per-pixel target evidence (companion.evidence)
  kind: hsv                   # hsv (colour mask) | flow (optical-flow residual) | a plugin
  hue_ranges_deg: [[90, 150]] # green; [lo, hi] in degrees 0..360, lo > hi wraps (red: [340, 20])
  saturation_min: 0.35        # 0..1
  saturation_max: 1.0
  value_min: 0.2              # 0..1
  value_max: 1.0
  output: binary              # binary (0/1) | soft (linear ramps at the edges)
  soft_hue_deg: 10.0          # soft: ramp width outside each hue edge
  soft_sv: 0.1                # soft: ramp width below the S and V floors
  open_px: 0                  # morphological opening kernel (removes specks), 0 = off
  close_px: 0                 # morphological closing kernel (fills holes), 0 = off

controller:                   # evidence -> neural decision dynamics -> command (companion.controller)
  evidence_height: 144        # evidence map rows (= camera.height_px)
  evidence_width: 256         # evidence map columns (= camera.width_px)
  rows: 36                    # neuron grid rows (one neuron per downsampled pixel)
  cols: 64                    # neuron grid columns
  camera_model: pinhole       # pinhole | equiangular
  hfov_deg: 90.0              # camera horizontal field of view; also used for target suppression
  vfov_deg: null              # null: square pixels
  mount_pitch_deg: 0.0        # camera tilt above body forward, + up
  evidence_cells: equal_angle # equal_angle: evidence per equal-angle cell (solid-angle weighted) | pixels
  c: 8.0                      # saturation bound x population size (neural time scale)
  alpha: 6.0                  # sigmoid slope
  gain_mode: adaptive         # adaptive | fixed
  alpha_eff: 6.0              # adaptive: effective two-option slope (> 2)
  evidence_gain: 1.0          # fixed: evidence gain
  gain_min: 0.1               # adaptive: gain limits
  gain_max: 100.0
  kappa: 2.0                  # virtual widening of the rays' angles (1 = the paper's geometry)
  kappa_vertical: 3.0         # widening along the image's vertical (null = kappa: isotropic)
  dt: 0.25                    # Euler step, model time units
  substeps: 3                 # neural sub-steps per frame
  noise_sigma: 1.0e-4         # state noise per sub-step: breaks exact ties (0 = none)
  noise_seed: null            # null: seeded by the OS
  threshold_mode: background  # background (adaptive) | centre (the paper's literal rule)
  evidence_floor: 0.02        # population evidence at or below this is background
  threshold_margin: 0.02      # threshold = background x (1 + margin)
  threshold_sigmas: 3.0       # ... and at least background mean + this many std (state noise)
  min_option_share: 0.05      # minimum share of active neurons that makes an option
  speed_m_s: 1.0              # commanded speed when flying toward the choice
  undecided_speed_factor: 1.0 # speed multiplier while undecided
  vertical: true              # command the down component too
  yaw_kp: 1.5                 # yaw PD on the chosen azimuth, (deg/s)/deg
  yaw_kd: 0.05
  yaw_rate_limit_deg_s: 60.0  # the controller's own yaw limit (the safety envelope still applies)
  dropout_hold_s: 1.0         # hold the neural state this long through frames without evidence
  decision:
    indecision_threshold: 0.0 # indecision when Re(lambda)/rate_ref rises above this
    commitment_threshold: 0.002  # commitment when it falls below minus this (hysteresis)
    single_option_s: 0.2      # a lone option commits after this long even if the spike has not ended
    reopen_updates: 3         # after a commitment, undecided again only after this many updates
                              #   in a row with two or more options (against flicker)
    memory_s: 1.0             # a pending indecision survives evidence dropouts this long (s)
    commit_share: 0.8         # commit only when the leading option holds this share of the activity
    commit_margin: 0.6        # ... and leads the next one by this share
    reversal_s: 0.2           # another option leading like that for this long after a commitment: Reversal
    match_deg: 20.0           # after a commitment the chosen option is followed as the option
                              #   nearest its last bearing, within this angle (deg)

link:                         # MAVSDK (in process) to the autopilot
  address: "udpin://127.0.0.1:14540"   # listen for the vehicle (PX4 SITL convention; overridden
                              #   by `companion run --link URL`, else by $COMPANION_LINK). Others:
                              #   serial:///dev/ttyAMA0:921600, tcpout://HOST:PORT, udpout://HOST:PORT
                              #   (NOT udp://: in MAVSDK that means outgoing)
  connect_timeout_s: 10.0     # deadline for the first autopilot heartbeat at startup
  health_timeout_s: 60.0      # deadline for position/home/pre-arm health before arming
  command_timeout_s: 5.0      # deadline of each command (mode changes, land, params...)
  arm_timeout_s: 60.0         # arming is retried (ArduPilot's EKF settles late) until this
  takeoff_altitude_m: 5.0     # default `companion takeoff` altitude above home
  takeoff_timeout_s: 30.0     # deadline to be airborne at 90 % of the takeoff altitude
  offboard_prestream_s: 1.5   # setpoints streamed before the switch to OFFBOARD/GUIDED (> 1 s)
  mode_confirm_timeout_s: 3.0 # the heartbeat must show OFFBOARD/GUIDED within this after start
  telemetry_rate_hz: 20.0     # requested rate of position and attitude
  telemetry_slow_rate_hz: 2.0 # requested rate of in-air, battery, home, health
  position_source: global     # global: GPS (GLOBAL_POSITION_INT from HOME_POSITION); local: GPS-denied,
                              #   LOCAL_POSITION_NED (vision/mocap/flow) from where it armed; arms
                              #   without a fix or home (docs/configuration.md, GPS-denied flight)
  require_home: true          # refuse to arm without a home position (the geofence needs it)
  dry_run: false              # true: compute and log setpoints, never arm or send anything that
                              #   commands the vehicle (bench tests, props off; `run --dry-run`)
  audit:                      # the autopilot's own failsafes, checked before arming
    enabled: true
    px4_max_offboard_loss_s: 2.0                # COM_OF_LOSS_T must be in (0, this]
    px4_allowed_offboard_loss_actions: [0, 1, 2, 3, 4, 5]   # allowed COM_OBL_RC_ACT values
    px4_require_stick_override: false          # require COM_RC_OVERRIDE bit 1 (sticks win)
    ardupilot_max_guided_timeout_s: 3.0        # GUID_TIMEOUT must be in (0, this]
    ardupilot_require_fence: false             # require FENCE_ENABLE = 1, FENCE_RADIUS >= ours
    ardupilot_allowed_gcs_failsafe: [0, 1, 3, 4, 5, 6, 7]   # allowed FS_GCS_ENABLE values
    max_return_altitude_m: 30.0                # RTL_RETURN_ALT / RTL_ALT at most this (the ceiling)
  # Only the autopilot is believed (docs/threat-model.md). MAVSDK connects to a filtering relay
  # on a private loopback port; the relay opens `address` (udpin/udpout/tcpout; serial and tcpin
  # are point to point and not relayed) and locks onto the autopilot's source.
  relay: true                 # false: MAVSDK opens `address` itself (anyone on it is believed)
  allowed_source: null        # udpin: null locks onto the first autopilot heartbeat heard;
                              #   HOST:PORT believes only that source (e.g. 127.0.0.1:14580)
  signing:                    # MAVLink 2 signing (off while key_file is null)
    key_file: null            # 64 hex digits, owner-only (0600); `companion signing keygen`,
                              #   then `companion signing provision --config FILE`
    timestamp_file: null      # persisted signing timestamp; null: <key_file>.timestamp
    allow_unsigned: [RADIO_STATUS, RADIO]   # accepted unsigned (a telemetry radio cannot sign)
    link_id: 0                # our link id in signatures

loop:
  setpoint_rate_hz: 20.0      # fixed setpoint rate, independent of the camera rate

freshness:                    # the end-to-end deadline: frame capture -> setpoint
  deadline_s: 0.3             # a command from an older frame becomes zero velocity at once
  telemetry_deadline_s: 1.0   # telemetry older than this also means zero velocity
  hold_after_s: 1.0           # stale this long: leave offboard and hold
  escalate_after_s: 10.0      # holding this long (still stale, nobody took over): escalate
  escalate_to: land           # land | return

safety:                       # the envelope on every setpoint, enforced from telemetry
  max_speed_m_s: 3.0          # horizontal speed limit
  max_vertical_speed_m_s: 1.0
  max_yaw_rate_deg_s: 45.0
  altitude_floor_m: 2.0       # height above home; below it the vehicle climbs back
  altitude_ceiling_m: 30.0    # above it the vehicle descends back
  geofence_radius_m: 50.0     # horizontal distance from home; outside it the vehicle comes back
  recovery_speed_m_s: 0.5     # speed of those corrections

behaviour:
  reached_share: 0.5          # a target is reached when this share of the view is target
  stop_s: 1.0                 # then stop for this long,
  turn_away_deg: 90.0         # turn away this far
  turn_rate_deg_s: 30.0       # at this rate,
  on_reached: next            # and: next (seek the next target) | hold | land
  move_off_m: 2.5             # after the turn, fly forward until this far from the reached target
  move_off_speed_m_s: 1.0     # at this speed (forward, where the camera looks)
  suppression:                # the reached target is hidden by where it is (estimated at arrival)
    duration_s: 30.0
    half_width_deg: 30.0      # without a position fix: the yaw sector hidden around its bearing
    radius_m: 1.5             # the disc hidden around its estimated position (all of it from inside)
    ahead_m: 1.0              # the target is taken to be this far ahead of the vehicle at arrival
  evidence_loss:
    memory_s: 1.0             # no evidence for up to this long: keep the model's own output
    action: search            # then: search (turn in place) | hover (wait; strands `next`)
    search_yaw_rate_deg_s: 15.0

recorder:                     # the flight log (MCAP, opens in Foxglove)
  enabled: true
  directory: logs             # each run writes logs/flight-<UTC time>/
  segment_s: 60.0             # a new MCAP segment this often
  flush_interval_s: 1.0       # a killed process loses at most about this much
  queue_size: 512             # messages waiting for the writer; when full, new ones are dropped
  image_max_width_px: 256     # frames are reduced to this width before JPEG
  image_every_n: 1            # log every n-th frame (replay needs every frame)
  jpeg_quality: 90
  compression: zstd           # zstd | lz4 | none
  chunk_size_bytes: 262144

control_socket:               # how `companion arm/takeoff/start/stop/land/status` reach the service
  enabled: true
  path: /run/companion/control.sock   # systemd's RuntimeDirectory=companion creates /run/companion
  mode: "0660"                # user and group only (world bits are refused)
  max_clients: 1000           # more connections are refused (lowered to fit the open-file limit)
  idle_timeout_s: 30.0        # a connection that sends no request for this long is closed
  driver_lease_s: 10.0        # the driving client's lease ends this long after its last command
  max_requests_per_s: 200.0   # status (and bad) requests over all clients; driving ones never wait

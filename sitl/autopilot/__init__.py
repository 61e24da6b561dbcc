"""The simulated autopilot: MAVLink 2 over UDP, PX4 and ArduCopter flavours.

- :mod:`sitl.autopilot.vehicle`: ``SimulatedAutopilot``: modes, arming, guidance, failsafes
- :mod:`sitl.autopilot.protocol`: incoming messages (commands, setpoints, parameters, streams)
- :mod:`sitl.autopilot.messages`: outgoing telemetry messages
- :mod:`sitl.autopilot.link`: :class:`MavlinkEndpoint`, the UDP transport (with link-loss switch)
- :mod:`sitl.autopilot.px4`, :mod:`sitl.autopilot.ardupilot`: the flavours
- :mod:`sitl.autopilot.params`, :mod:`sitl.autopilot.modes`, :mod:`sitl.autopilot.setpoints`,
  :mod:`sitl.autopilot.telemetry`: parameters, mode tables, setpoint decoding, telemetry
"""

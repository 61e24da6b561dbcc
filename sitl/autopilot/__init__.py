"""The simulated autopilot: MAVLink 2 over UDP, PX4 and ArduCopter flavours.

- :mod:`sitl.autopilot.vehicle`: :class:`SimulatedAutopilot`, modes/arming/setpoints/failsafes
- :mod:`sitl.autopilot.link`: :class:`MavlinkEndpoint`, the UDP transport (with link-loss switch)
- :mod:`sitl.autopilot.px4`, :mod:`sitl.autopilot.ardupilot`: the flavours
- :mod:`sitl.autopilot.params`, :mod:`sitl.autopilot.modes`, :mod:`sitl.autopilot.setpoints`,
  :mod:`sitl.autopilot.telemetry`: parameters, mode tables, setpoint decoding, telemetry
"""

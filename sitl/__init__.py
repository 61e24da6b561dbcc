"""The simulated vehicle side: a MAVLink autopilot (PX4 or ArduCopter flavour) over UDP on
loopback, multirotor dynamics, a world of targets, a synthetic camera, faults and ground truth.

``sitl`` never imports ``companion`` (and the reverse): they meet only over MAVLink and the
camera stream. Run it with ``python -m sitl`` or ``companion sitl``.
"""

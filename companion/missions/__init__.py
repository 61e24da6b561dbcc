"""Missions end to end: the demo flight, the paper's scenarios in SITL, Monte-Carlo repeats.

The product meets the SITL only as it meets a real drone: over MAVLink and the camera stream.
:mod:`.sitl_process` starts ``python -m sitl`` as a subprocess on free loopback ports and reads
its ready line; :mod:`.truth` reads its ground-truth file (without importing ``sitl``);
:mod:`.mission` flies one mission with the in-process service; :mod:`.summary` turns truth and
the service's record into the summary that ``companion demo`` prints; :mod:`.montecarlo`
repeats a scenario over seeds in parallel.
"""

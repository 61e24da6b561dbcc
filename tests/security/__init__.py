"""Bounded inputs and least privilege: the control socket, config files, camera frames, the unit."""

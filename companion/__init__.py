"""The neuromorphic companion: camera -> evidence -> neural decision dynamics -> MAVSDK offboard."""

__version__ = "0.1.0"

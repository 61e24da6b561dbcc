"""The autopilot's parameters and their MAVLink PARAM_VALUE encoding.

PX4 sends integer parameters *bytewise* (the int32's four bytes reinterpreted as the float
field); ArduPilot *casts* them to float. MAVSDK decodes by autopilot type, so each flavour uses
its own encoding. Names are at most 16 characters (the MAVLink ``param_id`` field).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import Enum

from pymavlink.dialects.v20 import ardupilotmega as mavlink


class ParamEncoding(Enum):
    BYTEWISE = "bytewise"  # PX4
    CAST = "cast"  # ArduPilot


INT_TYPES = frozenset(
    {
        mavlink.MAV_PARAM_TYPE_UINT8,
        mavlink.MAV_PARAM_TYPE_INT8,
        mavlink.MAV_PARAM_TYPE_UINT16,
        mavlink.MAV_PARAM_TYPE_INT16,
        mavlink.MAV_PARAM_TYPE_UINT32,
        mavlink.MAV_PARAM_TYPE_INT32,
    }
)
_INT_RANGES = {
    mavlink.MAV_PARAM_TYPE_UINT8: (0, 255),
    mavlink.MAV_PARAM_TYPE_INT8: (-128, 127),
    mavlink.MAV_PARAM_TYPE_UINT16: (0, 65535),
    mavlink.MAV_PARAM_TYPE_INT16: (-32768, 32767),
    mavlink.MAV_PARAM_TYPE_UINT32: (0, 2**32 - 1),
    mavlink.MAV_PARAM_TYPE_INT32: (-(2**31), 2**31 - 1),
}


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: its name, MAV_PARAM_TYPE, default, and what it means (for docs)."""

    name: str
    param_type: int
    default: float
    description: str = ""

    def __post_init__(self) -> None:
        if not 0 < len(self.name) <= 16:
            raise ValueError(f"parameter name {self.name!r} must be 1-16 characters")
        if self.param_type not in INT_TYPES and self.param_type != mavlink.MAV_PARAM_TYPE_REAL32:
            raise ValueError(f"parameter {self.name}: unsupported type {self.param_type}")


def int_param(
    name: str, default: int, description: str = "", param_type: int = mavlink.MAV_PARAM_TYPE_INT32
) -> ParamSpec:
    return ParamSpec(name, param_type, float(default), description)


def float_param(name: str, default: float, description: str = "") -> ParamSpec:
    return ParamSpec(name, mavlink.MAV_PARAM_TYPE_REAL32, float(default), description)


class ParamStore:
    """Current parameter values, in a fixed order (the PARAM_VALUE index)."""

    def __init__(self, specs: tuple[ParamSpec, ...], encoding: ParamEncoding) -> None:
        names = [s.name for s in specs]
        if len(set(names)) != len(names):
            raise ValueError("duplicate parameter names")
        self._specs = specs
        self._index = {s.name: i for i, s in enumerate(specs)}
        self._values = [s.default for s in specs]
        self.encoding = encoding

    def __len__(self) -> int:
        return len(self._specs)

    def __contains__(self, name: str) -> bool:
        return name in self._index

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self._specs)

    def get(self, name: str) -> float:
        """Current value (ints as integral floats). Raises KeyError for an unknown name."""
        return self._values[self._index[name]]

    def get_int(self, name: str) -> int:
        return int(self.get(name))

    def index_of(self, name: str) -> int:
        return self._index[name]

    def spec(self, index: int) -> ParamSpec:
        return self._specs[index]

    def set(self, name: str, value: float) -> float:
        """Set a value (rounded and range-checked for integer types). Returns the stored value."""
        i = self._index[name]
        spec = self._specs[i]
        if not math.isfinite(value):
            raise ValueError(f"parameter {name}: value must be finite, got {value!r}")
        if spec.param_type in INT_TYPES:
            lo, hi = _INT_RANGES[spec.param_type]
            iv = int(round(value))
            if not lo <= iv <= hi:
                raise ValueError(f"parameter {name}: {iv} outside [{lo}, {hi}]")
            value = float(iv)
        else:
            value = float(struct.unpack("<f", struct.pack("<f", value))[0])
        self._values[i] = value
        return value

    def encode(self, name: str) -> float:
        """The float that goes into PARAM_VALUE.param_value for this parameter."""
        i = self._index[name]
        spec, value = self._specs[i], self._values[i]
        if spec.param_type in INT_TYPES and self.encoding is ParamEncoding.BYTEWISE:
            return bytewise_int_to_float(int(value), spec.param_type)
        return value

    def decode(self, name: str, wire_value: float, wire_type: int) -> float:
        """The value a PARAM_SET carries, decoded with this flavour's encoding."""
        spec = self._specs[self._index[name]]
        if (
            spec.param_type in INT_TYPES
            and self.encoding is ParamEncoding.BYTEWISE
            and wire_type in INT_TYPES
        ):
            return float(bytewise_float_to_int(wire_value, wire_type))
        return float(wire_value)


def bytewise_int_to_float(value: int, param_type: int) -> float:
    """Pack an integer's bytes (little-endian, zero-padded to 4) into a float32's bytes."""
    fmt = {
        mavlink.MAV_PARAM_TYPE_UINT8: "<B3x",
        mavlink.MAV_PARAM_TYPE_INT8: "<b3x",
        mavlink.MAV_PARAM_TYPE_UINT16: "<H2x",
        mavlink.MAV_PARAM_TYPE_INT16: "<h2x",
        mavlink.MAV_PARAM_TYPE_UINT32: "<I",
        mavlink.MAV_PARAM_TYPE_INT32: "<i",
    }[param_type]
    return struct.unpack("<f", struct.pack(fmt, value))[0]


def bytewise_float_to_int(value: float, param_type: int) -> int:
    raw = struct.pack("<f", value)
    fmt = {
        mavlink.MAV_PARAM_TYPE_UINT8: "<B",
        mavlink.MAV_PARAM_TYPE_INT8: "<b",
        mavlink.MAV_PARAM_TYPE_UINT16: "<H",
        mavlink.MAV_PARAM_TYPE_INT16: "<h",
        mavlink.MAV_PARAM_TYPE_UINT32: "<I",
        mavlink.MAV_PARAM_TYPE_INT32: "<i",
    }[param_type]
    return struct.unpack(fmt, raw[: struct.calcsize(fmt)])[0]

"""How a camera source obtained its frames' capture times, and clock mapping helpers.

``Frame.t_capture_s`` is always wall-clock seconds (``time.time()``), the clock the freshness
deadline (:class:`companion.safety.FreshnessMonitor`) compares with. Sources read other clocks:

- V4L2 drivers stamp buffers with ``CLOCK_MONOTONIC`` (OpenCV's ``CAP_PROP_POS_MSEC`` on the V4L2
  backend returns that buffer timestamp in milliseconds),
- libcamera's ``SensorTimestamp`` is nanoseconds of ``CLOCK_BOOTTIME`` (equal to
  ``CLOCK_MONOTONIC`` on a machine that never suspends),
- RTCP sender reports map a stream's RTP timestamps to the sender's NTP wall clock.

:func:`monotonic_to_wall_s` maps a monotonic stamp to the wall clock through one pair of
readings taken now, so a wall-clock step (NTP) between capture and mapping cannot change a
frame's age.
"""

from __future__ import annotations

import enum
import math
import time


class CaptureTimeSource(enum.Enum):
    """Where a frame's ``t_capture_s`` came from, best first."""

    SENSOR = "sensor"
    """The sensor's start-of-exposure time (libcamera ``SensorTimestamp``)."""
    DRIVER = "driver"
    """The capture driver's buffer timestamp (V4L2 ``CLOCK_MONOTONIC``, at the end of the
    frame's DMA: exposure and readout happened before it)."""
    RTCP = "rtcp"
    """The RTP timestamp mapped to the sender's wall clock by an RTCP sender report (the
    sender's clock must be synchronised with ours)."""
    SENDER = "sender"
    """A capture time the sender wrote into the stream (MJPEG ``X-Capture-Time`` header)."""
    RECORDED = "recorded"
    """The capture time recorded in a flight log."""
    ARRIVAL = "arrival"
    """When the frame's first byte arrived (network streams: decoder buffering excluded), or
    when the frame was read (files): latency before that is invisible."""
    DELIVERY = "delivery"
    """When the frame was handed to the consumer (re-stamped replay)."""

    @property
    def description(self) -> str:
        return _DESCRIPTIONS[self]


_DESCRIPTIONS = {
    CaptureTimeSource.SENSOR: "sensor timestamp (start of exposure)",
    CaptureTimeSource.DRIVER: "driver buffer timestamp",
    CaptureTimeSource.RTCP: "RTP timestamp via RTCP sender report (sender's clock)",
    CaptureTimeSource.SENDER: "sender's capture-time header",
    CaptureTimeSource.RECORDED: "recorded capture time",
    CaptureTimeSource.ARRIVAL: "arrival time (upstream latency not visible)",
    CaptureTimeSource.DELIVERY: "delivery time (re-stamped)",
}

BOOTTIME_CLOCK: int = getattr(time, "CLOCK_BOOTTIME", time.CLOCK_MONOTONIC)
"""The clock of libcamera's SensorTimestamp (CLOCK_BOOTTIME where the platform has it)."""

NTP_UNIX_OFFSET_S = 2208988800
"""Seconds from the NTP epoch (1900) to the Unix epoch (1970)."""


def monotonic_to_wall_s(t_clock_s: float, clock_id: int = time.CLOCK_MONOTONIC) -> float:
    """Wall-clock time (``time.time()`` seconds) of ``t_clock_s`` read on ``clock_id``."""
    now_clock = time.clock_gettime(clock_id)
    now_wall = time.time()
    return now_wall - (now_clock - t_clock_s)


def plausible_age_s(age_s: float, max_age_s: float) -> bool:
    """True when ``age_s`` (now minus a mapped capture time) can be a real frame's age: not more
    than 50 ms in the future, not older than ``max_age_s``. A stamp outside that is on another
    clock than the one assumed (a driver stamping with ``CLOCK_REALTIME``, an unsynchronised
    sender), and the caller falls back to arrival time, saying so."""
    return math.isfinite(age_s) and -0.05 <= age_s <= max_age_s


def ntp_to_unix_s(ntp_msw: int, ntp_lsw: int) -> float:
    """Unix seconds of a 64-bit NTP timestamp (seconds since 1900 and a 32-bit fraction)."""
    return ntp_msw - NTP_UNIX_OFFSET_S + ntp_lsw / 2**32


def unix_to_ntp(t_s: float) -> tuple[int, int]:
    """The 64-bit NTP timestamp (msw, lsw) of Unix seconds ``t_s``."""
    ntp = t_s + NTP_UNIX_OFFSET_S
    msw = int(ntp)
    lsw = min(int((ntp - msw) * 2**32), 2**32 - 1)
    return msw & 0xFFFFFFFF, lsw


__all__ = [
    "BOOTTIME_CLOCK",
    "CaptureTimeSource",
    "monotonic_to_wall_s",
    "ntp_to_unix_s",
    "plausible_age_s",
    "unix_to_ntp",
]


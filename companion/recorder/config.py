"""Flight-recorder configuration."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class RecorderConfig(BaseModel):
    """How the flight log is written.

    The log is a directory of MCAP segments; a new segment starts every ``segment_s`` seconds,
    and the open segment is flushed (its chunk closed and written) every ``flush_interval_s``, so
    a killed process loses at most about ``flush_interval_s`` of data.
    ``queue_size``: messages waiting for the writer thread; when full, new messages are dropped
    (and counted), never waited for. Images wider than ``image_max_width_px`` are reduced
    (INTER_AREA) before JPEG encoding at ``jpeg_quality``.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    enabled: bool = True
    directory: str = Field("logs", min_length=1, description="parent directory of run logs")
    segment_s: float = Field(60.0, ge=1.0, le=3600.0)
    flush_interval_s: float = Field(1.0, ge=0.05, le=60.0)
    queue_size: int = Field(512, ge=8, le=100_000)
    image_max_width_px: int = Field(256, ge=16, le=8192)
    image_every_n: int = Field(
        1, ge=1, le=1000,
        description="the service logs every n-th processed frame (1: all, needed for exact replay)",
    )
    jpeg_quality: int = Field(90, ge=10, le=100)
    compression: Literal["zstd", "lz4", "none"] = "zstd"
    chunk_size_bytes: int = Field(256 * 1024, ge=4096, le=64 * 1024 * 1024)

"""Fixtures of the io tests: a small video file, a recorded flight log, an MJPEG server."""

from __future__ import annotations

import contextlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from companion.camera.fakes import MjpegServerOptions, serve_mjpeg
from companion.recorder import FlightRecorder, RecorderConfig, channels
from tests.io.camera_fakes import fake_picamera2, fake_v4l2  # noqa: F401 (fixtures)
from tests.io.scenes import H_PX, W_PX, scene_frame

N_VIDEO_FRAMES = 12

# OpenBLAS threads spinning on this shared 2-core machine make a 36x144 @ 144x256 product
# ~50x slower (12 ms instead of 0.2 ms); the controller's downsampling is such a product.
with contextlib.suppress(ImportError):
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1, user_api="blas")


def numbered_image(seq: int) -> np.ndarray:
    """A 128 x 72 image whose green level encodes ``seq`` (survives JPEG)."""
    image = np.zeros((H_PX, W_PX, 3), np.uint8)
    image[..., 1] = (seq * 10) % 250
    return image


@pytest.fixture
def video_file(tmp_path: Path) -> Path:
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 60.0, (W_PX, H_PX))
    assert writer.isOpened()
    for i in range(N_VIDEO_FRAMES):
        writer.write(numbered_image(i))
    writer.release()
    return path


@pytest.fixture
def recorded_log(tmp_path: Path) -> Path:
    path = tmp_path / "log"
    rec = FlightRecorder.open(path, RecorderConfig(flush_interval_s=0.05))
    for i in range(N_VIDEO_FRAMES):
        frame = scene_frame(i)
        rec.log_image(channels.IMAGE, frame.t_capture_s, frame.image_bgr, seq=frame.seq * 2,
                      t_capture_s=frame.t_capture_s)
    rec.close()
    assert rec.stats().dropped == 0
    return path


@pytest.fixture
async def mjpeg_server():
    async with serve_mjpeg(numbered_image, MjpegServerOptions(fps_hz=200.0)) as server:
        yield server

"""OpenCVSource specifics: the FFmpeg URL path on a loopback MJPEG stream, GStreamer detection,
device errors, and camera config validation."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from companion.camera import ReconnectConfig, open_camera, parse_camera_config
from companion.camera.fakes import MjpegServerOptions, serve_mjpeg
from companion.camera.opencv import gstreamer_available, opencv_backend_status
from companion.errors import CameraOpenError
from tests.io.conftest import N_VIDEO_FRAMES, numbered_image


async def test_ffmpeg_url_source_reads_an_mjpeg_stream():
    async with serve_mjpeg(numbered_image, MjpegServerOptions(fps_hz=60)) as server:
        cfg = parse_camera_config({"kind": "url", "url": server.url, "open_timeout_s": 10})
        async with open_camera(cfg) as source:
            a = await source.recv()
            b = await source.recv()
    assert b.seq > a.seq
    assert a.image_bgr.shape == (72, 128, 3)


def test_backend_status_is_parsed_from_the_build_information():
    status = opencv_backend_status()
    assert "FFMPEG" in status
    assert gstreamer_available() == status.get("GStreamer", False)


@pytest.mark.skipif(gstreamer_available(), reason="this OpenCV has GStreamer")
async def test_gstreamer_without_support_says_what_to_do():
    source = open_camera(parse_camera_config({"kind": "gstreamer", "pipeline": "x ! appsink"}))
    with pytest.raises(CameraOpenError, match="built without GStreamer.*kind 'device'"):
        await source.open()


async def test_missing_device_node_is_an_open_error():
    source = open_camera(parse_camera_config({"kind": "device", "device": "/dev/no-video-99"}))
    with pytest.raises(CameraOpenError, match="no such device node"):
        await source.open()


def test_reconnect_back_off_is_exponential_and_bounded():
    r = ReconnectConfig(initial_delay_s=0.1, max_delay_s=1.0, factor=2.0)
    assert [r.delay_s(n) for n in range(6)] == pytest.approx([0.1, 0.2, 0.4, 0.8, 1.0, 1.0])
    with pytest.raises(ValidationError, match="max_delay_s"):
        ReconnectConfig(initial_delay_s=2.0, max_delay_s=1.0)


@pytest.mark.parametrize(
    ("data", "text"),
    [
        ({"kind": "webcam"}, "kind"),
        ({"kind": "file"}, "path"),
        ({"kind": "file", "path": "x.mp4", "width_px": 64}, "both width_px and height_px"),
        ({"kind": "mjpeg", "stall_timeout_s": 0}, "stall_timeout_s"),
        ({"kind": "device", "fps": 30}, "fps"),
        ({"kind": "url", "url": "not a url"}, "url"),
    ],
)
def test_bad_camera_config_names_the_key(data, text):
    with pytest.raises(ValidationError, match=text):
        parse_camera_config(data)


async def test_file_loop_restarts_at_the_end(video_file):
    cfg = parse_camera_config({"kind": "file", "path": str(video_file), "pace": "fast",
                               "loop": True})
    async with open_camera(cfg) as source:
        frames = [await source.recv() for _ in range(N_VIDEO_FRAMES + 3)]
    assert [f.seq for f in frames] == list(range(N_VIDEO_FRAMES + 3))  # no EndOfStream


async def test_ffmpeg_url_source_reconnects_after_the_stream_drops():
    opts = MjpegServerOptions(fps_hz=60, close_after=4)
    async with serve_mjpeg(numbered_image, opts) as server:
        cfg = parse_camera_config({
            "kind": "url", "url": server.url, "stall_timeout_s": 10,
            "reconnect": {"initial_delay_s": 0.05, "max_delay_s": 0.1},
        })
        async with open_camera(cfg) as source:
            seqs = [(await source.recv()).seq for _ in range(8)]
            assert source.stats().reconnects >= 1
    assert seqs == sorted(set(seqs))


@pytest.mark.parametrize(
    ("data", "cls"),
    [
        ({"kind": "device"}, "OpenCVSource"),
        ({"kind": "gstreamer", "pipeline": "videotestsrc ! appsink"}, "OpenCVSource"),
        ({"kind": "url", "url": "rtsp://127.0.0.1/x"}, "OpenCVSource"),
        ({"kind": "file", "path": "x.mp4"}, "OpenCVSource"),
        ({"kind": "mjpeg"}, "MjpegHttpSource"),
        ({"kind": "replay", "path": "logs/x"}, "ReplaySource"),
    ],
)
def test_open_camera_builds_the_source_of_each_kind_without_connecting(data, cls):
    source = open_camera(parse_camera_config(data))
    assert type(source).__name__ == cls
    assert source.latest() is None and source.stats().frames_received == 0


def test_open_camera_accepts_a_mapping():
    assert type(open_camera({"kind": "mjpeg"})).__name__ == "MjpegHttpSource"
    with pytest.raises(ValidationError, match="kind"):
        open_camera({"kind": "nope"})

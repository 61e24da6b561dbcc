"""The whole SITL's camera: the stream the runner serves is rendered from the simulated vehicle's
own pose at the scenario's frame rate, opens with cv2.VideoCapture, shows the targets where an
independent pinhole model puts them, and carries each frame's capture time."""

from __future__ import annotations

import asyncio
import json
import math
import time
from urllib.parse import urlsplit

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sitl.runner import run_sitl
from sitl.scenario import CameraSpec, VehicleSpec, load_scenario
from sitl.truth import events, read_truth
from tests.sitl_vehicle.helpers import loopback_options

from .mjpeg_client import MjpegReader

pytestmark = pytest.mark.sitl
START_NED_M = (1.0, 2.0, 0.0)
START_YAW_DEG = 12.0  # neither the scenario's heading nor its origin: the pose must be used


def _pixel(point_ned, position_ned, yaw_deg: float, cam: CameraSpec) -> tuple[float, float]:
    """(column, row) of a world point for a level vehicle (pixel-index coordinates)."""
    rot = Rotation.from_euler("ZY", [yaw_deg, cam.mount_pitch_deg], degrees=True)
    x, y, z = rot.inv().apply(np.subtract(point_ned, position_ned))
    f = (cam.width_px / 2) / math.tan(math.radians(cam.hfov_deg) / 2)
    return cam.width_px / 2 + f * y / x - 0.5, cam.height_px / 2 + f * z / x - 0.5


def _is_green(bgr: np.ndarray) -> bool:
    b, g, r = (int(x) for x in bgr)
    return g > 100 and g > 2 * r and g > 2 * b


@pytest.mark.parametrize("rate_hz", [10.0, 30.0])
async def test_runner_stream_shows_targets_from_the_vehicle_pose_at_its_rate(tmp_path, rate_hz):
    base = load_scenario("sym2")
    sc = base.model_copy(
        update={
            "vehicle": VehicleSpec(start_ned_m=START_NED_M, start_yaw_deg=START_YAW_DEG),
            "camera": base.camera.model_copy(update={"rate_hz": rate_hz}),
            "faults": (),
        }
    )
    opts = loopback_options(tmp_path / "truth.jsonl")
    async with run_sitl(opts, scenario=sc) as sitl:
        pose = sitl.autopilot.pose()
        url = urlsplit(sitl.camera_url)
        reader = await MjpegReader.open(url.hostname, url.port)
        parts = []
        try:
            t_end = time.time() + 2.0
            while time.time() < t_end:
                parts.append(await asyncio.wait_for(reader.next_part(), 5))
        finally:
            await reader.close()

        def grab() -> np.ndarray:
            cap = cv2.VideoCapture(sitl.camera_url, cv2.CAP_FFMPEG)
            try:
                assert cap.isOpened(), f"cv2.VideoCapture could not open {sitl.camera_url}"
                ok, frame = cap.read()
                assert ok
                return frame
            finally:
                cap.release()

        frame = await asyncio.wait_for(asyncio.to_thread(grab), 30)

    # the vehicle sat still on the ground: its pose is the scenario's start
    assert tuple(pose.position_ned_m) == pytest.approx(START_NED_M)
    assert pose.yaw_deg == pytest.approx(START_YAW_DEG)
    camera_ned = (START_NED_M[0], START_NED_M[1], -0.05)  # never lower than 5 cm
    assert frame.shape == (sc.camera.height_px, sc.camera.width_px, 3)
    centres = []
    for target in sc.targets:
        u, v = _pixel(target.position_ned_m, camera_ned, START_YAW_DEG, sc.camera)
        assert 0 <= u < sc.camera.width_px and 0 <= v < sc.camera.height_px
        centres.append((u, v))
        assert _is_green(frame[round(v), round(u)]), (target.id, u, v, frame[round(v), round(u)])
    (u0, v0), (u1, v1) = centres
    assert not _is_green(frame[round((v0 + v1) / 2), round((u0 + u1) / 2)])  # between: no target

    # frame rate and capture time carried along
    seqs = [p.seq for p in parts]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # no faults: no gaps
    # the configured rate, not a speed target: 10 and 30 Hz are 3x apart, so a loose tolerance
    # still tells them apart on a loaded 2-core CI machine
    periods = np.diff([p.t_capture_s for p in parts])
    assert float(np.median(periods)) == pytest.approx(1.0 / rate_hz, rel=0.3)
    delays = np.array([p.t_arrival_s - p.t_capture_s for p in parts])
    assert delays.min() >= 0.0 and float(np.median(delays)) < 0.5


async def test_camera_fault_triggered_at_run_time_through_the_control_endpoint(tmp_path):
    """A frame drop asked for over the control TCP endpoint while the stream runs: every 2nd
    sequence number goes missing for the fault's duration, none before or after."""
    base = load_scenario("sym2")
    sc = base.model_copy(
        update={"camera": base.camera.model_copy(update={"rate_hz": 30.0}), "faults": ()}
    )
    opts = loopback_options(tmp_path / "truth.jsonl")
    async with run_sitl(opts, scenario=sc) as sitl:
        url = urlsplit(sitl.camera_url)
        reader = await MjpegReader.open(url.hostname, url.port)
        parts = []
        try:
            for _ in range(10):
                parts.append(await asyncio.wait_for(reader.next_part(), 5))
            r, w = await asyncio.open_connection("127.0.0.1", sitl.control_port)
            w.write(b'{"fault": "frame_drop", "duration_s": 1.0, "params": {"every_nth": 2}}\n')
            await w.drain()
            reply = json.loads(await r.readline())
            w.close()
            await w.wait_closed()
            t_end = time.time() + 2.0
            while time.time() < t_end:
                parts.append(await asyncio.wait_for(reader.next_part(), 5))
        finally:
            await reader.close()
        dropped = sitl.camera.frames_dropped
    assert reply["ok"] and reply["fault"] == "frame_drop"
    seqs = [p.seq for p in parts]
    missing = sorted(set(range(seqs[0], seqs[-1] + 1)) - set(seqs))
    assert missing and all(s % 2 == 0 for s in missing)
    assert missing == list(range(missing[0], missing[-1] + 1, 2))  # every 2nd, one stretch
    assert 12 <= len(missing) <= 18 and dropped == len(missing)  # 1 s at 30 Hz, halved
    assert seqs[:10] == list(range(seqs[0], seqs[0] + 10))  # nothing lost before
    (begin,) = events(read_truth(tmp_path / "truth.jsonl"), "fault_begin")
    assert begin["kind"] == "frame_drop" and begin["source"] == "control"

"""The whole SITL's camera: the stream the runner serves is rendered from the simulated vehicle's
own pose at the scenario's frame rate, opens with cv2.VideoCapture, shows the targets where an
independent pinhole model puts them, and carries each frame's capture time."""

from __future__ import annotations

import asyncio
import math
import time
from urllib.parse import urlsplit

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sitl.runner import SitlOptions, run_sitl
from sitl.scenario import CameraSpec, VehicleSpec, load_scenario
from tests.sitl_vehicle.helpers import free_udp_port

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
    opts = SitlOptions(
        mavlink_port=free_udp_port(),
        bind_port=0,
        camera_port=0,
        control_port=0,
        truth_path=tmp_path / "truth.jsonl",
    )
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
    periods = np.diff([p.t_capture_s for p in parts])
    assert float(np.median(periods)) == pytest.approx(1.0 / rate_hz, rel=0.15)
    delays = np.array([p.t_arrival_s - p.t_capture_s for p in parts])
    assert delays.min() >= 0.0 and float(np.median(delays)) < 0.2

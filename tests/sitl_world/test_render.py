"""The renderer puts targets where an independent pinhole model says, with the right size and
occlusion, and its ground and sky move correctly with the camera."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sitl.pose import Pose
from sitl.render import Renderer
from sitl.scenario import BackgroundSpec, CameraSpec, Scenario, TargetSpec, load_scenario
from sitl.world import World

GREEN = (0, 200, 0)
RED = (220, 0, 0)


def _scenario(targets: list[dict], **camera: object) -> Scenario:
    return Scenario(
        name="t",
        camera=CameraSpec(**camera),
        targets=tuple(TargetSpec.model_validate(t) for t in targets),
    )


def _project(point_ned, pose: Pose, cam: CameraSpec) -> tuple[float, float, float]:
    """Independent pinhole: (column, row) of a world point in pixel-index coordinates, and its
    depth along the optical axis. Rotations from scipy (intrinsic Z-Y-X Euler angles)."""
    r_nb = Rotation.from_euler("ZYX", [pose.yaw_deg, pose.pitch_deg, pose.roll_deg], degrees=True)
    r_bc = Rotation.from_euler("Y", cam.mount_pitch_deg, degrees=True)
    rel = np.asarray(point_ned, float) - np.asarray(pose.position_ned_m, float)
    x, y, z = (r_nb * r_bc).inv().apply(rel)
    f = (cam.width_px / 2) / math.tan(math.radians(cam.hfov_deg) / 2)
    return cam.width_px / 2 + f * y / x - 0.5, cam.height_px / 2 + f * z / x - 0.5, x


def _mask(img: np.ndarray, rgb: tuple[int, int, int]) -> np.ndarray:
    """Pixels whose colour is a shade of ``rgb`` (the renderer shades, never changes hue)."""
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    ref = cv2.cvtColor(np.uint8([[rgb[::-1]]]), cv2.COLOR_BGR2HSV)[0, 0]
    dh = np.abs(hsv[..., 0].astype(int) - int(ref[0]))
    dh = np.minimum(dh, 180 - dh)
    return (dh <= 4) & (hsv[..., 1] > 200) & (hsv[..., 2] > 60)


POSES = [
    (Pose((0.0, 0.0, -2.5), 0.0), 0.0, (12.0, 3.0, -2.5)),
    (Pose((1.0, -2.0, -3.0), 35.0, -8.0, 12.0), 0.0, (9.0, 4.0, -4.0)),
    (Pose((-3.0, 5.0, -2.0), -120.0, 5.0, -20.0), -15.0, (-8.0, -4.0, -1.5)),
    (Pose((0.0, 0.0, -6.0), 90.0, 3.0, 0.0), -60.0, (2.0, 5.0, -1.0)),
]


@pytest.mark.parametrize(("pose", "mount_pitch_deg", "target_ned"), POSES)
def test_target_appears_where_the_pinhole_model_says(pose, mount_pitch_deg, target_ned) -> None:
    s = _scenario(
        [{"id": "g", "radius_m": 0.4, "color_rgb": GREEN, "position_ned_m": target_ned}],
        mount_pitch_deg=mount_pitch_deg,
    )
    img = Renderer(s.camera, World(s)).render(0.0, pose)
    u, v, depth = _project(target_ned, pose, s.camera)
    assert depth > 0 and 0 <= u < s.camera.width_px and 0 <= v < s.camera.height_px
    mask = _mask(img, GREEN)
    assert mask[int(round(v)), int(round(u))], "the target centre pixel is not the target"
    rows, cols = np.nonzero(mask)
    assert abs(cols.mean() - u) < 1.0 and abs(rows.mean() - v) < 1.0
    # nothing green anywhere else: the blob is compact around the projection
    f = s.camera.width_px / 2 / math.tan(math.radians(s.camera.hfov_deg) / 2)
    r_px = f * 0.4 / math.sqrt(depth**2 - 0.16) * 1.6 + 2  # generous for off-axis stretch
    assert np.hypot(cols - u, rows - v).max() < r_px


def test_apparent_size_follows_distance() -> None:
    radius = 0.5
    cam = CameraSpec()
    f = cam.width_px / 2 / math.tan(math.radians(cam.hfov_deg) / 2)
    areas = []
    for dist in (4.0, 8.0, 16.0):
        s = _scenario(
            [{"id": "g", "radius_m": radius, "color_rgb": GREEN, "position_ned_m": [dist, 0, -3]}]
        )
        img = Renderer(s.camera, World(s)).render(0.0, Pose((0.0, 0.0, -3.0), 0.0))
        area = int(_mask(img, GREEN).sum())
        expected_r_px = f * math.tan(math.asin(radius / dist))
        assert area == pytest.approx(math.pi * expected_r_px**2, rel=0.12, abs=6)
        areas.append(area)
    assert areas[0] > 3.5 * areas[1] > 3.5 * 3.5 * areas[2]


@pytest.mark.parametrize("near_is_red", [True, False])
def test_nearer_target_occludes(near_is_red: bool) -> None:
    near, far = (RED, GREEN) if near_is_red else (GREEN, RED)
    s = _scenario(
        [  # the far one is listed first and is bigger: order and size must not matter
            {"id": "far", "radius_m": 1.5, "color_rgb": far, "position_ned_m": [14, 0, -3]},
            {
                "id": "near",
                "shape": "box",
                "size_m": [0.6, 0.6, 0.6],
                "color_rgb": near,
                "position_ned_m": [6, 0, -3],
            },
        ]
    )
    img = Renderer(s.camera, World(s)).render(0.0, Pose((0.0, 0.0, -3.0), 0.0))
    u, v, _ = _project((6, 0, -3), Pose((0.0, 0.0, -3.0), 0.0), s.camera)
    assert _mask(img, near)[int(round(v)), int(round(u))]
    # the far sphere still shows around the small near box
    assert _mask(img, far).sum() > 50


def test_target_hides_behind_nothing_and_ground_hides_nothing_above_it() -> None:
    s = _scenario([{"id": "g", "radius_m": 0.5, "color_rgb": GREEN, "position_ned_m": [-8, 0, -3]}])
    r = Renderer(s.camera, World(s))
    assert not _mask(r.render(0.0, Pose((0.0, 0.0, -3.0), 0.0)), GREEN).any()  # behind
    assert _mask(r.render(0.0, Pose((0.0, 0.0, -3.0), 180.0)), GREEN).any()  # turned round


def test_background_has_no_target_colours() -> None:
    """Ground and sky stay out of a green HSV mask, so the HSV stage sees only targets."""
    s = _scenario([])
    r = Renderer(s.camera, World(s))
    for pose in (Pose((0.0, 0.0, -2.5), 0.0), Pose((3.0, 4.0, -8.0), 140.0, -20.0, 10.0)):
        hsv = cv2.cvtColor(r.render(0.0, pose), cv2.COLOR_BGR2HSV)
        green = (hsv[..., 0] > 35) & (hsv[..., 0] < 85) & (hsv[..., 1] > 60)
        assert not green.any()


def _gray(img: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32)


@pytest.mark.parametrize(("d_north", "d_east"), [(0.25, 0.0), (0.0, 0.3), (-0.2, 0.15)])
def test_ground_texture_moves_with_translation(d_north: float, d_east: float) -> None:
    """Straight-down camera at height h: moving (dn, de) shifts the ground image by
    f*(de, dn)/h px: image up is north, image right is east, features move the other way."""
    h = 4.0
    s = _scenario([], mount_pitch_deg=-90.0)
    r = Renderer(s.camera, World(s))
    f = s.camera.width_px / 2 / math.tan(math.radians(s.camera.hfov_deg) / 2)
    a = r.render(0.0, Pose((10.0, 20.0, -h), 0.0))
    b = r.render(0.0, Pose((10.0 + d_north, 20.0 + d_east, -h), 0.0))
    (dx, dy), response = cv2.phaseCorrelate(_gray(a), _gray(b))
    assert response > 0.2
    assert dx == pytest.approx(-f * d_east / h, abs=0.5)
    assert dy == pytest.approx(f * d_north / h, abs=0.5)
    assert not np.array_equal(a, b)


def test_forward_motion_expands_the_ground() -> None:
    """Forward camera: moving ahead makes ground features flow down and outwards, and the
    flow at a ground pixel matches the change of its projection (checked at the image rows)."""
    s = _scenario([])
    r = Renderer(s.camera, World(s))
    a = r.render(0.0, Pose((0.0, 0.0, -2.5), 0.0))
    b = r.render(0.0, Pose((0.3, 0.0, -2.5), 0.0))
    flow = cv2.calcOpticalFlowFarneback(
        cv2.cvtColor(a, cv2.COLOR_BGR2GRAY),
        cv2.cvtColor(b, cv2.COLOR_BGR2GRAY),
        None,
        0.5,
        3,
        15,
        3,
        5,
        1.2,
        0,
    )
    cam = s.camera
    # a ground point 6 m ahead, 1.5 m to the right, seen from both positions
    u0, v0, _ = _project((6.0, 1.5, 0.0), Pose((0.0, 0.0, -2.5), 0.0), cam)
    u1, v1, _ = _project((6.0, 1.5, 0.0), Pose((0.3, 0.0, -2.5), 0.0), cam)
    fx, fy = flow[int(round(v0)), int(round(u0))]
    assert fx == pytest.approx(u1 - u0, abs=0.6)
    assert fy == pytest.approx(v1 - v0, abs=0.6)


def test_sky_turns_with_yaw() -> None:
    s = _scenario([])
    r = Renderer(s.camera, World(s))
    f = s.camera.width_px / 2 / math.tan(math.radians(s.camera.hfov_deg) / 2)
    a = r.render(0.0, Pose((0.0, 0.0, -2.5), 10.0, 20.0))
    b = r.render(0.0, Pose((0.0, 0.0, -2.5), 12.0, 20.0))  # pitched up: mostly sky
    band = slice(0, 40)
    (dx, _), _ = cv2.phaseCorrelate(_gray(a)[band], _gray(b)[band])
    assert dx == pytest.approx(-f * math.tan(math.radians(2.0)), rel=0.25)
    # translation does not move the sky (it is at infinity)
    c = r.render(0.0, Pose((5.0, 5.0, -2.5), 10.0, 20.0))
    assert np.abs(_gray(a)[band] - _gray(c)[band]).max() < 2


def test_shipped_scenarios_show_their_targets_at_start() -> None:
    """Each paper scenario has its targets in view from the hover point after take-off."""
    for name in ("sym2", "asym2", "asym3", "six"):
        s = load_scenario(name)
        img = Renderer(s.camera, World(s)).render(0.0, Pose((0.0, 0.0, -2.5), 0.0))
        n_blobs, _ = cv2.connectedComponents(_mask(img, GREEN).astype(np.uint8))
        in_view = sum(
            0 <= _project(t.position_ned_m, Pose((0.0, 0.0, -2.5), 0.0), s.camera)[0] < 256
            and _project(t.position_ned_m, Pose((0.0, 0.0, -2.5), 0.0), s.camera)[2] > 0
            for t in s.targets
        )
        assert in_view >= 2, name
        assert n_blobs - 1 == in_view, name


def test_camera_on_the_ground_sees_ground_below_the_horizon() -> None:
    s = _scenario([{"id": "g", "radius_m": 0.5, "color_rgb": GREEN, "position_ned_m": [6, 0, -1]}])
    r = Renderer(s.camera, World(s))
    landed = r.render(0.0, Pose((0.0, 0.0, 0.0), 0.0))
    flying = r.render(0.0, Pose((0.0, 0.0, -2.0), 0.0))
    # the bottom rows are ground texture (not sky) in both cases
    assert np.abs(_gray(landed)[-10:].mean() - _gray(flying)[-10:].mean()) < 40
    assert _gray(landed)[-10:].mean() < _gray(landed)[:10].mean() - 30  # ground darker than sky
    assert _mask(landed, GREEN).any()


def test_moving_target_is_drawn_where_it_is_at_the_frame_time() -> None:
    """The renderer asks the world for the targets at the frame's scenario time."""
    s = _scenario(
        [
            {
                "id": "m",
                "radius_m": 0.4,
                "color_rgb": GREEN,
                "position_ned_m": [10.0, 0.0, -2.5],
                "trajectory": {"kind": "circle", "radius_m": 3.0, "period_s": 8.0},
            }
        ]
    )
    r = Renderer(s.camera, World(s))
    pose = Pose((0.0, 0.0, -2.5), 0.0)
    for t_s in (0.0, 2.0, 6.0):  # north, east, west of the circle's centre
        (state,) = World(s).targets_at(t_s)
        u, v, _ = _project(state.position_ned_m, pose, s.camera)
        rows, cols = np.nonzero(_mask(r.render(t_s, pose), GREEN))
        assert abs(cols.mean() - u) < 1.0 and abs(rows.mean() - v) < 1.0, t_s


@pytest.mark.parametrize(
    ("width_px", "height_px", "hfov_deg"), [(320, 200, 60.0), (160, 120, 120.0), (256, 144, 90.0)]
)
def test_resolution_and_fov_set_the_projection_and_size(width_px, height_px, hfov_deg) -> None:
    target = (9.0, 1.5, -3.5)
    s = _scenario(
        [{"id": "g", "radius_m": 0.5, "color_rgb": GREEN, "position_ned_m": target}],
        width_px=width_px,
        height_px=height_px,
        hfov_deg=hfov_deg,
        mount_pitch_deg=-10.0,
    )
    pose = Pose((0.0, 0.0, -2.5), 5.0)
    img = Renderer(s.camera, World(s)).render(0.0, pose)
    assert img.shape == (height_px, width_px, 3)
    u, v, depth = _project(target, pose, s.camera)
    rows, cols = np.nonzero(_mask(img, GREEN))
    assert abs(cols.mean() - u) < 1.0 and abs(rows.mean() - v) < 1.0
    f = width_px / 2 / math.tan(math.radians(hfov_deg) / 2)
    r_px = f * math.tan(math.asin(0.5 / depth))  # on-axis apparent radius, for scale
    assert len(rows) == pytest.approx(math.pi * r_px**2, rel=0.25, abs=6)


def test_stabilised_camera_ignores_vehicle_pitch_and_roll_but_not_yaw() -> None:
    target = (10.0, 2.0, -3.0)
    tilted = Pose((0.0, 0.0, -2.5), 20.0, -12.0, 9.0)
    for stabilised in (False, True):
        s = _scenario(
            [{"id": "g", "radius_m": 0.4, "color_rgb": GREEN, "position_ned_m": target}],
            stabilised=stabilised,
            mount_pitch_deg=-5.0,
        )
        img = Renderer(s.camera, World(s)).render(0.0, tilted)
        seen_from = Pose(tilted.position_ned_m, tilted.yaw_deg) if stabilised else tilted
        u, v, _ = _project(target, seen_from, s.camera)
        rows, cols = np.nonzero(_mask(img, GREEN))
        assert abs(cols.mean() - u) < 1.0 and abs(rows.mean() - v) < 1.0, stabilised


@pytest.mark.parametrize("texture", ["tiles", "checker", "noise"])
def test_every_ground_texture_gives_flow_something_to_see(texture: str) -> None:
    h, d_east = 4.0, 0.3
    s = _scenario([], mount_pitch_deg=-90.0).model_copy(
        update={"background": BackgroundSpec(ground_texture=texture)}
    )
    r = Renderer(s.camera, World(s))
    f = s.camera.width_px / 2 / math.tan(math.radians(s.camera.hfov_deg) / 2)
    a = r.render(0.0, Pose((3.0, -7.0, -h), 0.0))
    b = r.render(0.0, Pose((3.0, -7.0 + d_east, -h), 0.0))
    assert _gray(a).std() > 5.0  # not a flat colour
    (dx, dy), response = cv2.phaseCorrelate(_gray(a), _gray(b))
    assert response > 0.2 and dx == pytest.approx(-f * d_east / h, abs=0.5) and abs(dy) < 0.5


def test_sky_texture_clouds_or_plain() -> None:
    up = Pose((0.0, 0.0, -2.5), 0.0, 40.0)  # pitched up: all sky
    spread = {}
    for sky in ("clouds", "plain"):
        s = _scenario([]).model_copy(update={"background": BackgroundSpec(sky_texture=sky)})
        spread[sky] = float(_gray(Renderer(s.camera, World(s)).render(0.0, up))[:40].std())
    assert spread["clouds"] > 3.0 * spread["plain"]

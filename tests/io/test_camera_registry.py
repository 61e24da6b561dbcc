"""Entry-point discovery of camera kinds (group ``companion.camera``) and config dispatch."""

from __future__ import annotations

import logging
import tomllib
from importlib.metadata import EntryPoint
from pathlib import Path

import pytest
from pydantic import ValidationError

from companion.camera import (
    CAMERA_KINDS,
    ENTRY_POINT_GROUP,
    CaptureTimeSource,
    MjpegCameraConfig,
    available_cameras,
    capture_time_source,
    open_camera,
    parse_camera_config,
    registry,
)
from companion.config import parse_config
from companion.errors import ConfigError

ROOT = Path(__file__).resolve().parents[2]


def _fake_entry_points(*eps: EntryPoint):
    def entry_points(group: str):
        assert group == ENTRY_POINT_GROUP
        return list(eps)

    return entry_points


@pytest.fixture
def pattern_plugin(monkeypatch):
    ep = EntryPoint("pattern", "tests.io.camera_plugin_example:PLUGIN", ENTRY_POINT_GROUP)
    monkeypatch.setattr(registry, "entry_points", _fake_entry_points(ep))


def test_pyproject_registers_the_builtins_as_entry_points():
    """When installed, discovery is uniform: our own kinds are entry points too."""
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())
    declared = data["project"]["entry-points"][ENTRY_POINT_GROUP]
    builtins = available_cameras()
    assert set(declared) == set(CAMERA_KINDS)
    for name in CAMERA_KINDS:
        ep = EntryPoint(name, declared[name], ENTRY_POINT_GROUP)
        assert ep.load() is builtins[name]


async def test_third_party_kind_is_discovered_and_usable(pattern_plugin):
    assert list(available_cameras())[-1] == "pattern"  # after the built-ins
    cfg = parse_camera_config({"kind": "pattern", "fps_hz": 100, "width_px": 32,
                               "height_px": 24})
    async with open_camera(cfg) as source:
        frame = await source.recv()
    assert frame.image_bgr.shape == (24, 32, 3)
    assert capture_time_source(source, cfg) is CaptureTimeSource.SENDER


def test_service_config_accepts_a_plugin_kind_and_names_its_bad_fields(pattern_plugin):
    cfg = parse_config({"camera": {"kind": "pattern", "fps_hz": 10,
                                   "width_px": 256, "height_px": 144}})
    assert cfg.camera.kind == "pattern" and cfg.camera.fps_hz == 10
    with pytest.raises(ConfigError, match=r"camera\.fps_hz.*greater than 0"):
        parse_config({"camera": {"kind": "pattern", "fps_hz": -1}})
    with pytest.raises(ConfigError, match=r"camera: unknown key\(s\) colour for camera kind "
                       r"'pattern'; allowed keys here: .*fps_hz"):
        parse_config({"camera": {"kind": "pattern", "colour": "red"}})


def test_unknown_kind_lists_the_available_ones(pattern_plugin):
    with pytest.raises(ValidationError, match="unknown camera kind 'webcam'.*'rtp'.*'pattern'"):
        parse_camera_config({"kind": "webcam"})


def test_a_broken_plugin_is_skipped_with_a_warning(monkeypatch, caplog):
    broken = EntryPoint("broken", "tests.io.no_such_module:PLUGIN", ENTRY_POINT_GROUP)
    wrong = EntryPoint("wrong", "tests.io.camera_plugin_example:PatternConfig", ENTRY_POINT_GROUP)
    monkeypatch.setattr(registry, "entry_points", _fake_entry_points(broken, wrong))
    with caplog.at_level(logging.WARNING):
        cameras = available_cameras()
    assert "broken" not in cameras and "wrong" not in cameras
    assert "failed to load" in caplog.text and "not a CameraPlugin" in caplog.text


def test_a_plugin_cannot_replace_a_builtin(monkeypatch):
    ep = EntryPoint("mjpeg", "tests.io.camera_plugin_example:PLUGIN", ENTRY_POINT_GROUP)
    monkeypatch.setattr(registry, "entry_points", _fake_entry_points(ep))
    assert available_cameras()["mjpeg"].config_type is MjpegCameraConfig


def test_declared_capture_time_follows_the_config():
    assert capture_time_source(object(), parse_camera_config({"kind": "mjpeg"})) is (
        CaptureTimeSource.SENDER)
    replay = parse_camera_config({"kind": "replay", "path": "x", "restamp": True})
    assert capture_time_source(object(), replay) is CaptureTimeSource.DELIVERY
    device = parse_camera_config({"kind": "device", "capture_time": "arrival"})
    assert capture_time_source(object(), device) is CaptureTimeSource.ARRIVAL

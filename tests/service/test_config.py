"""Configuration: the shipped file loads; bad files give errors naming file, key and allowed."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.config import ServiceConfig, load_config

REPO = Path(__file__).resolve().parents[2]


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "companion.yaml"
    path.write_text(text)
    return path


def test_the_shipped_config_loads_and_matches_the_sitl_defaults() -> None:
    cfg = load_config(REPO / "config" / "companion.yaml")
    assert cfg.link.address == "udpin://127.0.0.1:14540"
    assert cfg.camera.kind == "mjpeg" and cfg.camera.url == "http://127.0.0.1:5600/stream.mjpg"
    assert (cfg.camera.width_px, cfg.camera.height_px) == (256, 144)
    assert cfg.controller.hfov_deg == 90.0
    assert cfg.evidence.kind == "hsv"
    assert cfg.loop.setpoint_rate_hz == 20.0
    assert cfg == ServiceConfig()  # the file documents the defaults, value for value


def test_config_objects_are_frozen() -> None:
    cfg = ServiceConfig()
    with pytest.raises(Exception, match="frozen"):
        cfg.safety.max_speed_m_s = 100.0  # type: ignore[misc]


def test_empty_file_gives_the_defaults(tmp_path: Path) -> None:
    assert load_config(write(tmp_path, "")) == ServiceConfig()


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("safty: {}\n", ["safty: unknown key", "allowed keys here: behaviour, camera"]),
        ("link:\n  adress: x\n", ["link.adress: unknown key", "address"]),
        ("camera: {kind: mjpeg, urll: x}\n", ["camera.urll: unknown key", "url"]),
        (
            "safety: {max_speed_m_s: 100}\n",
            ["safety.max_speed_m_s", "got 100", "allowed: > 0.0 and <= 20.0"],
        ),
        ("safety: {max_speed_m_s: fast}\n", ["safety.max_speed_m_s", "valid number", "'fast'"]),
        ("loop: {setpoint_rate_hz: 1}\n", ["loop.setpoint_rate_hz", ">= 2.0 and <= 100.0"]),
        ("freshness: {escalate_to: crash}\n", ["freshness.escalate_to", "'land' or 'return'"]),
        ("link: {address: 'udp://127.0.0.1:14540'}\n", ["link.address", "OUTGOING", "udpin://"]),
        ("link: {address: 'udpin://:14540'}\n", ["link.address", "must not be empty"]),
        ("safety: {altitude_floor_m: 40}\n", ["altitude_floor_m (40.0) must be below"]),
        ("camera: {kind: webcam}\n", ["camera", "'device', 'gstreamer'"]),
        ("control_socket: {mode: '0666'}\n", ["control_socket.mode", "every local user"]),
        (
            "camera: {kind: mjpeg, width_px: 320, height_px: 240}\n",
            ["camera size 320 x 240", "controller.evidence_width"],
        ),
        ("safety: {max_speed_m_s: .nan}\n", ["safety.max_speed_m_s"]),
    ],
)
def test_bad_values_name_file_key_and_allowed(
    tmp_path: Path, text: str, expected: list[str]
) -> None:
    from companion.errors import ConfigError

    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = str(info.value)
    assert message.startswith(str(path))
    for part in expected:
        assert part in message


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("link: [\n", "YAML syntax error at line 2"),
        ("link:\n  address: 'x\n", "YAML syntax error"),
        ("- a\n- b\n", "the top level must be a mapping"),
    ],
)
def test_yaml_problems(tmp_path: Path, text: str, expected: str) -> None:
    from companion.errors import ConfigError

    with pytest.raises(ConfigError, match=expected):
        load_config(write(tmp_path, text))


def test_missing_file_and_directory(tmp_path: Path) -> None:
    from companion.errors import ConfigError

    with pytest.raises(ConfigError, match="no such configuration file"):
        load_config(tmp_path / "nope.yaml")
    with pytest.raises(ConfigError, match="is a directory"):
        load_config(tmp_path)


def test_systemd_unit_has_the_required_settings_and_matches_the_config() -> None:
    import configparser

    unit = configparser.ConfigParser(strict=False, interpolation=None)
    unit.optionxform = str  # type: ignore[assignment,method-assign]
    unit.read(REPO / "config" / "systemd" / "companion.service")
    service = unit["Service"]
    assert service["Type"] == "notify"
    assert service["Restart"] == "on-failure"
    assert service["KillMode"] == "control-group"
    assert service["User"] == "companion" and service["Group"] == "companion"
    for key in ("NoNewPrivileges", "ProtectHome", "PrivateTmp"):
        assert service[key] == "yes"
    assert service["ProtectSystem"] == "strict"
    assert float(service["WatchdogSec"].rstrip("s")) > 0
    cfg = load_config(REPO / "config" / "companion.yaml")
    # The control socket lives in the RuntimeDirectory systemd creates for the service.
    assert cfg.control_socket.path.parent == Path("/run") / service["RuntimeDirectory"]
    assert "companion run --config" in service["ExecStart"]
    # the numba kernel cache sits in a directory systemd creates writable under ProtectSystem
    env = dict(kv.split("=", 1) for kv in service["Environment"].split())
    assert env["OPENBLAS_NUM_THREADS"] == "1"
    assert Path(env["NUMBA_CACHE_DIR"]).is_relative_to(
        Path("/var/cache") / service["CacheDirectory"]
    )


def _keys(model: object, prefix: str = "") -> list[str]:
    """Every setting of a pydantic model instance, dotted (nested models recursed)."""
    from pydantic import BaseModel

    out: list[str] = []
    assert isinstance(model, BaseModel)
    for name in type(model).model_fields:
        value = getattr(model, name)
        dotted = f"{prefix}{name}"
        if isinstance(value, BaseModel):
            out += _keys(value, dotted + ".")
        else:
            out.append(dotted)
    return out


def test_the_shipped_config_names_every_setting() -> None:
    import yaml

    data = yaml.safe_load((REPO / "config" / "companion.yaml").read_text())
    missing = []
    for dotted in _keys(ServiceConfig()):
        node: object = data
        for part in dotted.split("."):
            if not isinstance(node, dict) or part not in node:
                missing.append(dotted)
                break
            node = node[part]
    assert missing == [], f"config/companion.yaml does not document: {missing}"


def test_the_pi_page_states_the_units_memory_limit() -> None:
    import re

    unit = (REPO / "config" / "systemd" / "companion.service").read_text()
    limit = re.search(r"^MemoryMax=(\S+)$", unit, re.MULTILINE)
    assert limit is not None
    page = (REPO / "docs" / "raspberry-pi.md").read_text()
    assert re.findall(r"MemoryMax=(\w+)", page) == [limit.group(1)]

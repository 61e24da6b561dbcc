"""The service configuration for a mission in SITL: the default config with the ports in.

The shipped file is the base (when it exists); the mission fills in the link address and the
camera URL of its SITL, puts the flight log under the run's output directory, disables the
control socket (the mission drives the service in process) and applies the scenario profile's
and the caller's overrides (nested mappings merged key by key). The result is validated by the
service's own :func:`companion.config.parse_config`, so a bad override fails with its message.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from companion.config import ServiceConfig, parse_config, read_config_file
from companion.errors import ConfigError
from companion.resources import CONFIG_NAME, resource

# The packaged default config (in the repository: a symlink to config/companion.yaml).
DEFAULT_CONFIG_PATH = Path(str(resource(CONFIG_NAME)))


def deep_merge(base: Mapping[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` updated by ``override``; nested mappings merge, everything else replaces.

    A mapping with a ``kind`` discriminator (``camera``, ``evidence``) is replaced, not merged,
    when the override names another kind (the other kind's keys would not validate).
    """
    out = copy.deepcopy(dict(base))
    for key, value in override.items():
        old = out.get(key)
        if (
            isinstance(value, Mapping)
            and isinstance(old, Mapping)
            and not ("kind" in value and value["kind"] != old.get("kind", value["kind"]))
        ):
            out[key] = deep_merge(old, value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def load_base(path: Path | None) -> tuple[dict[str, Any], str]:
    """The base mapping and its name for error messages (``{}`` when there is no file)."""
    if path is None:
        path = DEFAULT_CONFIG_PATH
        if not path.is_file():
            return {}, "<defaults>"
    data = read_config_file(path)  # bounded, ConfigError for every problem
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: the top level must be a mapping of sections")
    return data, str(path)


def mission_config_dict(
    base: Mapping[str, Any],
    *,
    mavlink_url: str,
    camera_url: str,
    log_dir: Path,
    overrides: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The mapping handed to ``parse_config`` (see the module docstring)."""
    camera = dict(base.get("camera") or {})
    if camera.get("kind", "mjpeg") != "mjpeg":
        camera = {}
    camera.update({"kind": "mjpeg", "url": camera_url})
    link = dict(base.get("link") or {})
    link["address"] = mavlink_url
    data = deep_merge(base, {"camera": camera, "link": link})
    data = deep_merge(
        data,
        {
            "recorder": {"directory": str(log_dir)},
            "control_socket": {"enabled": False},
        },
    )
    return deep_merge(data, overrides or {})


def build_service_config(
    *,
    mavlink_url: str,
    camera_url: str,
    log_dir: Path,
    base_path: Path | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> ServiceConfig:
    """A validated :class:`ServiceConfig` for one mission (ConfigError naming the key)."""
    base, source = load_base(base_path)
    data = mission_config_dict(
        base, mavlink_url=mavlink_url, camera_url=camera_url, log_dir=log_dir, overrides=overrides
    )
    return parse_config(data, f"{source} + mission overrides")

"""Reading a configuration file: bounded YAML (see :mod:`yamlbounds`), one ConfigError per problem.

Kept apart from :mod:`companion.config` (the models) so that a reader of config files that is not
a part of the service (the flight-log replay) need not import every section's model.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from companion.errors import ConfigError
from yamlbounds import YamlLimits, YamlLoadError, load_yaml_file

__all__ = ["CONFIG_LIMITS", "read_config_file"]

#: Bounds of a configuration file (see :mod:`yamlbounds`).
CONFIG_LIMITS = YamlLimits()


def read_config_file(path: str | Path) -> Any:
    """The parsed YAML of a configuration file, within :data:`CONFIG_LIMITS`; ConfigError
    naming the file (and the line) for every problem. Every loader of a config file uses this."""
    path = Path(path)
    try:
        return load_yaml_file(path, CONFIG_LIMITS)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such configuration file") from None
    except YamlLoadError as exc:
        raise ConfigError(str(exc)) from None

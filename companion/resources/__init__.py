"""Files that ship inside the package: the default service config, its JSON Schema and the
systemd unit (read with :mod:`importlib.resources`, so they are found wherever the package is
installed).

In the repository they are symlinks into ``config/`` (one copy of each file; ``./dev`` users and
the docs keep using ``config/companion.yaml``); building the wheel copies the files themselves.
The shipped scenarios are the ``sitl`` package's (``sitl/scenarios``, likewise).
"""

from __future__ import annotations

from importlib.resources import files
from importlib.resources.abc import Traversable

__all__ = [
    "CONFIG_NAME",
    "SCHEMA_NAME",
    "UNIT_NAME",
    "default_config_text",
    "resource",
    "schema_text",
    "systemd_unit_text",
]

CONFIG_NAME = "companion.yaml"
SCHEMA_NAME = "companion.schema.json"
UNIT_NAME = "companion.service"


def resource(name: str) -> Traversable:
    """The packaged file ``name`` (one of the ``*_NAME`` constants)."""
    return files(__name__).joinpath(name)


def default_config_text() -> str:
    """The documented default configuration (what ``companion config init`` writes)."""
    return resource(CONFIG_NAME).read_text(encoding="utf-8")


def schema_text() -> str:
    """The committed JSON Schema of the configuration (``companion config schema``)."""
    return resource(SCHEMA_NAME).read_text(encoding="utf-8")


def systemd_unit_text() -> str:
    """The systemd unit of the service (``companion config unit``)."""
    return resource(UNIT_NAME).read_text(encoding="utf-8")

"""The JSON Schema of the service configuration, generated from its pydantic models.

Editors use it to complete and check ``companion.yaml`` (the YAML language server reads a
``# yaml-language-server: $schema=PATH`` first line). The committed copy is
``config/companion.schema.json`` (shipped in the package as ``companion/resources``); a test
checks it equals what :func:`schema_json` generates, so regenerate it after changing a model::

    companion config schema -o config/companion.schema.json
"""

from __future__ import annotations

import json
from typing import Any

from companion.config import ServiceConfig
from companion.evidence.registry import _builtins

__all__ = ["config_schema", "schema_json"]


def config_schema() -> dict[str, Any]:
    """The schema of what :func:`companion.config.load_config` accepts (validation mode).

    ``evidence`` is dispatched on ``kind`` through the stage registry at run time, which the
    models alone do not show: the schema lists the built-in stages (``oneOf``, one per kind).
    Plugins installed later validate when loaded but are not in the schema.
    """
    body = ServiceConfig.model_json_schema(mode="validation")
    defs: dict[str, Any] = body.setdefault("$defs", {})
    defs.pop("EvidenceStageConfig", None)
    choices = []
    for plugin in sorted(_builtins().values(), key=lambda p: p.name):
        stage = plugin.config_type.model_json_schema(
            mode="validation", ref_template="#/$defs/{model}"
        )
        defs.update(stage.pop("$defs", {}))
        name = plugin.config_type.__name__
        defs[name] = stage
        choices.append({"$ref": f"#/$defs/{name}"})
    body["properties"]["evidence"] = {
        "oneOf": choices,
        "description": "Evidence stage, selected by kind.",
    }
    body["$defs"] = dict(sorted(defs.items()))
    body["title"] = "neuromorphic companion service configuration"
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", **body}


def schema_json() -> str:
    """:func:`config_schema` as the committed file's text (2-space indent, final newline)."""
    return json.dumps(config_schema(), indent=2, ensure_ascii=False) + "\n"

"""Stage discovery through the entry-point group ``companion.evidence``.

A third-party package registers a stage in its ``pyproject.toml``::

    [project.entry-points."companion.evidence"]
    mystage = "my_pkg.stage:PLUGIN"

where ``PLUGIN = StagePlugin(name="mystage", config_type=MyConfig, factory=MyStage)``
(:class:`~companion.evidence.base.StagePlugin`, also importable from here);
``MyConfig`` subclasses :class:`~companion.evidence.base.EvidenceStageConfig` with
``kind: Literal["mystage"] = "mystage"`` and defaults for every field, and
``factory(config) -> EvidenceStage``. The built-in stages (``hsv``, ``flow``) are registered the
same way in our own pyproject.toml and are also always available from a source tree that was not
installed. A plugin that fails to load is skipped (logged) and cannot shadow a built-in.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from importlib.metadata import entry_points
from typing import Annotated, Any

from pydantic import BeforeValidator, ValidationError

from companion.errors import ConfigError
from companion.evidence.base import EvidenceStage, EvidenceStageConfig, StagePlugin

ENTRY_POINT_GROUP = "companion.evidence"

_log = logging.getLogger(__name__)


__all__ = [
    "ENTRY_POINT_GROUP",
    "EvidenceConfig",
    "StagePlugin",
    "available_stages",
    "create_stage",
    "parse_evidence_config",
]


def _builtins() -> dict[str, StagePlugin]:
    from companion.evidence.flow import PLUGIN as FLOW
    from companion.evidence.hsv import PLUGIN as HSV

    return {HSV.name: HSV, FLOW.name: FLOW}


def available_stages() -> dict[str, StagePlugin]:
    """Every stage that can be used: built-ins plus loadable entry points, by name."""
    stages = _builtins()
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name in stages:
            continue  # built-ins (also listed by our own installed metadata) always win
        try:
            plugin = ep.load()
        except Exception as exc:  # a broken plugin must not break the product
            _log.warning("evidence plugin %r (%s) failed to load: %s", ep.name, ep.value, exc)
            continue
        if not isinstance(plugin, StagePlugin) or plugin.name != ep.name:
            _log.warning(
                "evidence plugin %r (%s) is not a StagePlugin named %r; skipped",
                ep.name,
                ep.value,
                ep.name,
            )
            continue
        stages[ep.name] = plugin
    return stages


def parse_evidence_config(data: Any) -> EvidenceStageConfig:
    """Validate a mapping ``{"kind": name, ...}`` into that stage's config.

    Raises ``ConfigError`` for an unknown kind (naming the known ones) and
    ``pydantic.ValidationError`` for bad fields.
    """
    if isinstance(data, EvidenceStageConfig):
        return data
    if not isinstance(data, Mapping) or "kind" not in data:
        raise ConfigError(f"evidence: expected a mapping with a 'kind' key, got {data!r}")
    stages = available_stages()
    kind = data["kind"]
    if kind not in stages:
        raise ConfigError(
            f"evidence: unknown kind {kind!r}; available: {', '.join(sorted(stages))}"
        )
    return stages[kind].config_type.model_validate(dict(data))


def _validate_embedded(data: Any) -> Any:
    try:
        return parse_evidence_config(data)
    except ConfigError as exc:
        raise ValueError(str(exc)) from None
    except ValidationError as exc:
        details = "; ".join(
            f"{'.'.join(str(p) for p in err['loc']) or '<root>'}: {err['msg']}"
            for err in exc.errors()
        )
        raise ValueError(f"evidence kind {data.get('kind')!r}: {details}") from None


EvidenceConfig = Annotated[EvidenceStageConfig, BeforeValidator(_validate_embedded)]
"""Field type for a larger pydantic model: dispatches on ``kind`` through the registry."""


def create_stage(cfg: EvidenceStageConfig | Mapping[str, Any]) -> EvidenceStage:
    """Build the stage for ``cfg`` (a parsed config or a mapping)."""
    config = parse_evidence_config(cfg)
    stages = available_stages()
    if config.kind not in stages:
        raise ConfigError(
            f"evidence: unknown kind {config.kind!r}; available: {', '.join(sorted(stages))}"
        )
    return stages[config.kind].factory(config)

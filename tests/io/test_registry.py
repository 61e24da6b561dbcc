"""Entry-point discovery of evidence stages and config dispatch."""

from __future__ import annotations

import tomllib
from importlib.metadata import EntryPoint
from pathlib import Path

import numpy as np
import pytest
from pydantic import BaseModel, ConfigDict, ValidationError

from companion.errors import ConfigError
from companion.evidence import (
    ENTRY_POINT_GROUP,
    EvidenceConfig,
    HsvConfig,
    available_stages,
    create_stage,
    parse_evidence_config,
    registry,
)
from tests.io.scenes import scene_frame

ROOT = Path(__file__).resolve().parents[2]


def _fake_entry_points(*eps: EntryPoint):
    def entry_points(group: str):
        assert group == ENTRY_POINT_GROUP
        return list(eps)

    return entry_points


def test_pyproject_registers_the_builtins_as_entry_points():
    """When installed, discovery is uniform: our own stages are entry points too."""
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())
    declared = data["project"]["entry-points"][ENTRY_POINT_GROUP]
    builtins = available_stages()
    for name in ("hsv", "flow"):
        ep = EntryPoint(name, declared[name], ENTRY_POINT_GROUP)
        assert ep.load() is builtins[name]


def test_third_party_plugin_is_discovered_and_usable(monkeypatch):
    ep = EntryPoint("bright", "tests.io.plugin_example:PLUGIN", ENTRY_POINT_GROUP)
    monkeypatch.setattr(registry, "entry_points", _fake_entry_points(ep))
    stages = available_stages()
    assert {"hsv", "flow", "bright"} <= set(stages)
    stage = create_stage({"kind": "bright", "threshold": 100})
    out = stage.process(scene_frame(0))
    assert out.dtype == np.float32 and out.max() == 1.0


def test_broken_or_wrong_plugins_are_skipped(monkeypatch, caplog):
    eps = (
        EntryPoint("missing", "tests.io.no_such_module:PLUGIN", ENTRY_POINT_GROUP),
        EntryPoint("wrong", "tests.io.plugin_example:NOT_A_PLUGIN", ENTRY_POINT_GROUP),
        EntryPoint("misnamed", "tests.io.plugin_example:PLUGIN", ENTRY_POINT_GROUP),
        EntryPoint("hsv", "tests.io.plugin_example:PLUGIN", ENTRY_POINT_GROUP),
    )
    monkeypatch.setattr(registry, "entry_points", _fake_entry_points(*eps))
    stages = available_stages()
    assert set(stages) == {"hsv", "flow"}
    assert stages["hsv"].config_type is HsvConfig  # a plugin cannot shadow a built-in
    assert "missing" in caplog.text and "wrong" in caplog.text and "misnamed" in caplog.text


def test_unknown_kind_names_the_available_ones():
    with pytest.raises(ConfigError, match=r"unknown kind 'yolo'; available: flow, hsv"):
        parse_evidence_config({"kind": "yolo"})
    with pytest.raises(ConfigError, match="'kind'"):
        parse_evidence_config({"hue_ranges_deg": [[1, 2]]})


class _Service(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    evidence: EvidenceConfig = HsvConfig()


def test_embedded_field_dispatches_on_kind():
    assert _Service.model_validate({"evidence": {"kind": "flow"}}).evidence.kind == "flow"
    cfg = _Service.model_validate({"evidence": {"kind": "hsv", "hue_ranges_deg": [[340, 20]]}})
    assert cfg.evidence.hue_ranges_deg == ((340.0, 20.0),)
    with pytest.raises(ValidationError, match=r"saturation_min"):
        _Service.model_validate({"evidence": {"kind": "hsv", "saturation_min": 2}})
    with pytest.raises(ValidationError, match=r"unknown kind 'nope'"):
        _Service.model_validate({"evidence": {"kind": "nope"}})

"""Install anywhere: the packaged config, schema, unit and scenarios; `companion config ...`;
the link override (``--link`` / ``COMPANION_LINK``); the renamed decision keys."""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml
from typer.testing import CliRunner

from companion.cli import app
from companion.config import LINK_ENV, load_config, parse_config
from companion.config_schema import config_schema, schema_json
from companion.errors import ConfigError
from companion.resources import (
    default_config_text,
    resource,
    schema_text,
    systemd_unit_text,
)

REPO = Path(__file__).resolve().parents[2]


def test_packaged_files_are_the_repository_files() -> None:
    """One copy of each file: the package's resources are config/'s (symlinks in the tree)."""
    assert default_config_text() == (REPO / "config" / "companion.yaml").read_text()
    assert systemd_unit_text() == (REPO / "config" / "systemd" / "companion.service").read_text()
    assert schema_text() == (REPO / "config" / "companion.schema.json").read_text()
    for name in ("companion.yaml", "companion.service", "companion.schema.json"):
        assert resource(name).is_file(), name


def test_shipped_scenarios_are_sitl_package_data() -> None:
    from sitl.scenario import list_scenarios, scenario_dir

    assert scenario_dir().resolve() == (REPO / "config" / "scenarios").resolve()
    shipped = {p.stem for p in (REPO / "config" / "scenarios").glob("*.yaml")}
    assert set(list_scenarios()) == shipped and "sym2" in shipped


def test_committed_schema_equals_the_generated_one() -> None:
    assert schema_text() == schema_json(), (
        "config/companion.schema.json is stale: regenerate it with "
        "`companion config schema -o config/companion.schema.json`"
    )


def _resolve(schema: dict[str, Any], node: dict[str, Any]) -> dict[str, Any]:
    while "$ref" in node:
        node = schema["$defs"][node["$ref"].rsplit("/", 1)[-1]]
    return node


def _unknown_keys(schema: dict[str, Any], node: dict[str, Any], data: Any, at: str) -> list[str]:
    """Keys of ``data`` that the schema node does not describe (following $ref, anyOf, oneOf;
    for a choice, the branch whose ``kind`` const matches)."""
    node = _resolve(schema, node)
    branches = node.get("oneOf") or node.get("anyOf")
    if branches:
        resolved = [_resolve(schema, b) for b in branches]
        kind = data.get("kind") if isinstance(data, dict) else None
        for b in resolved:
            if b.get("properties", {}).get("kind", {}).get("const") == kind and kind is not None:
                return _unknown_keys(schema, b, data, at)
        objects = [b for b in resolved if b.get("type") == "object"]
        if not isinstance(data, dict) or not objects:
            return []
        return min((_unknown_keys(schema, b, data, at) for b in objects), key=len)
    if not isinstance(data, dict) or "properties" not in node:
        return []
    out = []
    for key, value in data.items():
        if key not in node["properties"]:
            out.append(f"{at}{key}")
        else:
            out += _unknown_keys(schema, node["properties"][key], value, f"{at}{key}.")
    return out


def test_every_key_of_the_documented_config_is_in_the_schema() -> None:
    """An editor using the schema must not flag the shipped file's keys (e.g. evidence's)."""
    schema = config_schema()
    data = yaml.safe_load(default_config_text())
    assert _unknown_keys(schema, schema, data, "") == []
    bad = {"safety": {"max_sped_m_s": 1.0}, "evidence": {"kind": "hsv", "hue": 3}}
    assert sorted(_unknown_keys(schema, schema, bad, "")) == ["evidence.hue", "safety.max_sped_m_s"]


def test_config_init_writes_the_documented_default_and_check_passes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    runner = CliRunner()
    result = runner.invoke(app, ["config", "init"])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "companion.yaml").read_text() == default_config_text()
    result = runner.invoke(app, ["config", "check"])  # default path: ./companion.yaml
    assert result.exit_code == 0 and "companion.yaml: OK" in result.output
    # An existing file is kept unless --force.
    (tmp_path / "companion.yaml").write_text("loop: {setpoint_rate_hz: 25}\n")
    result = runner.invoke(app, ["config", "init"])
    assert result.exit_code == 1 and "exists" in result.output and "--force" in result.output
    assert "25" in (tmp_path / "companion.yaml").read_text()
    result = runner.invoke(app, ["config", "init", "--force", "sub/dir/c.yaml"])
    assert result.exit_code == 0 and (tmp_path / "sub/dir/c.yaml").read_text() == (
        default_config_text()
    )
    result = runner.invoke(app, ["config", "init", str(tmp_path)])
    assert result.exit_code == 1 and "is a directory" in result.output


def test_config_schema_and_unit_commands_print_the_files(tmp_path: Path) -> None:
    runner = CliRunner()
    result = runner.invoke(app, ["config", "schema"])
    assert result.exit_code == 0 and json.loads(result.output) == json.loads(schema_text())
    out = tmp_path / "s.json"
    assert runner.invoke(app, ["config", "schema", "-o", str(out)]).exit_code == 0
    assert out.read_text() == schema_json()
    result = runner.invoke(app, ["config", "unit"])
    assert result.exit_code == 0 and result.output == systemd_unit_text()


def test_link_override_order_flag_then_environment_then_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "c.yaml"
    path.write_text('link:\n  address: "udpin://127.0.0.1:14550"\n')
    monkeypatch.delenv(LINK_ENV, raising=False)
    assert load_config(path).link.address == "udpin://127.0.0.1:14550"
    monkeypatch.setenv(LINK_ENV, "serial:///dev/ttyAMA0:921600")
    assert load_config(path).link.address == "serial:///dev/ttyAMA0:921600"
    assert load_config(path, link="tcpout://127.0.0.1:5760").link.address == (
        "tcpout://127.0.0.1:5760"
    )
    monkeypatch.setenv(LINK_ENV, "")  # empty: not set
    assert load_config(path).link.address == "udpin://127.0.0.1:14550"
    monkeypatch.setenv(LINK_ENV, "udp://127.0.0.1:14540")
    with pytest.raises(ConfigError, match=rf"(?s)link.address from {LINK_ENV}.*udpin://") as err:
        load_config(path)
    assert str(path) in str(err.value)
    with pytest.raises(ConfigError, match="link.address from --link"):
        load_config(path, link="nonsense")
    monkeypatch.delenv(LINK_ENV)
    assert load_config(path, dry_run=True).link.dry_run is True


def test_cli_run_refuses_a_bad_link_before_connecting(monkeypatch: pytest.MonkeyPatch) -> None:
    built: list[str] = []
    monkeypatch.setattr("companion.vehicle.open_link", lambda cfg: built.append("link"))
    monkeypatch.setenv(LINK_ENV, "udp://127.0.0.1:14540")
    result = CliRunner().invoke(app, ["run", "--config", str(REPO / "config" / "companion.yaml")])
    assert result.exit_code == 2 and LINK_ENV in result.output and built == []
    result = CliRunner().invoke(app, ["run", "--link", "bogus://x"])
    assert result.exit_code == 2 and "link.address from --link" in result.output and built == []


@pytest.mark.parametrize(
    ("text", "old", "new"),
    [
        ("on: 0.1", "True (an unquoted on)", "indecision_threshold"),
        ("off: 0.1", "False (an unquoted off)", "commitment_threshold"),
        ('"on": 0.1', "'on'", "indecision_threshold"),
        ('"off": 0.1', "'off'", "commitment_threshold"),
    ],
)
def test_old_decision_keys_are_refused_naming_the_new_ones(text: str, old: str, new: str) -> None:
    data = yaml.safe_load(f"controller:\n  decision:\n    {text}\n")
    with pytest.raises(ConfigError) as err:
        parse_config(data, "old.yaml")
    message = str(err.value)
    assert "old.yaml" in message and "controller.decision" in message
    assert f"key {old} was renamed to '{new}'" in message


def test_new_decision_keys_reach_the_detector() -> None:
    data = yaml.safe_load(
        "controller:\n  decision:\n    indecision_threshold: 0.01\n    commitment_threshold: 0.05\n"
    )
    decision = parse_config(data).controller.decision
    assert (decision.indecision_threshold, decision.commitment_threshold) == (0.01, 0.05)


@pytest.fixture
def root_logging() -> Iterator[None]:
    """`companion run` installs its own root handler: put pytest's back afterwards."""
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    yield
    root.handlers[:] = handlers
    root.setLevel(level)


@pytest.mark.usefixtures("root_logging")
def test_cli_run_passes_link_and_dry_run_to_the_service(monkeypatch: pytest.MonkeyPatch) -> None:
    """`companion run --link URL --dry-run` (no --config: the packaged default)."""
    seen: list[Any] = []

    async def fake_serve(cfg: Any) -> None:
        seen.append(cfg)

    monkeypatch.setattr("companion.service.serve_config", fake_serve)
    monkeypatch.setattr("companion.vehicle.mavsdk_link.route_mavsdk_logs", lambda: None)
    monkeypatch.setenv(LINK_ENV, "udpin://127.0.0.1:14999")
    result = CliRunner().invoke(app, ["run", "--link", "tcpout://127.0.0.1:5760", "--dry-run"])
    assert result.exit_code == 0, result.output
    (cfg,) = seen
    assert cfg.link.address == "tcpout://127.0.0.1:5760" and cfg.link.dry_run is True
    result = CliRunner().invoke(app, ["run"])
    assert result.exit_code == 0, result.output
    assert seen[-1].link.address == "udpin://127.0.0.1:14999" and seen[-1].link.dry_run is False

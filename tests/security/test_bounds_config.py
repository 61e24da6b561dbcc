"""Config and scenario files with bounds (issue 13 item 6): file size, alias expansion, nesting,
integer length, duplicate keys at any depth, bounded error text; every refusal is a clear
ConfigError / ScenarioError, and the CLI exits 2 with it before anything connects."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from companion.cli import app
from companion.config import MAX_ERROR_CHARS, load_config
from companion.errors import ConfigError
from sitl.scenario import ScenarioError, load_scenario
from yamlbounds import YamlLimits, YamlLoadError, load_yaml_text


def alias_bomb(levels: int = 9) -> str:
    """The classic "billion laughs": 9 ** levels strings from a few hundred bytes."""
    lines = ['a0: &a0 ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for i in range(1, levels):
        refs = ",".join([f"*a{i - 1}"] * 9)
        lines.append(f"a{i}: &a{i} [{refs}]")
    return "\n".join(lines) + f"\nsafety: *a{levels - 1}\n"


BAD = {
    "alias bomb": (alias_bomb(), "once aliases are expanded at line"),
    "5,001-digit integer": ("safety:\n  max_speed_m_s: " + "9" * 5001 + "\n",
                            "an integer of 5001 characters at line 2"),
    "2,000 nested brackets": ("safety: " + "[" * 2000 + "]" * 2000 + "\n",
                              "nested more than 64 levels deep"),
    "duplicate top-level key": ("safety:\n  max_speed_m_s: 2\nsafety:\n  max_speed_m_s: 19\n",
                                "duplicate key 'safety' at line 3, column 1 (first given at "
                                "line 1)"),
    "duplicate nested key": ("link:\n  audit:\n    enabled: true\n    enabled: false\n",
                             "duplicate key 'enabled' at line 4"),
    "duplicate key in a flow mapping": ("safety: {max_speed_m_s: 1, max_speed_m_s: 9}\n",
                                        "duplicate key 'max_speed_m_s'"),
    "recursive alias": ("safety: &s [*s]\n", "a recursive alias"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_unbounded_config_files_are_refused_with_the_reason(tmp_path: Path, case: str) -> None:
    text, expected = BAD[case]
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = str(info.value)
    assert message.startswith(f"{path}: ")
    assert expected in message
    assert len(message) <= MAX_ERROR_CHARS


def test_a_file_over_the_size_limit_is_refused_without_reading_it(tmp_path: Path) -> None:
    path = tmp_path / "big.yaml"
    with path.open("wb") as f:
        f.truncate(50 * 1024 * 1024)  # 50 MB (sparse: costs no disk)
    with pytest.raises(ConfigError, match=r"52428800 bytes; allowed: at most 262144 bytes"):
        load_config(path)


def test_dev_zero_and_other_non_files_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="/dev/zero: not a regular file"):
        load_config("/dev/zero")
    import os

    fifo = tmp_path / "pipe.yaml"
    os.mkfifo(fifo)
    with pytest.raises(ConfigError, match="not a regular file"):
        load_config(fifo)  # refused before open(), which would block on a FIFO


def test_a_duplicated_section_is_no_longer_silently_merged() -> None:
    with pytest.raises(YamlLoadError, match="duplicate key 'safety'"):
        load_yaml_text("safety: {}\nsafety: {}\n", "t.yaml")


def test_ordinary_aliases_and_merge_keys_still_work() -> None:
    text = (
        "base: &base {max_speed_m_s: 2.0, max_yaw_rate_deg_s: 30}\n"
        "safety:\n  <<: *base\n  max_speed_m_s: 1.5\n"
        "list: [*base, *base]\n"
    )
    data = load_yaml_text(text, "t.yaml")
    assert data["safety"] == {"max_speed_m_s": 1.5, "max_yaw_rate_deg_s": 30}
    assert data["list"] == [data["base"], data["base"]]


def test_the_expansion_limit_counts_every_use_of_an_alias() -> None:
    limits = YamlLimits(max_nodes=2000)
    assert len(load_yaml_text(alias_bomb(3), "t.yaml", limits)["safety"]) == 9  # ~1,750 nodes
    with pytest.raises(YamlLoadError, match="more than 2000 values"):
        load_yaml_text(alias_bomb(4), "t.yaml", limits)  # ~15,000 nodes


def test_the_error_text_is_bounded_however_many_problems(tmp_path: Path) -> None:
    path = tmp_path / "many.yaml"
    path.write_text("safety:\n" + "".join(f"  key_{i}: {'x' * 100}\n" for i in range(300)))
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = str(info.value)
    assert len(message) <= MAX_ERROR_CHARS
    assert "(300 problem(s))" in message and "more problem(s) not shown" in message


@pytest.mark.parametrize("case", ["alias bomb", "5,001-digit integer", "2,000 nested brackets",
                                  "duplicate top-level key"])
@pytest.mark.parametrize("command", [["run", "--config"], ["config", "check"]])
def test_the_cli_exits_2_with_one_clear_line(
    tmp_path: Path, case: str, command: list[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    def forbidden(config: object) -> None:
        raise AssertionError("a vehicle link was built from a bad config")

    monkeypatch.setattr("companion.vehicle.open_link", forbidden)
    text, expected = BAD[case]
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    result = CliRunner().invoke(app, [*command, str(path)])
    assert result.exit_code == 2
    assert result.output.startswith(f"error: {path}: ")
    assert expected in result.output
    assert "Traceback" not in result.output and len(result.output) <= MAX_ERROR_CHARS + 10


def test_the_cli_refuses_dev_zero_with_exit_2() -> None:
    result = CliRunner().invoke(app, ["config", "check", "/dev/zero"])
    assert result.exit_code == 2
    assert "/dev/zero: not a regular file" in result.output


@pytest.mark.parametrize("case", ["alias bomb", "duplicate top-level key", "recursive alias"])
def test_scenario_files_use_the_same_bounded_loader(tmp_path: Path, case: str) -> None:
    text, expected = BAD[case]
    path = tmp_path / "bad.yaml"
    path.write_text(text.replace("safety", "targets"))
    with pytest.raises(ScenarioError, match="not valid YAML") as info:
        load_scenario(path)
    assert expected.replace("safety", "targets") in str(info.value)


def test_a_duplicate_key_in_a_scenario_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "dup.yaml"
    path.write_text("base: sym2\nseed: 1\nseed: 2\n")
    with pytest.raises(ScenarioError, match="duplicate key 'seed' at line 3"):
        load_scenario(path)

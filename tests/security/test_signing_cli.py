"""`companion signing keygen` and `provision` as a user meets them: refusals are clear, exit 2."""

from __future__ import annotations

import stat
from pathlib import Path

from typer.testing import CliRunner

from companion.cli import app

runner = CliRunner()


def test_keygen_writes_an_owner_only_key_and_never_overwrites(tmp_path: Path) -> None:
    key = tmp_path / "link.key"
    result = runner.invoke(app, ["signing", "keygen", "--key-file", str(key)])
    assert result.exit_code == 0, result.output
    assert stat.S_IMODE(key.stat().st_mode) == 0o600
    first = key.read_text()
    again = runner.invoke(app, ["signing", "keygen", "--key-file", str(key)])
    assert again.exit_code == 2 and "refusing to overwrite" in again.output
    assert key.read_text() == first


def test_provision_refuses_a_readable_key_and_a_config_without_one(tmp_path: Path) -> None:
    key = tmp_path / "link.key"
    runner.invoke(app, ["signing", "keygen", "--key-file", str(key)])
    key.chmod(0o640)
    cfg = tmp_path / "c.yaml"
    cfg.write_text(f"link:\n  signing:\n    key_file: {key}\n")
    result = runner.invoke(app, ["signing", "provision", "--config", str(cfg)])
    assert result.exit_code == 2
    assert "group or others (mode 0640)" in result.output and "chmod 600" in result.output
    plain = tmp_path / "plain.yaml"
    plain.write_text("link:\n  connect_timeout_s: 5\n")
    result = runner.invoke(app, ["signing", "provision", "--config", str(plain)])
    assert result.exit_code == 2 and "link.signing.key_file is not set" in result.output


def test_service_config_with_a_readable_key_is_refused_at_connect(tmp_path: Path) -> None:
    """The key is checked when the link opens (before MAVSDK is even created)."""
    import asyncio

    import pytest

    from companion.config import parse_config
    from companion.vehicle.mavsdk_link import MavsdkLink
    from companion.vehicle.signing import KeyFileError

    key = tmp_path / "link.key"
    runner.invoke(app, ["signing", "keygen", "--key-file", str(key)])
    key.chmod(0o604)
    cfg = parse_config({"link": {"address": "udpin://127.0.0.1:0", "connect_timeout_s": 1.0,
                                 "signing": {"key_file": str(key)}}}).link
    link = MavsdkLink(cfg)
    with pytest.raises(KeyFileError, match="group or others"):
        asyncio.run(link.connect())
    asyncio.run(link.close())

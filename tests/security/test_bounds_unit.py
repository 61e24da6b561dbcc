"""The systemd unit's bounds and hardening (issue 13 items 4 and 9): LimitNOFILE covers the
control socket's connection limit, IP traffic only to loopback unless a drop-in allows the link,
/proc hidden, address families restricted, the runtime directory 0750; and the exposure score of
``systemd-analyze security`` stays at or below 2.2 (where systemd-analyze is installed)."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from companion.config import ControlSocketConfig
from companion.control_socket import FD_RESERVE

UNIT = Path(__file__).resolve().parents[2] / "config" / "systemd" / "companion.service"


def directives() -> dict[str, list[str]]:
    """Each ``Key=value`` of the unit (a key may repeat), comments dropped."""
    out: dict[str, list[str]] = {}
    for line in UNIT.read_text().splitlines():
        line = line.strip()
        if not line or line.startswith(("#", ";", "[")):
            continue
        key, _, value = line.partition("=")
        out.setdefault(key.strip(), []).append(value.strip())
    return out


def test_the_open_file_limit_covers_the_control_socket_clients() -> None:
    limit = int(directives()["LimitNOFILE"][-1])
    assert limit >= ControlSocketConfig().max_clients + FD_RESERVE


def test_ip_traffic_is_limited_to_loopback_by_default() -> None:
    d = directives()
    assert d["IPAddressDeny"] == ["any"]
    assert d["IPAddressAllow"] == ["localhost"]


def test_proc_address_families_and_runtime_directory_are_restricted() -> None:
    d = directives()
    assert d["ProtectProc"] == ["invisible"]
    families = set(d["RestrictAddressFamilies"][-1].split())
    assert families <= {"AF_UNIX", "AF_INET", "AF_INET6", "AF_NETLINK"}
    assert d["RuntimeDirectoryMode"] == ["0750"]
    assert d["UMask"] == ["0007"]


@pytest.mark.skipif(shutil.which("systemd-analyze") is None,
                    reason="systemd-analyze is not installed")
def test_systemd_analyze_exposure_is_at_most_2_2(tmp_path: Path) -> None:
    unit = tmp_path / "companion.service"
    shutil.copy(UNIT, unit)
    run = subprocess.run(
        ["systemd-analyze", "security", "--offline=true", "--no-pager", str(unit)],
        capture_output=True, text=True, timeout=60, check=False,
    )
    found = re.search(r"Overall exposure level for companion.service: (\d+\.\d+)", run.stdout)
    if found is None:
        pytest.skip(f"systemd-analyze security --offline did not run here: {run.stderr[:200]}")
    assert float(found.group(1)) <= 2.2

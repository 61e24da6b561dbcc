"""journald-friendly logging: under systemd (stderr is the JOURNAL_STREAM) lines carry a <N>
priority prefix and no timestamp of ours; elsewhere plain timestamped lines."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
from pathlib import Path

import pytest

from companion.logs import (
    JournalFormatter,
    configure_logging,
    parse_level,
    stderr_is_journal,
    syslog_priority,
)


def _journal_env(fd: int) -> dict[str, str]:
    st = os.fstat(fd)
    return {"JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino}"}


def test_priorities_follow_syslog() -> None:
    levels = [logging.DEBUG, logging.INFO, logging.WARNING, logging.ERROR, logging.CRITICAL]
    assert [syslog_priority(level) for level in levels] == [7, 6, 4, 3, 2]


def test_journal_stream_is_recognised_only_for_the_named_file(tmp_path: Path) -> None:
    with (tmp_path / "a").open("w") as a, (tmp_path / "b").open("w") as b:
        assert stderr_is_journal(a, _journal_env(a.fileno()))
        assert not stderr_is_journal(b, _journal_env(a.fileno()))  # stderr redirected elsewhere
        assert not stderr_is_journal(a, {})
        assert not stderr_is_journal(a, {"JOURNAL_STREAM": "garbage"})


def test_every_line_of_a_traceback_carries_the_priority() -> None:
    try:
        raise RuntimeError("boom")
    except RuntimeError:
        record = logging.LogRecord(
            "companion.x", logging.ERROR, __file__, 1, "failed: %s", ("it",), sys.exc_info()
        )
    lines = JournalFormatter().format(record).splitlines()
    assert lines[0] == "<3>companion.x: failed: it"
    assert len(lines) > 2 and all(line.startswith("<3>") for line in lines)


@pytest.mark.parametrize("journal", [True, False])
def test_companion_run_logs_for_the_journal_only_under_systemd(
    tmp_path: Path, journal: bool
) -> None:
    """The real `companion run` (a config that cannot connect: no vehicle on the port)."""
    config = tmp_path / "c.yaml"
    config.write_text(
        'link: {address: "udpin://127.0.0.1:9", connect_timeout_s: 0.5}\n'
        "recorder: {enabled: false}\ncontrol_socket: {enabled: false}\n"
    )
    err_path = tmp_path / "stderr"
    with err_path.open("w") as err:
        env = {k: v for k, v in os.environ.items() if k != "JOURNAL_STREAM"}
        if journal:
            env.update(_journal_env(err.fileno()))
        proc = subprocess.run(
            [sys.executable, "-m", "companion", "run", "--config", str(config)],
            stdout=subprocess.DEVNULL, stderr=err, env=env, timeout=120, check=False,
            cwd=tmp_path,
        )  # fmt: skip
    assert proc.returncode == 1
    lines = err_path.read_text().splitlines()
    assert lines
    if journal:
        assert all(line[:3] in {"<7>", "<6>", "<4>", "<3>", "<2>"} for line in lines), lines
        assert not any(line[3:7].isdigit() for line in lines)  # no timestamp of ours
        assert "<6>companion.service: service stopped" in lines
        assert lines[-1].startswith("<3>error: connect: no autopilot heartbeat")
    else:
        logged = lines[:-1]
        assert logged and all(line[:4].isdigit() and line[4] == "-" for line in logged), lines
        assert logged[-1].endswith(" INFO companion.service: service stopped")
        assert lines[-1].startswith("error: connect: no autopilot heartbeat")


def test_configure_logging_and_levels(tmp_path: Path) -> None:
    with (tmp_path / "log").open("w") as f:
        assert configure_logging(logging.INFO, stream=f, environ=_journal_env(f.fileno()))
        logging.getLogger("companion.t").warning("hello")
        f.flush()
        assert (tmp_path / "log").read_text() == "<4>companion.t: hello\n"
        assert not configure_logging(logging.INFO, stream=f, environ={})
    logging.getLogger().handlers.clear()
    assert parse_level("debug") == logging.DEBUG
    with pytest.raises(ValueError, match="allowed: debug, info, warning, error"):
        parse_level("loud")

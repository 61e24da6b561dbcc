"""Flight recorder: round trip, Foxglove-readable MCAP, dropping queue, crash safety."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from companion.errors import LogReadError, RecorderError
from companion.recorder import (
    FlightRecorder,
    RecorderConfig,
    channels,
    decode_array,
    decode_image,
    log_segments,
    read_log,
)
from tests.io.scenes import scene_frame

ROOT = Path(__file__).resolve().parents[2]


def _write_sample(path: Path, n: int = 10, **cfg) -> FlightRecorder:
    rec = FlightRecorder.open(path, RecorderConfig(**cfg))
    for i in range(n):
        t = 1000.0 + i * 0.1
        rec.log(channels.TELEMETRY, t, {"position_ned_m": [i, 0, -2], "yaw_deg": 0.0})
        rec.log_image(channels.IMAGE, t, scene_frame(i).image_bgr, seq=i, t_capture_s=t - 0.01)
        rec.log_array(channels.EVIDENCE, t, np.full((6, 8), 0.5, np.float32))
        rec.log_array(channels.ACTIVITY, t, np.arange(6, dtype=np.float32) / 7, encoding="raw")
    rec.close()
    return rec


def test_round_trip_of_every_message_kind(tmp_path):
    rec = _write_sample(tmp_path / "log")
    assert rec.stats().written == 40 and rec.stats().dropped == 0
    records = list(read_log(tmp_path / "log"))
    by = {c: [r for r in records if r.channel == c] for c in {r.channel for r in records}}
    assert len(by[channels.TELEMETRY]) == 10
    assert by[channels.TELEMETRY][3].message["position_ned_m"] == [3, 0, -2]
    assert by[channels.TELEMETRY][3].t_s == pytest.approx(1000.3)
    image = by[channels.IMAGE][2]
    assert image.message["seq"] == 2 and image.message["t_capture_s"] == pytest.approx(1000.19)
    decoded = decode_image(image.message)
    original = scene_frame(2).image_bgr
    assert decoded.shape == original.shape
    assert np.abs(decoded.astype(int) - original).mean() < 6  # JPEG at quality 90
    np.testing.assert_allclose(decode_array(by[channels.EVIDENCE][0].message), 0.5, atol=1 / 255)
    np.testing.assert_array_equal(
        decode_array(by[channels.ACTIVITY][0].message), np.arange(6, dtype=np.float32) / 7
    )
    assert by[channels.RECORDER_STATS][-1].message["dropped"] == 0
    assert list(read_log(tmp_path / "log", channels=[channels.IMAGE])) == by[channels.IMAGE]


def test_segments_are_standard_mcap_with_json_schemas(tmp_path):
    _write_sample(tmp_path / "log")
    (segment,) = log_segments(tmp_path / "log")
    with open(segment, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None  # a complete file: indexed, seekable
        schemas = {s.name: s for s in summary.schemas.values()}
        topics = {c.topic: c for c in summary.channels.values()}
        for _schema, channel, message in reader.iter_messages():
            assert channel.message_encoding == "json"
            json.loads(message.data)
    assert schemas["foxglove.CompressedImage"].encoding == "jsonschema"
    json.loads(schemas["foxglove.CompressedImage"].data)
    image_schema = summary.schemas[topics[channels.IMAGE].schema_id]
    assert image_schema.name == "foxglove.CompressedImage"


def test_segments_rotate(tmp_path):
    rec = FlightRecorder.open(tmp_path / "log", RecorderConfig(segment_s=1.0))
    threading.Event().wait(1.2)
    rec.log(channels.TELEMETRY, 1.0, {"i": 1})
    rec.close()
    segments = log_segments(tmp_path / "log")
    assert len(segments) == 2 and rec.stats().segments == 2
    assert [r.message for r in read_log(tmp_path / "log", [channels.TELEMETRY])] == [{"i": 1}]


def test_a_full_queue_drops_and_counts_never_blocks(tmp_path):
    rec = FlightRecorder.open(tmp_path / "log", RecorderConfig(queue_size=8))
    gate, entered = threading.Event(), threading.Event()
    real_encode = rec._encode

    def stuck_encode(item):
        entered.set()
        gate.wait()
        return real_encode(item)

    rec._encode = stuck_encode  # the writer thread is stuck on its first message
    rec.log(channels.TELEMETRY, 0.0, {"i": -1})
    assert entered.wait(5.0)
    accepted = [rec.log(channels.TELEMETRY, float(i), {"i": i}) for i in range(20)]
    assert accepted == [True] * 8 + [False] * 12
    assert rec.stats().dropped == 12
    assert rec.stats().dropped_by_channel == {channels.TELEMETRY: 12}
    gate.set()
    rec.close()
    got = [r.message["i"] for r in read_log(tmp_path / "log", [channels.TELEMETRY])]
    assert got == [-1, *range(8)]


def test_close_is_idempotent_and_logging_after_close_is_refused(tmp_path):
    rec = FlightRecorder.open(tmp_path / "log")
    rec.close()
    rec.close()
    assert rec.log(channels.TELEMETRY, 0.0, {}) is False


def test_open_refuses_an_existing_log(tmp_path):
    _write_sample(tmp_path / "log", n=1)
    with pytest.raises(RecorderError, match="already holds a log"):
        FlightRecorder.open(tmp_path / "log")


def test_unencodable_message_is_counted_not_fatal(tmp_path):
    rec = FlightRecorder.open(tmp_path / "log")
    rec.log_array("/bad", 0.0, np.zeros((2, 2, 2)))  # png needs 2-D
    rec.log(channels.TELEMETRY, 1.0, {"ok": True})
    rec.close()
    assert rec.stats().encode_errors == 1
    assert [r.message for r in read_log(tmp_path / "log", [channels.TELEMETRY])] == [{"ok": True}]


def test_truncated_segments_read_as_a_prefix(tmp_path):
    _write_sample(tmp_path / "log", chunk_size_bytes=4096)
    (segment,) = log_segments(tmp_path / "log")
    full = [(r.channel, r.t_s) for r in read_log(segment)]
    data = segment.read_bytes()
    cut_path = tmp_path / "cut.mcap"
    previous = -1
    for fraction in (0.1, 0.3, 0.5, 0.7, 0.9, 0.99):
        cut_path.write_bytes(data[: int(len(data) * fraction)])
        got = [(r.channel, r.t_s) for r in read_log(cut_path)]
        assert got == full[: len(got)]
        assert len(got) >= previous
        previous = len(got)
    assert previous > len(full) // 2


def test_missing_log_is_a_clear_error(tmp_path):
    with pytest.raises(LogReadError, match="no such file"):
        list(read_log(tmp_path / "nope"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(LogReadError, match="no .mcap"):
        list(read_log(tmp_path / "empty"))


WRITER = textwrap.dedent(
    """
    import sys
    import numpy as np
    from companion.recorder import FlightRecorder, RecorderConfig, channels
    rec = FlightRecorder.open(sys.argv[1], RecorderConfig(flush_interval_s=0.05, segment_s=1.0))
    image = np.zeros((72, 128, 3), np.uint8)
    i = 0
    while True:
        rec.log(channels.TELEMETRY, 1000.0 + i, {"i": i})
        rec.log_image(channels.IMAGE, 1000.0 + i, image, seq=i)
        if i % 10 == 9:
            rec.flush()
            print(i, flush=True)
        i += 1
    """
)


@pytest.mark.timeout(60)
def test_sigkill_leaves_a_log_readable_up_to_the_last_flush(tmp_path):
    log = tmp_path / "log"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(log)], cwd=ROOT, env=env,
        stdout=subprocess.PIPE, text=True,
    )
    try:
        flushed = -1
        assert proc.stdout is not None
        while flushed < 1500:  # spans several segments (segment_s = 1)
            line = proc.stdout.readline()
            assert line, "the writer subprocess died"
            flushed = int(line)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        if proc.stdout is not None:
            proc.stdout.close()
    got = [r.message["i"] for r in read_log(log, [channels.TELEMETRY])]
    assert got[: flushed + 1] == list(range(flushed + 1))
    assert got == list(range(len(got)))  # in order, nothing lost before the end
    with open(log_segments(log)[-1], "rb") as f:  # the last segment was cut off: no footer
        assert not f.read().endswith(b"\x89MCAP0\r\n")


def test_control_step_message_without_capture_time_replays_by_seq():
    from companion.recorder.channels import control_step_message
    from companion.types import ControllerOutput, DecisionPhase, VelocityCommand

    out = ControllerOutput(VelocityCommand(1.0, 0.0, 0.0, 5.0), DecisionPhase.COMMITTED,
                           complex(-0.5, 0.1), (1.0, 0.0, 0.0), 0.1, True)
    msg = control_step_message(7, 0.05, out)
    assert msg["seq"] == 7 and msg["dt_s"] == 0.05 and "t_capture_s" not in msg
    assert msg["committed_now"] is True and msg["eigenvalue_im"] == pytest.approx(0.1)
    json.dumps(msg)
    assert control_step_message(7, 0.05, out, t_capture_s=3.5)["t_capture_s"] == 3.5

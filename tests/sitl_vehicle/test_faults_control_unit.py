"""Fault scheduling/validation, the control endpoint's protocol and the truth reader, on fakes."""

from __future__ import annotations

import asyncio
import json

import pytest

from sitl.control import ControlServer
from sitl.faults import Fault, FaultError, FaultInjector, validate_fault
from sitl.truth import TruthWriter, events, read_truth

MODES = ("POSCTL", "HOLD", "LAND")


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


class FakeLink:
    rx_up = True
    tx_up = True

    @property
    def link_up(self):
        return self.rx_up and self.tx_up


class FakeVehicle:
    def __init__(self) -> None:
        self.switched: list[str | None] = []
        self.battery: list[float] = []

    def pilot_switch(self, mode_name=None):
        self.switched.append(mode_name)

    def drain_battery_to(self, remaining_frac):
        self.battery.append(remaining_frac)


class FakeCamera:
    def __init__(self) -> None:
        self.injected: list[Fault] = []

    def validate(self, fault):
        if fault.params.get("bad"):
            raise FaultError("bad camera params")

    def inject(self, fault):
        self.injected.append(fault)


def make(camera=True):
    clock, link, vehicle, cam, log = FakeClock(), FakeLink(), FakeVehicle(), FakeCamera(), []
    inj = FaultInjector(
        link, vehicle, MODES, clock, lambda n, f: log.append((n, f)), cam if camera else None
    )
    return inj, clock, link, vehicle, cam, log


def test_validation_names_what_is_wrong():
    with pytest.raises(FaultError, match="allowed"):
        validate_fault("meteor", 1, {}, MODES)
    with pytest.raises(FaultError, match="duration_s > 0"):
        validate_fault("link_loss", 0, {}, MODES)
    with pytest.raises(FaultError, match="duration_s must be"):
        validate_fault("link_loss", float("nan"), {}, MODES)
    with pytest.raises(FaultError, match="mode 'ACRO' unknown"):
        validate_fault("mode_switch", 0, {"mode": "ACRO"}, MODES)
    with pytest.raises(FaultError, match="remaining_percent"):
        validate_fault("low_battery", 0, {"remaining_percent": 150}, MODES)
    with pytest.raises(FaultError, match="unknown params"):
        validate_fault("low_battery", 0, {"percent": 5}, MODES)
    validate_fault("mode_switch", 0, {"mode": "hold"}, MODES)


async def test_scheduled_link_loss_cuts_and_restores_the_link():
    inj, clock, link, *_, log = make()
    inj.schedule(Fault("link_loss", 1.0, 2.0))
    inj.schedule(Fault("link_loss", 2.0, 2.0))  # overlapping: link back only after both end
    inj._process_due()
    assert link.link_up
    for t, up in ((1.0, False), (2.0, False), (3.0, False), (3.9, False), (4.0, True)):
        clock.t = t
        inj._process_due()
        assert link.link_up is up, t
    assert [n for n, _ in log] == ["fault_begin", "fault_begin", "fault_end", "fault_end"]


def test_one_way_link_loss():
    inj, clock, link, *_ = make()
    inj.trigger("link_loss", 1.0, {"direction": "out"})
    assert link.rx_up and not link.tx_up
    inj.trigger("link_loss", 0.5, {"direction": "in"})
    assert not link.rx_up and not link.tx_up
    clock.t = 0.5
    inj._process_due()
    assert link.rx_up and not link.tx_up
    clock.t = 1.0
    inj._process_due()
    assert link.link_up
    with pytest.raises(FaultError, match="direction"):
        inj.trigger("link_loss", 1.0, {"direction": "sideways"})


async def test_vehicle_and_camera_faults_are_dispatched():
    inj, clock, link, vehicle, cam, log = make()
    inj.trigger("mode_switch", params={"mode": "HOLD"})
    inj.trigger("low_battery")
    inj.trigger("camera_freeze", 1.5)
    assert vehicle.switched == ["HOLD"] and vehicle.battery == [0.06]
    assert [f.kind for f in cam.injected] == ["camera_freeze"] and cam.injected[
        0
    ].source == "control"
    with pytest.raises(FaultError, match="bad camera"):
        inj.trigger("frame_drop", 1.0, {"bad": True})


async def test_camera_fault_without_camera_is_refused():
    inj, *_ = make(camera=False)
    with pytest.raises(FaultError, match="without a camera"):
        inj.trigger("corrupt_frames", 1.0)


async def test_run_applies_scheduled_faults_on_time():
    clock_t0 = asyncio.get_running_loop().time()
    log: list = []
    link = FakeLink()
    inj = FaultInjector(
        link,
        FakeVehicle(),
        MODES,
        lambda: asyncio.get_running_loop().time() - clock_t0,
        lambda n, f: log.append((n, f)),
    )
    inj.schedule(Fault("link_loss", 0.05, 0.3))
    task = asyncio.create_task(inj.run())
    await asyncio.sleep(0.2)
    assert not link.link_up
    await asyncio.sleep(0.4)
    assert link.link_up
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    assert [n for n, _ in log] == ["fault_begin", "fault_end"]


def test_control_protocol_replies():
    inj, *_ = make()
    server = ControlServer(inj, lambda: {"mode": "HOLD"})
    assert server.handle_line(b'{"fault": "link_loss", "duration_s": 2}')["ok"]
    assert server.handle_line(b'{"cmd": "status"}') == {"ok": True, "mode": "HOLD"}
    for line, needle in (
        (b"not json", "not JSON"),
        (b"[1, 2]", "JSON object"),
        (b'{"fault": "link_loss"}', "duration_s > 0"),
        (b'{"fault": "link_loss", "duration_s": 1, "when": 3}', "unknown keys"),
        (b'{"cmd": "reboot"}', "expected"),
        (b"\xff\xfe", "not JSON"),
    ):
        reply = server.handle_line(line)
        assert not reply["ok"] and needle in reply["error"], reply


async def test_control_server_over_tcp_survives_bad_clients():
    inj, *_ = make()
    server = ControlServer(inj, lambda: {"mode": "HOLD"})
    await server.start()
    try:
        r, w = await asyncio.open_connection("127.0.0.1", server.port)
        w.write(b"garbage\n" + b'{"cmd": "status"}\n')
        await w.drain()
        assert not json.loads(await r.readline())["ok"]
        assert json.loads(await r.readline())["ok"]
        w.write(b"x" * 100_000 + b"\n")  # over the line limit: error then close
        await w.drain()
        assert "longer" in json.loads(await r.readline())["error"]
        w.close()
        r2, w2 = await asyncio.open_connection("127.0.0.1", server.port)
        w2.write(b'{"cmd": "status"}\n')
        await w2.drain()
        assert json.loads(await r2.readline())["ok"]
        w2.close()
    finally:
        await server.close()
        await server.close()  # idempotent


def test_truth_lines_are_flushed_and_a_torn_line_is_skipped(tmp_path):
    path = tmp_path / "t.jsonl"
    w = TruthWriter(path)
    w.write("state", {"t_s": 0.1, "position_ned_m": (1.0, 2.0, -3.0)})
    w.write("failsafe", {"t_s": 1.2, "kind": "offboard_loss"})
    # Without closing: what a killed process leaves behind is readable.
    assert [r["event"] for r in read_truth(path)] == ["state", "failsafe"]
    with path.open("a") as f:
        f.write('{"event": "sta')
    records = read_truth(path)
    assert len(records) == 2 and records[0]["position_ned_m"] == [1.0, 2.0, -3.0]
    assert events(records, "failsafe")[0]["kind"] == "offboard_loss"
    assert "wall_time_s" in records[0]
    w.close()
    w.close()

"""The runner with its camera: scheduled vehicle and camera faults happen on time; every
shipped scenario's fault schedule is accepted."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from sitl.faults import validate_fault
from sitl.runner import SitlError, SitlOptions, make_flavour, run_sitl
from sitl.scenario import FaultSpec, TargetSpec, list_scenarios, load_scenario
from sitl.truth import events, read_truth
from tests.sitl_vehicle.helpers import (
    RawGcs,
    free_udp_port,
    loopback_options,
    scenario,
    stream_setpoints,
    take_off,
)

pytestmark = pytest.mark.sitl


@pytest.mark.parametrize("name", list_scenarios())
def test_shipped_scenario_faults_are_valid_for_the_vehicle(name):
    s = load_scenario(name)
    modes = make_flavour(s.autopilot).modes.names
    for f in s.faults:
        validate_fault(f.kind, f.duration_s, dict(f.params), modes)


async def test_scheduled_faults_reach_vehicle_and_camera_on_time(tmp_path):
    faults = (
        FaultSpec(kind="camera_freeze", at_s=0.4, duration_s=0.6),
        FaultSpec(kind="mode_switch", at_s=0.5, params={"mode": "LAND"}),
    )
    sc = scenario().model_copy(update={"faults": faults})
    opts = loopback_options(tmp_path / "truth.jsonl")
    async with run_sitl(opts, scenario=sc) as sitl:
        await asyncio.sleep(0.8 - sitl.t_s())
        active = sitl.camera.active_faults()
        mode = sitl.autopilot.mode.name
        await asyncio.sleep(1.6 - sitl.t_s())
        still = sitl.camera.active_faults()
        frames = sitl.camera.frames_delivered
    records = read_truth(tmp_path / "truth.jsonl")
    assert active == ("camera_freeze",) and still == () and mode == "LAND" and frames > 0
    begins = {r["kind"]: r["t_s"] for r in events(records, "fault_begin")}
    ends = {r["kind"]: r["t_s"] for r in events(records, "fault_end")}
    assert begins["camera_freeze"] == pytest.approx(0.4, abs=0.2)
    assert ends["camera_freeze"] == pytest.approx(1.0, abs=0.2)
    assert begins["mode_switch"] == pytest.approx(0.5, abs=0.2)
    assert events(records, "mode_change")[-1]["source"] == "pilot"


async def test_busy_port_is_a_clear_error(tmp_path):
    port = free_udp_port()
    opts = SitlOptions(
        mavlink_port=port,
        bind_port=0,
        control_port=0,
        camera=False,
        truth_path=tmp_path / "a.jsonl",
    )
    async with run_sitl(opts, scenario=scenario()) as first:
        clash = SitlOptions(
            mavlink_port=port,
            bind_port=first.endpoint.bind_port,
            control_port=0,
            camera=False,
            truth_path=tmp_path / "b.jsonl",
        )
        with pytest.raises(SitlError, match="cannot bind MAVLink UDP"):
            async with run_sitl(clash, scenario=scenario()):
                pass


def test_bad_options_are_rejected():
    with pytest.raises(SitlError, match="instance"):
        SitlOptions(instance=-1)
    with pytest.raises(SitlError, match="autopilot"):
        SitlOptions(autopilot="inav")  # type: ignore[arg-type]
    with pytest.raises(SitlError, match="mavlink_port"):
        SitlOptions(mavlink_port=0)
    assert SitlOptions(instance=3).port("mavlink_port") == 14543
    assert SitlOptions(instance=3).port("bind_port") == 14583
    assert SitlOptions(instance=3).port("camera_port") == 5603
    assert SitlOptions(instance=3).port("control_port") == 14603


def test_default_ports_of_parallel_instances_never_collide():
    """Every allowed instance number gets its own UDP and TCP ports: no instance sends its
    MAVLink to another's vehicle, no two servers share a port."""
    allowed = []
    for n in range(100):
        try:
            allowed.append(SitlOptions(instance=n))
        except SitlError as exc:
            assert "instance" in str(exc)
    assert len(allowed) >= 10  # enough for parallel runs
    udp = [o.port(k) for o in allowed for k in ("mavlink_port", "bind_port")]
    tcp = [o.port(k) for o in allowed for k in ("camera_port", "control_port")]
    assert len(set(udp)) == len(udp) and len(set(tcp)) == len(tcp)


async def test_unknown_scenario_is_a_clear_error(tmp_path):
    with pytest.raises(SitlError, match="unknown scenario"):
        async with run_sitl(SitlOptions(scenario="nope", truth_path=tmp_path / "t.jsonl")):
            pass


async def test_target_reached_only_in_the_air_and_setpoint_rate_in_truth(tmp_path):
    targets = (
        TargetSpec(id="beside", radius_m=0.2, position_ned_m=(0.0, 0.4, -0.2), reach_radius_m=0.5),
        TargetSpec(
            id="vanishing",
            radius_m=0.2,
            position_ned_m=(0.0, -0.4, -0.2),
            reach_radius_m=0.5,
            vanish_on_reach=True,
        ),
        TargetSpec(id="far", radius_m=0.5, position_ned_m=(30.0, 0.0, -2.5), reach_radius_m=1.0),
    )
    sc = scenario().model_copy(update={"targets": targets})
    opts = loopback_options(tmp_path / "truth.jsonl", camera=False, autopilot="px4")
    gcs = await RawGcs.listen(opts.mavlink_port)
    try:
        async with run_sitl(opts, scenario=sc) as sitl:
            await gcs.connected()
            await asyncio.sleep(0.5)  # on the ground within reach of "beside": not reached
            await take_off(gcs, "px4")
            await stream_setpoints(gcs, 0.0, 1.5)
            assert sitl.autopilot.in_air
    finally:
        gcs.close()
    records = read_truth(tmp_path / "truth.jsonl")
    reached = {r["id"]: r for r in events(records, "target_reached")}
    (lift,) = events(records, "takeoff")
    assert set(reached) == {"beside", "vanishing"}  # each once
    assert all(r["t_s"] >= lift["t_s"] and r["distance_m"] <= 0.5 for r in reached.values())
    rates = [
        r["setpoint_rate_hz"] for r in events(records, "state") if r["t_s"] > lift["t_s"] + 1.2
    ]
    assert rates and 15 <= max(rates) <= 22
    seen = [(r["t_s"], {t["id"] for t in r["targets"]}) for r in events(records, "targets")]
    assert all("vanishing" in ids for t, ids in seen if t <= reached["vanishing"]["t_s"])
    after = [ids for t, ids in seen if t > reached["vanishing"]["t_s"]]
    assert after and all(ids == {"beside", "far"} for ids in after)  # gone once reached
    assert 22 in [r["command"] for r in events(records, "command")]


@pytest.mark.parametrize(("seed_option", "seed"), [(None, 11), (5, 5)])
async def test_scenario_wind_noise_and_seed_reach_the_vehicle(tmp_path, seed_option, seed):
    sc = scenario(noise_m_s=0.25, wind_ned_m_s=(1.0, -2.0, 0.0)).model_copy(update={"seed": 11})
    opts = loopback_options(tmp_path / "truth.jsonl", camera=False, seed=seed_option)
    async with run_sitl(opts, scenario=sc) as sitl:
        config = sitl.autopilot.config
        first_draw = sitl.autopilot._rng.random()
    assert config.wind_ned_m_s == (1.0, -2.0, 0.0) and config.velocity_noise_m_s == 0.25
    (start,) = events(read_truth(tmp_path / "truth.jsonl"), "start")
    assert start["seed"] == seed
    assert first_draw == np.random.default_rng(seed).random()  # the noise comes from the seed

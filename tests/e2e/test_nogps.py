"""GPS-denied flight end to end: the paper's symmetric two-target mission flown by the real
service over real MAVSDK against the SITL vehicle without GPS (scenario ``nogps``: local position
only, no global position, no home position), with ``link.position_source: local`` from the
mission profile. Judged from the SITL's ground truth."""

from __future__ import annotations

import math

import pytest

from companion.missions.mission import fly_mission
from companion.missions.truth import Truth
from sitl.truth import read_truth

pytestmark = [pytest.mark.sitl, pytest.mark.slow]


async def test_nogps_mission_reaches_one_target_on_local_position(fly):
    flight = await fly("nogps")
    assert flight.spec.service_overrides()["link"]["position_source"] == "local"
    await fly_mission(flight)
    truth = Truth(read_truth(flight.truth_path))
    assert flight.failure is None, flight.failure
    reached = truth.reached()
    assert [r.target_id for r in reached] in (["left"], ["right"]), reached
    # the service's north/east (from LOCAL_POSITION_NED, relative to where it armed) followed
    # the vehicle: compared with the truth at the same wall times, while flying the mission
    flown = [
        (t, s["link"]) for t, s in flight.samples
        if flight.t_mission_start_s is not None and t >= flight.t_mission_start_s
        and s.get("link", {}).get("north_m") is not None
    ]
    assert len(flown) >= 5, "no position in the service's status during the mission"
    errors = []
    for t, link in flown:
        true_ned = truth.position_at(t)
        assert true_ned is not None
        errors.append(math.hypot(link["north_m"] - true_ned[0], link["east_m"] - true_ned[1]))
    assert max(errors) < 1.0, errors  # status sampling and the truth's 10 Hz both lag a little
    assert max(link["north_m"] for _, link in flown) > 5.0  # it flew toward the targets

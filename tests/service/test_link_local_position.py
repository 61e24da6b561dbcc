"""``link.position_source: local`` in the MAVSDK link, unit level: what one LOCAL_POSITION_NED
sample (MAVSDK's PositionVelocityNed) does to the telemetry snapshot, with a fake clock. The
real link against the SITL vehicle without GPS is in test_mavsdk_link_nogps.py."""

from __future__ import annotations

import math
from dataclasses import replace
from types import SimpleNamespace

import pytest

from companion.config import LinkConfig, ServiceConfig
from companion.vehicle.mavsdk_link import MavsdkLink


def _sample(n: float, e: float, d: float, vn: float = 0.0) -> SimpleNamespace:
    return SimpleNamespace(
        position=SimpleNamespace(north_m=n, east_m=e, down_m=d),
        velocity=SimpleNamespace(north_m_s=vn, east_m_s=0.0, down_m_s=0.0),
    )


def _link() -> tuple[MavsdkLink, list[float]]:
    now = [100.0]
    return MavsdkLink(LinkConfig(position_source="local"), clock=lambda: now[0]), now


def test_home_follows_the_vehicle_until_it_arms_then_stays() -> None:
    link, now = _link()
    link._on_local_position(_sample(10.0, -3.0, -0.1))  # local frame origin elsewhere (mocap)
    tel = link.telemetry()
    assert tel.home_set and (tel.north_m, tel.east_m, tel.relative_altitude_m) == (0.0, 0.0, 0.0)
    link._on_local_position(_sample(11.0, -3.0, -0.1))  # carried to the take-off spot, disarmed
    assert link.telemetry().north_m == 0.0
    link._tel = replace(link._tel, armed=True)  # armed: home is where it armed
    now[0] = 101.0
    link._on_local_position(_sample(14.0, 1.0, -2.6, vn=1.5))
    tel = link.telemetry()
    assert (tel.north_m, tel.east_m) == (3.0, 4.0) and tel.distance_from_home_m() == 5.0
    assert tel.relative_altitude_m == pytest.approx(2.5)  # height above where it armed
    assert tel.velocity_ned_m_s == (1.5, 0.0, 0.0) and tel.t_position_s == 101.0


def test_an_invalid_local_estimate_does_not_refresh_the_position() -> None:
    """NaN position (estimate lost): nothing changes, so the position ages and the envelope's
    staleness check stops motion, as it does when GPS is lost."""
    link, now = _link()
    link._on_local_position(_sample(1.0, 2.0, -3.0))
    before = link.telemetry()
    now[0] = 105.0
    link._on_local_position(_sample(math.nan, 2.0, -3.0))
    assert link.telemetry() == before and link.telemetry().position_age_s(now[0]) >= 5.0
    assert not link._local_position_fresh()


def test_position_source_is_validated_with_the_allowed_values() -> None:
    with pytest.raises(ValueError, match="position_source") as err:
        ServiceConfig.model_validate({"link": {"position_source": "gps"}})
    assert "global" in str(err.value) and "local" in str(err.value)
    assert LinkConfig().position_source == "global"  # GPS stays the default

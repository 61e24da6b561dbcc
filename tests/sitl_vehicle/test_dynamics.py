import math

import numpy as np
import pytest

from sitl.dynamics import (
    Demand,
    DynamicsParams,
    VehicleState,
    body_to_ned,
    gust_sample,
    is_landed,
    step,
    tilt_deg,
    wrap_deg,
)

P = DynamicsParams()
Z = np.zeros(3)


def run(state, v_ned, seconds, yaw_rate=0.0, params=P, wind=Z, rng=None, noise=0.0):
    n = int(round(seconds / 0.01))
    for _ in range(n):
        gust = gust_sample(rng, noise) if rng is not None else Z
        state = step(state, Demand(np.array(v_ned, float), yaw_rate), 0.01, params, wind, gust)
    return state


def airborne(alt_m=3.0, yaw=0.0):
    return VehicleState(np.array([0.0, 0.0, -alt_m]), Z.copy(), Z.copy(), yaw, 0.0, False)


def test_velocity_follows_first_order_response():
    s = run(airborne(), (1.0, 0, 0), P.velocity_tau_s)
    # one time constant: 1 - 1/e of the step (acceleration limit not reached at 1 m/s)
    assert s.velocity_ned_m_s[0] == pytest.approx(1 - math.exp(-1), abs=0.02)
    s = run(s, (1.0, 0, 0), 5 * P.velocity_tau_s)
    assert s.velocity_ned_m_s[0] == pytest.approx(1.0, abs=0.01)


def test_constant_velocity_displacement_after_settling_equals_command_times_time():
    s = run(airborne(), (1.0, 0, 0), 3.0)
    s = run(s, (0, 0, 0), 3.0)
    assert s.position_ned_m[0] == pytest.approx(3.0, abs=0.02)


def test_acceleration_and_speed_limits():
    s = run(airborne(), (100.0, 0, 0), 0.5)
    assert s.velocity_ned_m_s[0] == pytest.approx(P.max_accel_m_s2 * 0.5, rel=0.05)
    s = run(s, (100.0, 0, 0), 10.0)
    assert s.velocity_ned_m_s[0] == pytest.approx(P.max_speed_horizontal_m_s, rel=0.01)
    s = run(airborne(50.0), (0, 0, 100.0), 5.0)
    assert s.velocity_ned_m_s[2] == pytest.approx(P.max_descent_m_s, rel=0.01)


def test_ground_contact_stops_descent_and_sliding():
    s = run(airborne(1.0), (2.0, 0, 1.5), 5.0)
    assert s.position_ned_m[2] == 0.0
    assert s.on_ground and is_landed(s, P)
    x = s.position_ned_m[0]
    s = run(s, (2.0, 0, 0.5), 1.0)  # pushing into the ground and sideways: no motion
    assert s.position_ned_m[0] == x and s.position_ned_m[2] == 0.0


def test_climb_lifts_off():
    s = VehicleState.at_rest((0, 0, 0), 0)
    s = run(s, (0, 0, -1.0), 2.0)
    assert not s.on_ground and s.position_ned_m[2] < -1.0


def test_yaw_rate_response_and_wrap():
    s = run(airborne(), (0, 0, 0), 3.0, yaw_rate=60.0)
    assert s.yaw_rate_deg_s == pytest.approx(60.0, abs=0.5)
    assert -180 < s.yaw_deg <= 180
    assert s.yaw_deg == pytest.approx(wrap_deg(60 * 3.0 - 60 * P.yaw_rate_tau_s), abs=3.0)
    assert wrap_deg(190) == -170 and wrap_deg(-180) == 180


def test_body_to_ned_is_yaw_rotation():
    np.testing.assert_allclose(body_to_ned(1, 0, 0, 90), [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(body_to_ned(0, 1, 0, 90), [-1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(body_to_ned(1, 0, 0.5, -45), [0.7071068, -0.7071068, 0.5], atol=1e-6)


def test_tilt_follows_acceleration():
    s = run(airborne(yaw=90.0), body_to_ned(3, 0, 0, 90), 0.2)  # accelerating forward (east)
    pitch, roll = tilt_deg(s)
    assert pitch < -5 and abs(roll) < 1e-6
    s = run(airborne(yaw=0.0), (0, 3, 0), 0.2)  # accelerating right (east at yaw 0)
    pitch, roll = tilt_deg(s)
    assert roll > 5 and abs(pitch) < 1e-6


def test_deterministic_from_seed_and_noise_changes_path():
    a = run(airborne(), (1, 0, 0), 2.0, rng=np.random.default_rng(7), noise=0.2)
    b = run(airborne(), (1, 0, 0), 2.0, rng=np.random.default_rng(7), noise=0.2)
    c = run(airborne(), (1, 0, 0), 2.0, rng=np.random.default_rng(8), noise=0.2)
    np.testing.assert_array_equal(a.position_ned_m, b.position_ned_m)
    assert not np.allclose(a.position_ned_m, c.position_ned_m)


def test_wind_leaks_by_coupling():
    s = run(airborne(), (0, 0, 0), 5.0, wind=np.array([0, 5.0, 0]))
    assert s.velocity_ned_m_s[1] == pytest.approx(5.0 * P.wind_coupling, abs=0.01)


def test_bad_params_and_states_are_rejected():
    with pytest.raises(ValueError, match="velocity_tau_s"):
        DynamicsParams(velocity_tau_s=0)
    with pytest.raises(ValueError, match="wind_coupling"):
        DynamicsParams(wind_coupling=2)
    with pytest.raises(ValueError, match="position_ned_m"):
        VehicleState.at_rest((0, float("nan"), 0), 0)


def test_non_finite_demand_is_treated_as_stop():
    s = run(airborne(), (float("nan"), 0, 0), 1.0, yaw_rate=float("inf"))
    assert np.all(np.isfinite(s.position_ned_m)) and s.yaw_rate_deg_s == 0.0

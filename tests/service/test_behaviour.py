"""Target reached / local avoidance (stop, turn away, move off), sequential navigation with the
reached target suppressed by its estimated world position (yaw sectors without a position fix),
and the evidence-loss policy. Pure inputs and explicit times (a fake clock)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from companion.behaviour import (
    Behaviour,
    BehaviourEvent,
    BehaviourState,
    MissionRequest,
    SuppressedTarget,
    column_bearings_deg,
    disc_sector,
    sector_column_mask,
    suppression_column_mask,
)
from companion.config import BehaviourConfig
from companion.errors import InputError
from companion.types import ControllerOutput, DecisionPhase, VelocityCommand

SEEK = VelocityCommand(2.0, 0.0, 0.0, 5.0)


def out(share: float, *, phase: DecisionPhase = DecisionPhase.COMMITTED,
        direction: tuple[float, float, float] | None = (1.0, 0.0, 0.0)) -> ControllerOutput:
    cmd = VelocityCommand.zero() if phase is DecisionPhase.NO_EVIDENCE else SEEK
    return ControllerOutput(cmd, phase, -1 + 0j, direction, share)


def cfg(**kw: object) -> BehaviourConfig:
    base = {"reached_share": 0.4, "stop_s": 1.0, "turn_away_deg": 90.0, "turn_rate_deg_s": 30.0}
    return BehaviourConfig.model_validate({**base, **kw})


def test_column_bearings_are_symmetric_and_span_the_fov() -> None:
    b = column_bearings_deg(64, 90.0)
    assert b.shape == (64,)
    assert b[0] == pytest.approx(-b[-1])
    assert -45.0 < b[0] < -43.0 and np.all(np.diff(b) > 0)
    with pytest.raises(InputError):
        column_bearings_deg(0, 90.0)


def test_sector_mask_is_tied_to_the_world_bearing() -> None:
    # A target reached at bearing 30 deg: looking north it is right of centre...
    mask = sector_column_mask(64, 0.0, 90.0, [30.0], 10.0)
    cols = np.nonzero(mask)[0]
    assert cols.min() > 32 and mask.sum() > 0
    # ...looking at 30 deg it is in the middle; looking at 200 deg it is out of view.
    centre = np.nonzero(sector_column_mask(64, 30.0, 90.0, [30.0], 10.0))[0]
    assert abs(centre.mean() - 31.5) < 1.0
    assert not sector_column_mask(64, 200.0, 90.0, [30.0], 10.0).any()
    # Wrap-around at north.
    assert sector_column_mask(64, 355.0, 90.0, [5.0], 5.0).any()


def test_seeking_passes_the_controller_command_through() -> None:
    b = Behaviour(cfg(), 90.0)
    d = b.step(out(0.1), 0.0, 0.0)
    assert d.command == SEEK and d.state is BehaviourState.SEEKING and d.events == ()


def test_disc_sector_is_the_bearing_and_angular_radius_seen_from_a_point() -> None:
    bearing, half = disc_sector((0.0, 0.0), (10.0, 10.0), 2.0)
    assert bearing == pytest.approx(45.0)
    assert half == pytest.approx(math.degrees(math.asin(2.0 / math.hypot(10.0, 10.0))))
    bearing, half = disc_sector((5.0, 0.0), (0.0, 0.0), 2.5)  # due south, 30 deg half width
    assert abs(bearing) == pytest.approx(180.0) and half == pytest.approx(30.0)
    assert disc_sector((0.0, 0.0), (1.0, 0.0), 1.5) is None  # inside: every direction


def test_suppression_mask_follows_the_target_seen_from_a_new_position() -> None:
    target = SuppressedTarget(bearing_deg=0.0, position_ne_m=(10.0, 0.0), until_s=30.0)
    # Reached heading north; now 10 m east of it, heading north-west: the target is at bearing
    # -90 deg (west), 45 deg left of the nose, at the left edge of a 90 deg view...
    mask = suppression_column_mask(64, -45.0, 90.0, (10.0, 10.0), [target], 1.5, 30.0)
    cols = np.nonzero(mask)[0]
    assert cols.size and cols.max() < 8
    # ...heading west it is dead ahead, and it covers asin(1.5 / 10) = 8.6 deg either side,
    # not the stored north bearing's sector.
    mask = suppression_column_mask(64, -90.0, 90.0, (10.0, 10.0), [target], 1.5, 30.0)
    world = -90.0 + column_bearings_deg(64, 90.0)
    assert np.all(np.abs(world[mask] + 90.0) <= 8.7) and mask[31] and mask[32]
    assert not mask[:20].any() and not mask[44:].any()
    # Heading north from there (the old yaw sector's direction) nothing is hidden.
    assert not suppression_column_mask(64, 0.0, 90.0, (10.0, 10.0), [target], 1.5, 30.0).any()
    # Next to it (inside the disc) the whole view is that target: everything is hidden.
    assert suppression_column_mask(64, 123.0, 90.0, (10.5, 0.5), [target], 1.5, 30.0).all()


def test_suppression_mask_falls_back_to_the_yaw_sector_without_a_position() -> None:
    known = SuppressedTarget(bearing_deg=30.0, position_ne_m=(10.0, 0.0), until_s=30.0)
    unknown = SuppressedTarget(bearing_deg=30.0, position_ne_m=None, until_s=30.0)
    expected = sector_column_mask(64, 0.0, 90.0, [30.0], 10.0)
    nan = (math.nan, math.nan)
    for here, target in [(nan, known), (None, known), ((3.0, 4.0), unknown)]:
        got = suppression_column_mask(64, 0.0, 90.0, here, [target], 1.5, 10.0)
        assert np.array_equal(got, expected)


def test_reached_target_stop_turn_away_move_off_then_seek_the_next() -> None:
    b = Behaviour(cfg(move_off_m=2.5, move_off_speed_m_s=1.0), 90.0)
    # Target slightly right of the nose: reached at (5, 5), heading 10 deg.
    d = b.step(out(0.5, direction=(0.9, 0.3, 0.0)), 10.0, 0.0, (5.0, 5.0))
    assert BehaviourEvent.TARGET_REACHED in d.events
    assert d.command.is_zero() and d.state is BehaviourState.STOPPING
    assert b.targets_reached == 1
    bearing = 10.0 + np.degrees(np.arctan2(0.3, 0.9))
    (target,) = b.suppressed(0.1)
    assert target.bearing_deg == pytest.approx(bearing)
    # remembered 1 m (suppression.ahead_m) ahead along that bearing
    b_rad = math.radians(bearing)
    assert target.position_ne_m == pytest.approx((5.0 + math.cos(b_rad), 5.0 + math.sin(b_rad)))
    # Stops for stop_s even though the view is still full of target (it drifts a bit closer).
    assert b.step(out(0.9), 10.0, 0.9, (5.3, 5.1)).command.is_zero()
    # Then turns away, to the left (the target was on the right).
    d = b.step(out(0.9), 10.0, 1.0, (5.3, 5.1))
    assert d.state is BehaviourState.TURNING_AWAY
    assert d.command.yawspeed_deg_s == pytest.approx(-30.0)
    assert d.command.forward_m_s == 0.0
    d = b.step(out(0.9), -60.0, 3.0, (5.3, 5.1))  # turned 70 deg
    assert d.state is BehaviourState.TURNING_AWAY
    d = b.step(out(0.9), -81.0, 3.8, (5.3, 5.1))  # turned 91 deg: done, controller reset
    assert d.reset_controller and BehaviourEvent.TURN_COMPLETE in d.events
    assert d.state is BehaviourState.MOVING_OFF
    # Then moves off, straight ahead (where the camera looks), until 2.5 m from the target...
    centre = np.asarray(target.position_ne_m)
    left = np.array([math.cos(b_rad - math.pi / 2), math.sin(b_rad - math.pi / 2)])
    d = b.step(out(0.9), -81.0, 3.9, tuple(centre + 2.4 * left))
    assert d.state is BehaviourState.MOVING_OFF
    assert d.command == VelocityCommand(1.0, 0.0, 0.0, 0.0)
    d = b.step(out(0.1), -81.0, 6.0, tuple(centre + 2.6 * left))
    assert BehaviourEvent.MOVE_OFF_COMPLETE in d.events and d.command.is_zero()
    # ...and seeks again.
    assert d.state is BehaviourState.SEEKING
    assert b.step(out(0.1), -81.0, 6.1, tuple(centre + 2.6 * left)).command == SEEK


def test_move_off_is_timed_without_a_position_and_ends_when_held() -> None:
    c = cfg(stop_s=0.0, turn_away_deg=0.0, move_off_m=2.5, move_off_speed_m_s=0.5)
    # No position: sqrt(2.5^2 - 1^2) = 2.29 m (out of the disc after a 90 deg turn) at 0.5 m/s.
    b = Behaviour(c, 90.0)
    b.step(out(0.5), 0.0, 0.0)
    assert b.step(out(0.0), 0.0, 0.0).state is BehaviourState.MOVING_OFF  # (a 0 deg turn)
    assert b.step(out(0.0), 0.0, 4.5).command.forward_m_s == pytest.approx(0.5)
    assert b.step(out(0.0), 0.0, 4.6).state is BehaviourState.SEEKING
    # A position that does not move (a limit holds the vehicle): it gives up after 2 x 4.6 + 2 s.
    b = Behaviour(c, 90.0)
    b.step(out(0.5), 0.0, 0.0, (0.0, 0.0))
    assert b.step(out(0.0), 0.0, 0.0, (0.0, 0.0)).state is BehaviourState.MOVING_OFF
    assert b.step(out(0.0), 0.0, 11.1, (0.0, 0.0)).state is BehaviourState.MOVING_OFF
    assert b.step(out(0.0), 0.0, 11.2, (0.0, 0.0)).state is BehaviourState.SEEKING


def test_turn_completes_by_time_when_there_is_no_heading() -> None:
    b = Behaviour(cfg(stop_s=0.0), 90.0)
    b.step(out(0.5), float("nan"), 0.0)
    b.step(out(0.0), float("nan"), 0.0)
    assert b.step(out(0.0), float("nan"), 2.9).state is BehaviourState.TURNING_AWAY
    assert b.step(out(0.0), float("nan"), 3.01).state is BehaviourState.MOVING_OFF


def test_reached_target_is_suppressed_by_where_it_is_for_a_while() -> None:
    b = Behaviour(cfg(suppression={"duration_s": 20.0, "radius_m": 1.5}), 90.0)
    b.step(out(0.5, direction=(1.0, 0.0, 0.0)), 0.0, 0.0, (0.0, 0.0))  # dead ahead, heading north
    (target,) = b.suppressed(0.0)
    assert target.position_ne_m == pytest.approx((1.0, 0.0))
    evidence = np.ones((4, 64), dtype=np.float32)
    # Still next to it (inside the 1.5 m disc): the whole view is that target, all hidden.
    assert np.all(b.mask_evidence(evidence, 90.0, 1.0, (0.2, 0.3)) == 0.0)
    # 4 m south of it, facing it: the centre is hidden, the edges are not.
    masked = b.mask_evidence(evidence, 0.0, 5.0, (-3.0, 0.0))
    assert np.all(masked[:, 26:38] == 0.0) and np.all(masked[:, :16] == 1.0)
    assert np.all(masked[:, 48:] == 1.0)
    assert np.all(evidence == 1.0)  # the input is not modified
    # From 6 m east of it, looking west, it is dead ahead at another bearing than at arrival.
    masked = b.mask_evidence(evidence, -90.0, 5.0, (1.0, 6.0))
    assert np.all(masked[:, 28:36] == 0.0) and np.all(masked[:, :16] == 1.0)
    # Looking north from there (the arrival bearing) it is out of view: nothing is hidden.
    assert np.all(b.mask_evidence(evidence, 0.0, 5.0, (1.0, 6.0)) == 1.0)
    # After the suppression time the target counts again.
    assert np.all(b.mask_evidence(evidence, 0.0, 20.1, (-3.0, 0.0)) == 1.0)
    assert b.suppressed(20.1) == []


def test_next_to_the_reached_target_it_is_not_reached_again() -> None:
    """The CI failure ['t1', 't1', 't3']: right next to (or inside) a target the whole view stays
    target after the turn away, and with a yaw sector it was 'reached' again at once. Here the
    vehicle is stuck inside it (the move-off does not move it): through the turn, the move-off
    and the search that follow, it never counts as reached again."""
    c = cfg(stop_s=0.0, suppression={"duration_s": 30.0, "radius_m": 1.5})
    b = Behaviour(c, 90.0)
    full = np.ones((4, 64), dtype=np.float32)
    b.step(out(0.6), 0.0, 0.0, (10.0, 0.0))
    yaw_deg, states = 0.0, set()
    for t_s in np.arange(0.1, 25.0, 0.1):
        masked = b.mask_evidence(full, yaw_deg, float(t_s), (10.9, 0.1))
        share = float(np.count_nonzero(masked)) / masked.size
        phase = DecisionPhase.COMMITTED if share else DecisionPhase.NO_EVIDENCE
        d = b.step(out(share, phase=phase), yaw_deg, float(t_s), (10.9, 0.1))
        yaw_deg += 0.1 * d.command.yawspeed_deg_s
        states.add(d.state)
        assert not masked.any() and BehaviourEvent.TARGET_REACHED not in d.events
    assert b.targets_reached == 1
    assert {
        BehaviourState.TURNING_AWAY, BehaviourState.MOVING_OFF, BehaviourState.EVIDENCE_LOST
    } <= states
    # Once the suppression is over the same view counts again.
    assert b.mask_evidence(full, yaw_deg, 30.1, (10.9, 0.1)).all()


def test_move_off_must_leave_the_hidden_disc() -> None:
    with pytest.raises(ValidationError, match="move_off_m"):
        cfg(move_off_m=1.5, suppression={"radius_m": 1.5})
    assert cfg(move_off_m=3.1, suppression={"radius_m": 3.0}).move_off_m == 3.1


@pytest.mark.parametrize(("on_reached", "expected"), [("hold", MissionRequest.HOLD),
                                                     ("land", MissionRequest.LAND)])
def test_single_target_missions_end_with_hold_or_land(on_reached: str, expected) -> None:
    b = Behaviour(cfg(on_reached=on_reached), 90.0)
    d = b.step(out(0.6), 0.0, 0.0)
    assert d.request is expected and BehaviourEvent.MISSION_COMPLETE in d.events
    assert b.step(out(0.1), 0.0, 1.0).command.is_zero()
    assert b.state is BehaviourState.DONE


def test_short_evidence_loss_uses_the_model_memory_then_hovers() -> None:
    b = Behaviour(cfg(evidence_loss={"memory_s": 1.0, "action": "hover"}), 90.0)
    b.step(out(0.1), 0.0, 0.0)
    memory = ControllerOutput(VelocityCommand(1.5, 0.0, 0.0, 2.0), DecisionPhase.NO_EVIDENCE,
                              -1 + 0j, (1.0, 0.0, 0.0), 0.0)
    assert b.step(memory, 0.0, 0.1).command == memory.command  # short dropout: keep going
    assert b.step(memory, 0.0, 1.0).command == memory.command
    d = b.step(memory, 0.0, 1.2)
    assert d.command.is_zero() and BehaviourEvent.EVIDENCE_LOST in d.events
    assert d.state is BehaviourState.EVIDENCE_LOST
    d = b.step(out(0.1), 0.0, 2.0)
    assert BehaviourEvent.EVIDENCE_REGAINED in d.events and d.command == SEEK


def test_long_evidence_loss_can_search_by_turning() -> None:
    b = Behaviour(cfg(evidence_loss={"memory_s": 0.5, "action": "search",
                                     "search_yaw_rate_deg_s": 12.0}), 90.0)
    b.step(out(0.0, phase=DecisionPhase.NO_EVIDENCE), 0.0, 0.0)
    d = b.step(out(0.0, phase=DecisionPhase.NO_EVIDENCE), 0.0, 0.6)
    assert d.command == VelocityCommand(0.0, 0.0, 0.0, 12.0)

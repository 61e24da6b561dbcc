"""Target reached / local avoidance, sequential navigation with yaw-sector suppression, and the
evidence-loss policy."""

from __future__ import annotations

import numpy as np
import pytest

from companion.behaviour import (
    Behaviour,
    BehaviourEvent,
    BehaviourState,
    MissionRequest,
    column_bearings_deg,
    sector_column_mask,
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


def test_reached_target_stop_turn_away_then_seek_the_next() -> None:
    b = Behaviour(cfg(), 90.0)
    # Target slightly right of the nose: reached.
    d = b.step(out(0.5, direction=(0.9, 0.3, 0.0)), 10.0, 0.0)
    assert BehaviourEvent.TARGET_REACHED in d.events
    assert d.command.is_zero() and d.state is BehaviourState.STOPPING
    assert b.targets_reached == 1
    expected = 10.0 + np.degrees(np.arctan2(0.3, 0.9))
    assert b.suppressed_bearings_deg(0.1) == [pytest.approx(expected)]
    # Stops for stop_s even though the view is still full of target.
    assert b.step(out(0.9), 10.0, 0.9).command.is_zero()
    # Then turns away, to the left (the target was on the right).
    d = b.step(out(0.9), 10.0, 1.0)
    assert d.state is BehaviourState.TURNING_AWAY
    assert d.command.yawspeed_deg_s == pytest.approx(-30.0)
    assert d.command.forward_m_s == 0.0
    d = b.step(out(0.9), -60.0, 3.0)  # turned 70 deg
    assert d.state is BehaviourState.TURNING_AWAY
    d = b.step(out(0.1), -81.0, 3.8)  # turned 91 deg: done, controller reset, seek again
    assert d.reset_controller and BehaviourEvent.TURN_COMPLETE in d.events
    assert b.step(out(0.1), -81.0, 3.9).command == SEEK


def test_turn_completes_by_time_when_there_is_no_heading() -> None:
    b = Behaviour(cfg(stop_s=0.0), 90.0)
    b.step(out(0.5), float("nan"), 0.0)
    b.step(out(0.0), float("nan"), 0.0)
    assert b.step(out(0.0), float("nan"), 2.9).state is BehaviourState.TURNING_AWAY
    assert b.step(out(0.0), float("nan"), 3.01).state is BehaviourState.SEEKING


def test_reached_target_is_suppressed_in_the_evidence_for_a_while() -> None:
    b = Behaviour(cfg(suppression={"duration_s": 20.0, "half_width_deg": 15.0}), 90.0)
    b.step(out(0.5, direction=(1.0, 0.0, 0.0)), 0.0, 0.0)  # reached dead ahead, heading north
    evidence = np.ones((4, 64), dtype=np.float32)
    masked = b.mask_evidence(evidence, 0.0, 5.0)
    centre = masked[:, 28:36]
    assert np.all(centre == 0.0) and np.all(masked[:, :5] == 1.0)
    assert np.all(evidence == 1.0)  # the input is not modified
    # Turned 90 deg right: the sector is out of view, nothing masked.
    assert np.all(b.mask_evidence(evidence, 90.0, 5.0) == 1.0)
    # After the suppression time the target counts again.
    assert np.all(b.mask_evidence(evidence, 0.0, 20.1) == 1.0)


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

"""DecisionDetector on synthetic eigenvalue traces."""

from __future__ import annotations

import math

import pytest

from companion.decision import Commitment, DecisionConfig, DecisionDetector, Indecision
from companion.errors import InputError
from companion.types import DecisionPhase

LEFT = (math.cos(math.radians(30)), -math.sin(math.radians(30)), 0.0)


def feed(det: DecisionDetector, samples):  # type: ignore[no-untyped-def]
    events = []
    for t, lam, opts, d in samples:
        events += det.update(t, lam, opts, d)
    return events


def spike_trace():  # type: ignore[no-untyped-def]
    """Eigenvalue rising through 0 at t = 1.05 s, spiking, then falling to -0.5 at t >= 1.5 s."""
    out = []
    for i in range(30):
        t = 0.1 * i
        lam = -0.5 + t / 2.1 if t <= 1.2 else (0.3 if t < 1.5 else -0.5)
        out.append((t, lam, 2 if t < 1.65 else 1, LEFT))  # the losing option fades
    return out


def test_spike_gives_indecision_then_bifurcation_commitment() -> None:
    det = DecisionDetector()
    events = feed(det, spike_trace())
    kinds = [type(e).__name__ for e in events]
    assert kinds == ["Indecision", "Commitment"]
    ind, com = events
    assert isinstance(ind, Indecision) and ind.t_s == pytest.approx(1.05, abs=1e-9)
    assert isinstance(com, Commitment) and com.kind == "bifurcation"
    assert com.t_s == pytest.approx(1.5) and com.t_onset_s == pytest.approx(1.05)
    assert com.azimuth_deg == pytest.approx(-30.0) and com.elevation_deg == pytest.approx(0.0)
    assert det.phase == DecisionPhase.COMMITTED


def test_phases_along_the_trace() -> None:
    det = DecisionDetector()
    det.update(0.0, -0.5, 0, None)
    assert det.phase == DecisionPhase.NO_EVIDENCE
    det.update(0.1, -0.5, 2, LEFT)
    assert det.phase == DecisionPhase.UNDECIDED
    det.update(0.2, 0.1, 2, LEFT)
    assert det.phase == DecisionPhase.UNDECIDED and det.indecisive
    det.update(0.3, -0.1, 2, LEFT)
    assert det.phase == DecisionPhase.COMMITTED and not det.indecisive


def test_option_leaving_view_is_a_vision_decision() -> None:
    det = DecisionDetector()
    samples = [(0.1 * i, -0.4, 2, LEFT) for i in range(10)] + [(1.0, -0.4, 1, LEFT)]
    events = feed(det, samples)
    assert len(events) == 1 and isinstance(events[0], Commitment)
    assert events[0].kind == "vision" and events[0].t_onset_s is None


def test_single_option_commits_once() -> None:
    det = DecisionDetector()
    events = feed(det, [(0.1 * i, -0.3, 1, LEFT) for i in range(20)])
    assert [e.kind for e in events] == ["vision"]  # type: ignore[union-attr]


def test_chatter_around_zero_gives_one_decision() -> None:
    det = DecisionDetector(DecisionConfig(indecision_threshold=0.0, commitment_threshold=0.05))
    lam = [-0.2, -0.1, 0.01, -0.01, 0.02, -0.02, 0.01, -0.3, -0.3]
    events = feed(det, [(0.1 * i, x, 2, LEFT) for i, x in enumerate(lam)])
    assert [type(e).__name__ for e in events] == ["Indecision", "Commitment"]


def test_reopen_needs_persistent_options() -> None:
    det = DecisionDetector(DecisionConfig(reopen_updates=3))
    feed(det, [(0.0, -0.3, 1, LEFT)])
    assert det.phase == DecisionPhase.COMMITTED
    feed(det, [(0.1, -0.3, 2, LEFT), (0.2, -0.3, 1, LEFT), (0.3, -0.3, 2, LEFT)])
    assert det.phase == DecisionPhase.COMMITTED  # flicker
    feed(det, [(0.4, -0.3, 2, LEFT), (0.5, -0.3, 2, LEFT)])
    assert det.phase == DecisionPhase.UNDECIDED


def test_rate_ref_scales_the_thresholds() -> None:
    det = DecisionDetector(DecisionConfig(indecision_threshold=0.01))
    assert det.update(0.0, 0.05, 2, LEFT, rate_ref=10.0) == []  # 0.005 < on
    assert isinstance(det.update(0.1, 0.5, 2, LEFT, rate_ref=10.0)[0], Indecision)


def test_bad_input() -> None:
    det = DecisionDetector()
    det.update(1.0, -0.1, 2, LEFT)
    with pytest.raises(InputError):
        det.update(0.5, -0.1, 2, LEFT)  # time went backwards
    with pytest.raises(InputError):
        det.update(2.0, -0.1, -1, LEFT)
    with pytest.raises(InputError):
        det.update(2.0, -0.1, 2, LEFT, rate_ref=0.0)


def test_short_dropout_keeps_the_pending_decision() -> None:
    det = DecisionDetector(DecisionConfig(memory_s=0.5))
    samples = [(0.0, -0.2, 2, LEFT), (0.1, 0.2, 2, LEFT), (0.2, 0.0, 0, None)]
    samples += [(0.3, 0.1, 2, LEFT), (0.4, -0.3, 2, LEFT)]
    events = feed(det, samples)
    assert [type(e).__name__ for e in events] == ["Indecision", "Commitment"]
    assert events[1].kind == "bifurcation"  # type: ignore[union-attr]
    long_gap = DecisionDetector(DecisionConfig(memory_s=0.5))
    samples = [(0.0, -0.2, 2, LEFT), (0.1, 0.2, 2, LEFT), (0.2, 0.0, 0, None)]
    samples += [(1.0, 0.0, 0, None), (1.1, -0.3, 1, LEFT)]
    assert [e.kind for e in feed(long_gap, samples)[1:]] == ["vision"]  # type: ignore[union-attr]


RIGHT = (math.cos(math.radians(30)), math.sin(math.radians(30)), 0.0)


def test_a_loser_that_dips_and_comes_back_does_not_fake_the_commitment() -> None:
    """While the eigenvalue is still positive the state is in transit: the losing option can
    drop below the threshold for a frame or two and come back (the closed loop does this when
    the yaw moves the other target towards the image edge). The commitment is taken when the
    spike ends, with the direction the robot then really takes."""
    det = DecisionDetector()
    samples = [(0.0, -0.2, 2, None), (0.1, 0.2, 2, None)]  # indecision
    samples += [(0.2, 0.3, 1, LEFT), (0.25, 0.5, 2, LEFT), (0.3, 0.2, 2, RIGHT)]
    samples += [(0.35, -0.3, 1, RIGHT), (0.4, -0.4, 1, RIGHT)]
    events = feed(det, samples)
    assert [type(e).__name__ for e in events] == ["Indecision", "Commitment"]
    com = events[1]
    assert isinstance(com, Commitment) and com.kind == "bifurcation"
    assert com.t_s == pytest.approx(0.35) and com.azimuth_deg == pytest.approx(30.0)


def test_a_single_option_commits_when_the_spike_ends_or_after_single_option_s() -> None:
    # the other target left the view and the eigenvalue is back below -off: at once
    det = DecisionDetector()
    events = feed(det, [(0.0, -0.2, 2, None), (0.1, 0.2, 2, None), (0.2, -0.01, 1, LEFT)])
    assert isinstance(events[-1], Commitment) and events[-1].t_s == pytest.approx(0.2)
    # still positive: only after the single option has lasted single_option_s
    det = DecisionDetector(DecisionConfig(single_option_s=0.3))
    samples = [(0.0, -0.2, 2, None), (0.1, 0.2, 2, None)]
    samples += [(0.1 + 0.1 * i, 0.3, 1, LEFT) for i in range(1, 6)]
    events = feed(det, samples)
    assert [type(e).__name__ for e in events] == ["Indecision", "Commitment"]
    assert events[1].t_s == pytest.approx(0.5)
    # single_option_s = 0: the first single-option update commits
    det = DecisionDetector(DecisionConfig(single_option_s=0.0))
    events = feed(det, [(0.0, -0.2, 2, None), (0.1, 0.2, 2, None), (0.2, 0.3, 1, LEFT)])
    assert isinstance(events[-1], Commitment) and events[-1].t_s == pytest.approx(0.2)

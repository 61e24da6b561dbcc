"""NeuralController: the command for a given evidence map, errors, and config validation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from companion.controller import ControllerConfig, NeuralController
from companion.errors import InputError
from companion.geometry import AreaDownsampler
from companion.types import DecisionPhase

H, W = 144, 256
DT = 1.0 / 15.0


def blob(cx: int, cy: int, r: int = 10) -> np.ndarray:
    yy, xx = np.mgrid[0:H, 0:W]
    return ((xx - cx) ** 2 + (yy - cy) ** 2 <= r * r).astype(np.float32)


def run(ctrl: NeuralController, e: np.ndarray, frames: int = 30):  # type: ignore[no-untyped-def]
    out = None
    for _ in range(frames):
        out = ctrl.update(e, DT)
    return out


def test_zero_evidence_gives_zero_command_and_no_evidence_phase() -> None:
    ctrl = NeuralController.from_config(ControllerConfig())
    out = run(ctrl, np.zeros((H, W)), 5)
    assert out.command.is_zero()
    assert out.phase == DecisionPhase.NO_EVIDENCE
    assert out.direction_body is None and out.target_share == 0.0


@pytest.mark.parametrize(
    "bad",
    [
        np.full((H, W), np.nan),
        np.full((H, W), np.inf),
        -np.ones((H, W)),
        np.ones((H, W + 1)),
        np.ones((H, W, 3)),
        np.ones(H * W),
    ],
    ids=["nan", "inf", "negative", "wrong-shape", "colour", "flat"],
)
def test_bad_evidence_raises_input_error(bad: np.ndarray) -> None:
    ctrl = NeuralController.from_config(ControllerConfig())
    with pytest.raises(InputError):
        ctrl.update(bad, DT)


@pytest.mark.parametrize("dt", [0.0, -0.1, math.nan, math.inf])
def test_bad_dt_raises_input_error(dt: float) -> None:
    ctrl = NeuralController.from_config(ControllerConfig())
    with pytest.raises(InputError):
        ctrl.update(np.zeros((H, W)), dt)


def test_centred_target_no_deadlock_with_background_threshold() -> None:
    """The literal centre-pixel rule selects nothing for a centred target (v = 0, fact 6);
    the adaptive background threshold flies straight at it at the set speed."""
    e = blob(W // 2, H // 2)
    # noise-free: the shipped state noise (1e-4) jitters the direction by about half a degree
    ours = run(NeuralController.from_config(ControllerConfig(speed_m_s=2.0, noise_sigma=0.0)), e)
    assert ours.command.forward_m_s > 0.9 * 2.0
    assert abs(ours.command.right_m_s) < 0.05 and abs(ours.command.yawspeed_deg_s) < 1.0
    assert ours.phase == DecisionPhase.COMMITTED
    # the literal rule as the paper states it: no state noise (the default state noise lets
    # noisy neurons beat the centre one by chance)
    literal_cfg = ControllerConfig(threshold_mode="centre", speed_m_s=2.0, noise_sigma=0.0)
    literal = run(NeuralController.from_config(literal_cfg), e)
    assert literal.command.is_zero()


@pytest.mark.parametrize("side", [+1, -1])
def test_yaw_pd_sign_follows_the_target_side(side: int) -> None:
    e = blob(W // 2 + side * 70, H // 2)
    out = run(NeuralController.from_config(ControllerConfig()), e)
    assert np.sign(out.command.yawspeed_deg_s) == side  # FRD: right = positive yaw rate
    assert np.sign(out.command.right_m_s) == side
    assert out.direction_body is not None and np.sign(out.direction_body[1]) == side


def test_yaw_rate_limit() -> None:
    cfg = ControllerConfig(yaw_kp=50.0, yaw_rate_limit_deg_s=20.0)
    out = run(NeuralController.from_config(cfg), blob(W - 20, H // 2))
    assert out.command.yawspeed_deg_s == pytest.approx(20.0)


@pytest.mark.parametrize("speed", [0.5, 1.0, 3.0])
def test_speed_setting_is_respected(speed: float) -> None:
    e = blob(W // 2 + 40, H // 2 - 20)
    out = run(NeuralController.from_config(ControllerConfig(speed_m_s=speed)), e)
    c = out.command
    v = math.sqrt(c.forward_m_s**2 + c.right_m_s**2 + c.down_m_s**2)
    assert 0.9 * speed < v <= speed + 1e-9


def test_vertical_component_and_horizontal_mode() -> None:
    e = blob(W // 2, 25)  # above the centre: FRD down < 0
    assert run(NeuralController.from_config(ControllerConfig()), e).command.down_m_s < -0.1
    flat = run(NeuralController.from_config(ControllerConfig(vertical=False)), e)
    assert flat.command.down_m_s == 0.0 and flat.command.forward_m_s > 0.0


def test_mount_pitch_rotates_the_command() -> None:
    """A camera pitched down 30 deg seeing a centred target commands a descent."""
    out = run(NeuralController.from_config(ControllerConfig(mount_pitch_deg=-30.0)), blob(128, 72))
    c = out.command
    assert math.degrees(math.atan2(c.down_m_s, c.forward_m_s)) == pytest.approx(30.0, abs=2.0)


def test_two_targets_slow_down_while_undecided() -> None:
    # noise-free: the shipped state noise (1e-4) tilts the undecided heading by about a degree
    cfg = ControllerConfig(undecided_speed_factor=0.5, noise_sigma=0.0)
    e = np.maximum(blob(W // 2 - 40, H // 2), blob(W // 2 + 40, H // 2))
    out = run(NeuralController.from_config(cfg), e)
    assert out.phase == DecisionPhase.UNDECIDED
    assert 0.0 < out.command.forward_m_s < 0.5 * cfg.speed_m_s + 1e-9
    assert abs(out.command.yawspeed_deg_s) < 1.0  # the undecided direction is the bisector


def test_reset_and_state_on_simplex() -> None:
    ctrl = NeuralController.from_config(ControllerConfig())
    run(ctrl, blob(60, 40), 10)
    assert ctrl.state.sum() == pytest.approx(1.0) and ctrl.state.min() >= 0.0
    ctrl.reset()
    np.testing.assert_allclose(ctrl.state, 1.0 / ctrl.k)
    assert ctrl.phase == DecisionPhase.NO_EVIDENCE


def test_uint8_and_bool_evidence_accepted() -> None:
    e = blob(W // 2, H // 2)
    cfg = ControllerConfig(noise_seed=1)  # the same state noise for the three
    a = run(NeuralController.from_config(cfg), e, 5).command
    b = run(NeuralController.from_config(cfg), e.astype(bool), 5).command
    c = run(NeuralController.from_config(cfg), e.astype(np.uint8), 5).command
    assert a == b == c


def test_downsampling_matches_core_area_downsampler() -> None:
    rng = np.random.default_rng(3)
    for hw, rc in [((144, 256), (36, 64)), ((100, 150), (36, 64)), ((145, 257), (9, 16))]:
        cfg = ControllerConfig(
            evidence_height=hw[0],
            evidence_width=hw[1],
            rows=rc[0],
            cols=rc[1],
            evidence_cells="pixels",
        )
        e = rng.random(hw)
        ours = NeuralController.from_config(cfg)._downsample(e)
        np.testing.assert_allclose(ours, AreaDownsampler(hw, *rc)(e), atol=1e-6)


def test_config_is_frozen_strict_and_validated() -> None:
    cfg = ControllerConfig()
    with pytest.raises(ValidationError):
        cfg.speed_m_s = 3.0  # type: ignore[misc]
    with pytest.raises(ValidationError):
        ControllerConfig(speed=1.0)  # type: ignore[call-arg]
    with pytest.raises(ValidationError):
        ControllerConfig(gain_min=5.0, gain_max=1.0)
    with pytest.raises(ValidationError):
        ControllerConfig(alpha_eff=1.5)
    with pytest.raises(ValidationError):
        ControllerConfig(rows=200)  # more rows than the evidence map
    assert ControllerConfig.model_validate(cfg.model_dump()) == cfg


def test_two_separating_blobs_commit_once_by_bifurcation() -> None:
    """Default camera: two round targets moving apart symmetrically. The controller stays
    undecided, the eigenvalue crosses zero near the predicted 62 deg, and one commitment
    follows (committed_now exactly once), towards one of the targets."""
    from companion.decision import Commitment, Indecision
    from companion.geometry import pinhole_rays
    from companion.research.sim.sweep3d import render_round_targets

    cfg = ControllerConfig(noise_sigma=1e-5, noise_seed=4)
    ctrl = NeuralController.from_config(cfg)
    vfov = math.degrees(2 * math.atan(math.tan(math.radians(45.0)) * H / W))
    rays = pinhole_rays(W, H, 90.0, vfov)
    commits, onsets, outs = [], [], []
    for sep in np.arange(40.0, 80.5, 0.5):
        h = math.radians(sep / 2)
        dirs = np.array([[math.cos(h), -math.sin(h), 0.0], [math.cos(h), math.sin(h), 0.0]])
        e = render_round_targets(rays, (H, W), dirs, 4.0)
        for _ in range(4):
            out = ctrl.update(e, DT)
            outs.append(out)
            onsets += [(sep, ev) for ev in ctrl.last_events if isinstance(ev, Indecision)]
            commits += [(sep, ev) for ev in ctrl.last_events if isinstance(ev, Commitment)]
    assert sum(o.committed_now for o in outs) == len(commits) == 1
    assert len(onsets) == 1 and 57.0 < onsets[0][0] < 67.0
    sep_c, ev = commits[0]
    assert ev.kind == "bifurcation" and sep_c < 80.0
    assert abs(ev.azimuth_deg) > 0.5 * sep_c / 2  # clearly towards one side
    last = outs[-1]
    assert last.phase == DecisionPhase.COMMITTED and last.direction_body is not None
    az_last = math.degrees(math.atan2(last.direction_body[1], last.direction_body[0]))
    assert np.sign(az_last) == np.sign(ev.azimuth_deg)
    assert abs(abs(az_last) - 80.0 / 2) < 3.0  # on the chosen target


def test_yaw_is_pd_on_the_azimuth_of_the_commanded_direction() -> None:
    """yawspeed = kp e + kd de/dt, e the azimuth (deg) of the commanded direction, de/dt from
    the previous frame: a target sweeping across the view makes the D term visible."""
    kp, kd = 1.2, 0.4
    cfg = ControllerConfig(yaw_kp=kp, yaw_kd=kd, yaw_rate_limit_deg_s=720.0)
    ctrl = NeuralController.from_config(cfg)
    err_prev = None
    d_terms = []
    for i in range(40):
        out = ctrl.update(blob(40 + 4 * i, H // 2), DT)
        assert out.direction_body is not None
        fx, fy, _ = out.direction_body
        err = math.degrees(math.atan2(fy, fx))
        derr = 0.0 if err_prev is None else (err - err_prev) / DT
        assert out.command.yawspeed_deg_s == pytest.approx(kp * err + kd * derr, abs=1e-9)
        d_terms.append(abs(kd * derr))
        err_prev = err
    assert max(d_terms) > 1.0  # the derivative term mattered (deg/s)


def test_target_filling_the_view_is_no_deadlock() -> None:
    """No zero-evidence neuron left (the target fills the view): the background level comes
    from the model (S(0) / sum S), so most neurons stay above it and the robot keeps flying
    straight on, at most mildly slowed by the spread of the active directions."""
    # noise-free (the shipped state noise would tilt the exactly symmetric command)
    ctrl = NeuralController.from_config(ControllerConfig(speed_m_s=2.0, noise_sigma=0.0))
    out = run(ctrl, np.ones((H, W), np.float32))
    assert out.phase == DecisionPhase.COMMITTED
    assert out.command.forward_m_s > 0.8 * 2.0
    assert abs(out.command.right_m_s) < 1e-6 and abs(out.command.yawspeed_deg_s) < 1e-6
    assert 0.0 < ctrl.last_threshold < float(ctrl.state.max())


def test_a_dropped_frame_does_not_erase_the_decision() -> None:
    """An all-zero frame (dropped or corrupted) relaxes the paper's state almost to uniform in
    one frame; the controller holds the state for dropout_hold_s instead, then lets it relax."""
    e = blob(60, H // 2)
    ctrl = NeuralController.from_config(ControllerConfig(noise_sigma=0.0))  # exact relaxation
    run(ctrl, e, 20)
    decided = ctrl.state.copy()
    out = ctrl.update(np.zeros((H, W), np.float32), DT)
    assert out.command.is_zero() and out.phase == DecisionPhase.NO_EVIDENCE
    np.testing.assert_array_equal(ctrl.state, decided)
    for _ in range(int(ControllerConfig().dropout_hold_s / DT) + 3):
        ctrl.update(np.zeros((H, W), np.float32), DT)
    uniform = 1.0 / ctrl.k
    assert np.abs(ctrl.state - uniform).max() < 0.01 * np.abs(decided - uniform).max()
    # dropout_hold_s = 0: the paper's behaviour, one zero frame wipes most of the decision
    ctrl0 = NeuralController.from_config(ControllerConfig(dropout_hold_s=0.0, noise_sigma=0.0))
    run(ctrl0, e, 20)
    ctrl0.update(np.zeros((H, W), np.float32), DT)
    assert np.abs(ctrl0.state - uniform).max() < 0.2 * np.abs(decided - uniform).max()

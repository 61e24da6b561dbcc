"""Quasi-static 3-D check of the decision point on the full camera population.

Two round targets of fixed angular size are placed symmetrically about the optical axis
(horizontally or vertically) in an ``H x W`` pinhole evidence map (binary: a pixel is on when
its ray is within the target's half-angle of the target direction, the paper's geometric test),
and moved apart in small steps; at every step the controller runs a few frames, as on a slow
approach. The first separation at which the dominant tangent eigenvalue is positive is the
measured decision separation (interpolated between steps). Mirror-symmetric evidence keeps the
state exactly on the undecided branch, so no noise is needed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from companion.controller import ControllerConfig, NeuralController
from companion.errors import InputError

__all__ = ["SweepResult", "render_round_targets", "sweep_decision_separation"]


@dataclass(frozen=True, slots=True)
class SweepResult:
    """``separation_deg``: measured decision separation (nan if none up to the end of the
    sweep). ``share_at_decision``: evidence-weighted activity share ``sum u n`` there.
    ``separations_deg`` / ``eigenvalues``: the sweep (eigenvalue normalised by ``a k``)."""

    separation_deg: float
    share_at_decision: float
    separations_deg: np.ndarray
    eigenvalues: np.ndarray


def render_round_targets(
    rays_cam: np.ndarray, hw: tuple[int, int], dirs: np.ndarray, half_angle_deg: float
) -> np.ndarray:
    """Binary (H, W) evidence: pixel on when its ray is within ``half_angle_deg`` of a target.

    ``rays_cam`` (3, H*W) pixel rays (row-major, any frame), ``dirs`` (K, 3) unit target
    directions in the same frame.
    """
    cos_lim = math.cos(math.radians(half_angle_deg))
    on = np.max(np.asarray(dirs, float) @ rays_cam, axis=0) >= cos_lim
    return on.reshape(hw).astype(np.float64)


def sweep_decision_separation(
    cfg: ControllerConfig,
    half_angle_deg: float,
    axis: Literal["horizontal", "vertical"] = "horizontal",
    start_deg: float = 30.0,
    stop_deg: float = 100.0,
    step_deg: float = 0.5,
    frames_per_step: int = 6,
    frame_dt_s: float = 1.0 / 15.0,
) -> SweepResult:
    """Sweep the separation of two equal round targets; return where the eigenvalue turns > 0.

    The camera looks along body forward (``cfg.mount_pitch_deg`` is ignored: targets are placed
    about the optical axis). ``half_angle_deg``: angular radius of each target.
    """
    from companion.geometry import pinhole_rays

    if cfg.camera_model != "pinhole":
        raise InputError("the sweep renders a pinhole image; use camera_model='pinhole'")
    cfg = cfg.model_copy(update={"mount_pitch_deg": 0.0, "noise_sigma": 0.0})
    H, W = cfg.evidence_height, cfg.evidence_width
    vfov = cfg.vfov_deg
    if vfov is None:
        vfov = math.degrees(2.0 * math.atan(math.tan(math.radians(cfg.hfov_deg) / 2.0) * H / W))
    rays = pinhole_rays(W, H, cfg.hfov_deg, vfov)  # (3, H*W) FRD
    ctrl = NeuralController.from_config(cfg)
    seps = np.arange(start_deg, stop_deg + 1e-9, step_deg)
    eigs = np.full(seps.shape, np.nan)
    shares = np.full(seps.shape, np.nan)
    for i, sep in enumerate(seps):
        h = math.radians(sep / 2.0)
        if axis == "horizontal":
            dirs = np.array([[math.cos(h), -math.sin(h), 0.0], [math.cos(h), math.sin(h), 0.0]])
        else:
            dirs = np.array([[math.cos(h), 0.0, -math.sin(h)], [math.cos(h), 0.0, math.sin(h)]])
        ev = render_round_targets(rays, (H, W), dirs, half_angle_deg)
        for _ in range(frames_per_step):
            out = ctrl.update(ev, frame_dt_s)
        eigs[i] = out.eigenvalue.real / cfg.c
        u_pop = ctrl._u_pop.reshape(-1)  # evidence seen by the population (area-averaged)
        shares[i] = float(u_pop @ ctrl.state) / max(float(u_pop.max()), 1e-12)
        if eigs[i] > 0.0:
            break
    pos = np.nonzero(eigs > 0.0)[0]
    if pos.size == 0 or pos[0] == 0:
        return SweepResult(math.nan, math.nan, seps, eigs)
    j = int(pos[0])
    f = -eigs[j - 1] / (eigs[j] - eigs[j - 1])
    sep = float(seps[j - 1] + f * (seps[j] - seps[j - 1]))
    return SweepResult(sep, float(shares[j - 1]), seps, eigs)

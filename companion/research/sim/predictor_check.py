"""Measured against predicted decision separation over a grid of parameters.

Two experiments: (1) the 2-D closed loop (``sym2`` world, 64 neurons, FOV 110 deg) over
``kappa`` x ``alpha_eff``; (2) the 3-D quasi-static sweep on the default 36 x 64 camera over the
target's angular size, with the adaptive gain and with a fixed gain.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from companion.controller import ControllerConfig
from companion.fov import decision_separation_deg
from companion.research.sim.scenarios import get_scenario
from companion.research.sim.sweep3d import sweep_decision_separation
from companion.research.sim.vision2d import run_batch, summarise

__all__ = ["PredictorRow", "closed_loop_grid", "size_grid_3d"]


@dataclass(frozen=True, slots=True)
class PredictorRow:
    """One grid point. Angles in degrees; ``measured_std_deg`` nan for single sweeps."""

    experiment: str
    kappa: float
    alpha_eff: float
    target: str
    predicted_deg: float
    measured_deg: float
    measured_std_deg: float
    in_view_rate: float


def closed_loop_grid(
    kappas: tuple[float, ...] = (1.5, 2.0, 2.5, 3.0),
    alpha_effs: tuple[float, ...] = (4.0, 6.0, 10.0),
    runs: int = 10,
    seed: int = 0,
) -> list[PredictorRow]:
    """2-D closed loop on ``sym2`` for every (kappa, alpha_eff)."""
    base = get_scenario("sym2")
    rows = []
    for kappa in kappas:
        for ae in alpha_effs:
            cc = base.controller.model_copy(update={"kappa": kappa, "alpha_eff": ae})
            sc = replace(base, controller=cc)
            results = run_batch(sc, runs, seed)
            s = summarise(sc, results)
            sep = np.array([r.separation_at_decision_deg for r in results])
            ok = sep[np.isfinite(sep)]
            rows.append(
                PredictorRow(
                    "2d-closed-loop",
                    kappa,
                    ae,
                    "sym2",
                    decision_separation_deg(ae, kappa),
                    float(ok.mean()) if ok.size else math.nan,
                    float(ok.std()) if ok.size else math.nan,
                    int(s["both_in_view_at_commit"]) / runs,  # type: ignore[call-overload]
                )
            )
    return rows


def size_grid_3d(
    half_angles_deg: tuple[float, ...] = (1.5, 2.0, 3.0, 4.0, 6.0, 8.0, 10.0, 12.0),
    fixed_gain: float = 2.0,
) -> list[PredictorRow]:
    """3-D sweep on the default camera: adaptive gain vs a fixed gain, per target size."""
    rows = []
    adaptive = ControllerConfig()
    fixed = ControllerConfig(gain_mode="fixed", evidence_gain=fixed_gain)
    pred = decision_separation_deg(adaptive.alpha_eff, adaptive.kappa)
    for ha in half_angles_deg:
        for label, cfg in (("adaptive", adaptive), (f"fixed g={fixed_gain:g}", fixed)):
            r = sweep_decision_separation(cfg, ha, "horizontal", 30.0, 89.0, 0.5)
            rows.append(
                PredictorRow(
                    f"3d-sweep {label}",
                    cfg.kappa,
                    cfg.alpha_eff if cfg.gain_mode == "adaptive" else math.nan,
                    f"half-angle {ha:g} deg",
                    pred if cfg.gain_mode == "adaptive" else math.nan,
                    r.separation_deg,
                    math.nan,
                    1.0 if math.isfinite(r.separation_deg) else 0.0,
                )
            )
    return rows

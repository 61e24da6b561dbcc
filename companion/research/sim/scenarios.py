"""Named scenarios of the 2-D simulated-vision world (Sec. 2.2 / Fig. 4 of the paper).

Ours (``sym2``, ``asym2``, ``multi``) use the FOV mechanism (virtual widening ``kappa`` 2,
adaptive gain with ``alpha_eff`` 6: predicted decision at 62.2 deg); ``paper-literal`` uses the
paper's printed parameters (64 neurons, FOV 110 deg, a = 8/k, alpha 4.2, no widening, unit
evidence gain, the centre-pixel threshold); ``literal-bg`` is the same with our background
threshold, to show that without the mechanism the robot still reaches targets, but its
"decisions" happen only when a target leaves the view.
"""

from __future__ import annotations

import math

from companion.controller import ControllerConfig
from companion.errors import InputError
from companion.research.sim.vision2d import Disk, Scenario

__all__ = [
    "HARD_CASES",
    "SCENARIOS",
    "get_scenario",
    "hard_case",
    "ours_controller",
    "paper_literal_controller",
    "shipped_controller",
]


def ours_controller(**overrides: object) -> ControllerConfig:
    """The 2-D controller with our mechanism: 1 x 64 neurons, pinhole FOV 110 deg."""
    base: dict[str, object] = dict(
        evidence_height=1,
        evidence_width=64,
        rows=1,
        cols=64,
        hfov_deg=110.0,
        c=8.0,
        alpha=6.0,
        gain_mode="adaptive",
        alpha_eff=6.0,
        kappa=2.0,
        dt=0.25,
        substeps=3,
        noise_sigma=1e-4,
        speed_m_s=1.0,
        vertical=False,
    )
    base.update(overrides)
    return ControllerConfig(**base)  # type: ignore[arg-type]


def shipped_controller(hfov_deg: float, camera_px: int, **overrides: object) -> ControllerConfig:
    """The shipped controller defaults (``ControllerConfig()``) on a 1 x 64 population behind a
    1 x ``camera_px`` pinhole row (64: one pixel per neuron; 256: area-averaged 4 -> 1)."""
    base: dict[str, object] = dict(
        evidence_height=1,
        evidence_width=camera_px,
        rows=1,
        cols=64,
        hfov_deg=hfov_deg,
        vertical=False,
    )
    base.update(overrides)
    return ControllerConfig(**base)  # type: ignore[arg-type]


def paper_literal_controller(**overrides: object) -> ControllerConfig:
    """The paper's Fig. 4 parameters taken literally (with our velocity normalisation)."""
    literal: dict[str, object] = dict(
        alpha=4.2, gain_mode="fixed", evidence_gain=1.0, kappa=1.0, threshold_mode="centre"
    )
    literal.update(overrides)
    return ours_controller(**literal)


_SYM = (Disk(6.0, -2.0, 0.5), Disk(6.0, 2.0, 0.5))
_ASYM = (Disk(6.0, -2.0, 0.65), Disk(6.0, 2.0, 0.45))
_MULTI = (
    Disk(5.0, -1.8, 0.5),
    Disk(5.0, 1.8, 0.5),
    Disk(9.0, -4.5, 0.6),
    Disk(10.5, 0.5, 0.45),
    Disk(12.0, 4.5, 0.55),
    Disk(14.5, -1.5, 0.7),
)


#: The hard cases of a world we did not build (issue 11): binary evidence, pinhole FOV 90-120,
#: targets about 6 pixels wide where the decision is due, equal ("sym") and unequal ("near":
#: the left disk 2 m nearer) distances, one pixel per neuron or 256 -> 64 area averaging
#: ("-avg"), position noise 5 cm / sqrt(s), the shipped controller.
HARD_FOVS: tuple[int, ...] = (90, 110, 120)
HARD_CASES: tuple[str, ...] = tuple(
    f"hard-{kind}{fov}{avg}"
    for kind in ("sym", "near")
    for fov in HARD_FOVS
    for avg in ("", "-avg")
)


def _hard_radius_m(hfov_deg: float) -> float:
    """Disk radius that spans 6 pinhole pixels (of 64) at 31 deg off axis, 3.9 m away: where
    the two (6, +-2) m disks are at the predicted 62 deg separation about the heading."""
    centre_pixel_rad = 2.0 * math.tan(math.radians(hfov_deg) / 2.0) / 64
    pixel_rad = centre_pixel_rad * math.cos(math.radians(31.0)) ** 2
    return 3.9 * math.sin(3.0 * pixel_rad)


def hard_case(name: str) -> Scenario:
    """The hard-case scenario ``name`` (one of :data:`HARD_CASES`)."""
    if name not in HARD_CASES:
        raise InputError(f"unknown hard case {name!r}; known: {', '.join(HARD_CASES)}")
    rest = name.removeprefix("hard-")
    avg = rest.endswith("-avg")
    rest = rest.removesuffix("-avg")
    kind = "sym" if rest.startswith("sym") else "near"
    fov = float(rest.removeprefix(kind))
    r = _hard_radius_m(fov)
    if kind == "sym":
        targets = (Disk(6.0, -2.0, r), Disk(6.0, 2.0, r))
        what = f"two equal disks (r {r:.2f} m) at (6, +-2) m"
    else:
        targets = (Disk(5.0, -2.0, r), Disk(7.0, 2.0, r))
        what = f"equal disks (r {r:.2f} m), the left one nearer: (5, -2) and (7, 2) m"
    camera_px = 256 if avg else 64
    return Scenario(
        name,
        targets,
        shipped_controller(fov, camera_px),
        position_noise_m_sqrt_s=0.05,
        binary_evidence=True,
        description=f"hard case: {what}, binary evidence, {fov:g} deg pinhole, "
        f"{camera_px} px -> 64 neurons, position noise 5 cm/sqrt(s), shipped controller",
    )


def _build() -> dict[str, Scenario]:
    return {
        "sym2": Scenario(
            "sym2",
            _SYM,
            ours_controller(),
            description="two equal disks (r 0.5 m) at (6, +-2) m, symmetric about the start "
            "heading; our mechanism",
        ),
        "asym2": Scenario(
            "asym2",
            _ASYM,
            ours_controller(),
            description="unequal disks (r 0.65 m left, 0.45 m right) at (6, +-2) m",
        ),
        "multi": Scenario(
            "multi",
            _MULTI,
            # area-averaged pixels as before issue 11: with equal-angle cells the third disk in
            # view unfolds the first pair's pitchfork (no eigenvalue crossing, docs/fov-mechanism)
            ours_controller(evidence_cells="pixels"),
            sequential=True,
            max_time_s=60.0,
            search_yaw_rate_deg_s=30.0,
            description="six disks of different sizes, visited in sequence (a reached target "
            "is removed)",
        ),
        "paper-literal": Scenario(
            "paper-literal",
            _SYM,
            paper_literal_controller(),
            description="the sym2 world with the paper's literal parameters (kappa 1, alpha 4.2, "
            "a = 8/k, gain 1, centre-pixel threshold)",
        ),
        "literal-bg": Scenario(
            "literal-bg",
            _SYM,
            paper_literal_controller(threshold_mode="background"),
            description="paper-literal with the background threshold instead of the centre pixel",
        ),
        "literal-multi": Scenario(
            "literal-multi",
            _MULTI,
            paper_literal_controller(threshold_mode="background"),
            sequential=True,
            max_time_s=60.0,
            search_yaw_rate_deg_s=30.0,
            description="the multi world with literal parameters and the background threshold",
        ),
    }


SCENARIOS: tuple[str, ...] = (
    "sym2",
    "asym2",
    "multi",
    "paper-literal",
    "literal-bg",
    "literal-multi",
    *HARD_CASES,
)


def get_scenario(name: str) -> Scenario:
    """The scenario called ``name`` (one of :data:`SCENARIOS`)."""
    if name in HARD_CASES:
        return hard_case(name)
    table = _build()
    if name not in table:
        raise InputError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}")
    return table[name]

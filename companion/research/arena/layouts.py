"""The three benchmark layouts (paper Fig. 2 rows), all starting at the origin.

The paper's figure shows but does not state the goal coordinates, so these are ours:

- ``sym2``: two goals at (5, +2) and (5, -2) m, seen 43.6 deg apart from the start, mirror
  symmetric about the x axis. Their midpoint (5, 0) is 2 m from each goal, so a planner that
  averages them is trapped there.
- ``sym3``: three goals 5 m from the start at bearings 0, 120 and 240 deg (an equilateral
  triangle centred on the start). This is the only planar layout of three goals that is
  *exactly* equivalent from the start (the start's symmetry group permutes all three goals).
  Averaging planners are trapped at the start itself. (The paper's second row is reported to
  be solved by PF and weighted-sum MPC, which cannot happen here: its goals were presumably
  not fully symmetric.)
- ``asym3``: ``sym2`` plus a third goal at (6.5, -3.5) m, 2.1 m from the lower goal and farther
  from the start (7.4 m vs 5.4 m) than the symmetric pair. Goal order: upper symmetric, lower
  symmetric, third. The "lower group" is goals 1 and 2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.errors import ConfigError


@dataclass(frozen=True, slots=True)
class Layout:
    """Goal positions (K, 2) in metres, world frame, start at the origin."""

    name: str
    goals_m: np.ndarray
    description: str
    lower_group: tuple[int, ...] = ()


def _ring(radius_m: float, bearings_deg: tuple[float, ...]) -> np.ndarray:
    t = np.deg2rad(np.asarray(bearings_deg))
    return np.stack([radius_m * np.cos(t), radius_m * np.sin(t)], axis=1)


def _build() -> dict[str, Layout]:
    return {
        "sym2": Layout(
            "sym2", np.array([[5.0, 2.0], [5.0, -2.0]]), "two goals mirror-symmetric about x"
        ),
        "sym3": Layout(
            "sym3", _ring(5.0, (0.0, 120.0, 240.0)), "three goals, equilateral around the start"
        ),
        "asym3": Layout(
            "asym3",
            np.array([[5.0, 2.0], [5.0, -2.0], [6.5, -3.5]]),
            "sym2 plus a third goal near the lower one",
            lower_group=(1, 2),
        ),
    }


LAYOUT_NAMES: tuple[str, ...] = ("sym2", "sym3", "asym3")


def get_layout(name: str) -> Layout:
    """The layout called ``name``; :class:`ConfigError` naming the allowed ones otherwise."""
    layouts = _build()
    if name not in layouts:
        raise ConfigError(f"unknown layout {name!r}; allowed: {', '.join(LAYOUT_NAMES)}")
    return layouts[name]

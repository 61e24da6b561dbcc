"""Fig. 2-style trajectory panels (matplotlib, Agg backend, PNG).

Rows are layouts, columns the paper's: MPC (MPC1 blue, MPC2 orange in one panel), PF, RL
(coloured by the goals' order in the observation vector), ND. Goals are grey disks of the reach
radius, the start a black dot, the end of a trapped run a cross. At most ``max_runs`` runs per
planner and layout are drawn (the paper draws 20).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from companion.research.arena.layouts import get_layout
from companion.research.arena.runner import TrialResult

_COLUMNS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("MPC", ("mpc1", "mpc2")),
    ("PF", ("pf",)),
    ("RL", ("rl",)),
    ("ND", ("nd",)),
)
_COLOURS = {"mpc1": "tab:blue", "mpc2": "tab:orange", "pf": "tab:purple", "nd": "tab:green"}


def plot_fig2(
    results: Sequence[TrialResult],
    out_path: Path,
    reach_radius_m: float = 0.5,
    max_runs: int = 20,
) -> Path:
    """Draw the panels for every (layout, planner) present in ``results`` into ``out_path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle

    planners = {r.planner for r in results}
    layouts = list(dict.fromkeys(r.layout for r in results))
    columns = [(title, tuple(p for p in ps if p in planners)) for title, ps in _COLUMNS]
    columns = [(t, ps) for t, ps in columns if ps]
    fig, axes = plt.subplots(
        len(layouts), len(columns), figsize=(3.2 * len(columns), 3.0 * len(layouts)), squeeze=False
    )
    cmap = plt.get_cmap("tab10")
    for i, layout_name in enumerate(layouts):
        layout = get_layout(layout_name)
        g = layout.goals_m
        variants = sorted(
            {r.variant for r in results if r.planner == "rl" and r.layout == layout_name}
        )
        span = np.concatenate([g, np.zeros((1, 2))])
        lo, hi = span.min(axis=0) - 1.5, span.max(axis=0) + 1.5
        for j, (title, ps) in enumerate(columns):
            ax = axes[i][j]
            for gi, goal in enumerate(g):
                ax.add_patch(Circle(goal, reach_radius_m, color="0.6", zorder=1))
                ax.annotate(str(gi), goal, ha="center", va="center", fontsize=7, zorder=4)
            handles = []
            for p in ps:
                runs = [r for r in results if r.planner == p and r.layout == layout_name]
                for r in runs[:max_runs]:
                    colour = cmap(variants.index(r.variant) % 10) if p == "rl" else _COLOURS[p]
                    t = r.trajectory_m
                    ax.plot(t[:, 0], t[:, 1], color=colour, lw=0.8, alpha=0.7, zorder=2)
                    if r.trapped:
                        ax.plot(t[-1, 0], t[-1, 1], "x", color=colour, ms=5, zorder=3)
                if p != "rl":
                    handles.append(Line2D([], [], color=_COLOURS[p], label=p.upper()))
            if "rl" in ps:
                handles += [
                    Line2D([], [], color=cmap(k % 10), label=v) for k, v in enumerate(variants)
                ]
            ax.plot(0.0, 0.0, "ko", ms=3, zorder=5)
            ax.set_xlim(lo[0], hi[0])
            ax.set_ylim(lo[1], hi[1])
            ax.set_aspect("equal")
            ax.tick_params(labelsize=7)
            if len(handles) > 1:
                ax.legend(handles=handles, fontsize=5, loc="best", framealpha=0.6)
            if i == 0:
                ax.set_title(title, fontsize=10)
            if j == 0:
                ax.set_ylabel(f"{layout_name}\ny [m]", fontsize=8)
            if i == len(layouts) - 1:
                ax.set_xlabel("x [m]", fontsize=8)
    fig.tight_layout()
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=130)
    plt.close(fig)
    return out_path

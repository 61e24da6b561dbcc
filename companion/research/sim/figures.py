"""Fig. 4-style figures of 2-D simulated-vision runs (matplotlib, Agg backend, PNG files)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from companion.research.sim.vision2d import Scenario, TrialResult

__all__ = ["plot_predictor_check", "plot_separation_histogram", "plot_trial"]


def _mpl():  # type: ignore[no-untyped-def]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(plt, fig, path: str | Path) -> Path:  # type: ignore[no-untyped-def]
    """Write ``fig`` to ``path`` at 110 dpi (parent folders created), close it; returns the path."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _fov_wedge(ax, pos, yaw_deg: float, hfov_deg: float, r: float, **kw) -> None:  # type: ignore[no-untyped-def]
    from matplotlib.patches import Wedge

    # plot axes: x = east, y = north; a heading psi (cw from north) is at 90 - psi (ccw from x)
    centre = 90.0 - yaw_deg
    ax.add_patch(
        Wedge(
            (pos[1], pos[0]),
            r,
            centre - hfov_deg / 2.0,
            centre + hfov_deg / 2.0,
            **kw,
        )
    )


def plot_trial(
    scenario: Scenario,
    result: TrialResult,
    path: str | Path,
    title: str,
    comparison: TrialResult | None = None,
    predicted_deg: float | None = None,
) -> Path:
    """Trajectory (with FOV wedges and decision markers), activity heat map over time, heading
    and normalised tangent eigenvalue traces, on a shared time axis. ``comparison``: an
    input-driven run drawn grey dashed. Returns the written path."""
    if result.trace is None or not result.trace.t_s:
        raise ValueError("plot_trial needs a trial run with record=True")
    plt = _mpl()
    from matplotlib.patches import Circle

    tr = result.trace
    t = np.asarray(tr.t_s)
    pos = np.asarray(tr.pos_ne_m)
    hfov = scenario.controller.hfov_deg
    fig = plt.figure(figsize=(12, 7.5), constrained_layout=True)
    gs = fig.add_gridspec(3, 2, width_ratios=[1.0, 1.4])
    ax_tr = fig.add_subplot(gs[:, 0])
    ax_hm = fig.add_subplot(gs[0, 1])
    ax_hd = fig.add_subplot(gs[1, 1], sharex=ax_hm)
    ax_ev = fig.add_subplot(gs[2, 1], sharex=ax_hm)

    radii = [d.radius_m for d in scenario.targets]
    cmap = plt.get_cmap("viridis")
    lo, hi = min(radii), max(radii)
    for i, d in enumerate(scenario.targets):
        col = cmap(0.5 if hi == lo else 0.15 + 0.7 * (d.radius_m - lo) / (hi - lo))
        ax_tr.add_patch(Circle((d.east_m, d.north_m), d.radius_m, color=col, alpha=0.8))
        ax_tr.text(d.east_m, d.north_m, f"T{i}", ha="center", va="center", fontsize=8, color="w")
    step = max(1, len(t) // 8)
    for j in range(0, len(t), step):
        _fov_wedge(ax_tr, pos[j], tr.yaw_deg[j], hfov, 1.2, color="tab:blue", alpha=0.08)
    ax_tr.plot(pos[:, 1], pos[:, 0], "r-", lw=2, label="neural dynamics")
    if comparison is not None and comparison.trace is not None:
        cp = np.asarray(comparison.trace.pos_ne_m)
        ax_tr.plot(cp[:, 1], cp[:, 0], "--", color="0.5", lw=1.5, label="input-driven v ~ P u")
    ax_tr.plot(*scenario.start_ne_m[::-1], "k*", ms=12)

    bif_times, vis_times, commit_times = [], [], []
    for t_ev, kind, n_m, e_m in result.events:
        if kind == "indecision":
            ax_tr.plot(e_m, n_m, "o", color="tab:orange", ms=10, mec="k", zorder=5)
            bif_times.append(t_ev)
        elif kind == "bifurcation":
            commit_times.append(t_ev)
        elif kind == "vision":
            ax_tr.plot(e_m, n_m, "kx", ms=10, mew=2.5, zorder=5)
            vis_times.append(t_ev)
    ax_tr.plot([], [], "o", color="tab:orange", mec="k", label="bifurcation-driven decision")
    ax_tr.plot([], [], "kx", mew=2.5, label="vision-driven decision")
    ax_tr.set_aspect("equal")
    ax_tr.set_xlabel("east (m)")
    ax_tr.set_ylabel("north (m)")
    ax_tr.legend(loc="lower left", fontsize=8)
    ax_tr.set_title(title, fontsize=10, wrap=True)
    ax_tr.autoscale_view()

    S = np.asarray(tr.state)  # (T, k)
    k = S.shape[1]
    ax_hm.imshow(
        S.T,
        aspect="auto",
        origin="lower",
        extent=(t[0], t[-1], -0.5, k - 0.5),
        cmap="magma",
        interpolation="nearest",
    )
    ax_hm.set_ylabel("neuron (left -> right)")
    ax_hm.set_title("neural activity n_i(t)", fontsize=10)

    heading = np.degrees(np.unwrap(np.radians(np.asarray(tr.yaw_deg))))
    ax_hd.plot(t, heading, "k-", lw=1.5, label="heading")
    course = np.asarray(tr.heading_cmd_deg)
    course = heading + (course - heading + 180.0) % 360.0 - 180.0  # same branch as the heading
    ax_hd.plot(t, course, "-", color="tab:red", lw=1, alpha=0.7, label="commanded course")
    ax_hd.set_ylabel("deg (cw from north)")
    ax_hd.legend(fontsize=8, loc="upper left")

    ev = np.asarray(tr.eigenvalue)
    ax_ev.plot(t, ev, "-", color="tab:purple", lw=1.5)
    ax_ev.axhline(0.0, color="0.5", lw=0.8)
    ax_ev.set_ylabel("Re(lambda) / (a k)")
    ax_ev.set_xlabel("time (s)")
    finite = ev[np.isfinite(ev)]
    if finite.size:
        top = float(np.percentile(finite, 99.5))
        bottom = float(np.percentile(finite, 2.0))
        pad = 0.1 * max(top - bottom, 1e-3)
        ax_ev.set_ylim(bottom - pad, top + pad)
    for ax in (ax_hm, ax_hd, ax_ev):
        for tb in bif_times:
            ax.axvline(tb, color="tab:orange", ls="--", lw=1.2)
        for tc in commit_times:
            ax.axvline(tc, color="tab:orange", ls=":", lw=1.0)
        for tv in vis_times:
            ax.axvline(tv, color="k", ls="--", lw=1.0)
    if predicted_deg is not None and math.isfinite(result.separation_at_decision_deg):
        ax_ev.set_title(
            f"decision at separation {result.separation_at_decision_deg:.1f} deg "
            f"(predicted {predicted_deg:.1f} deg)",
            fontsize=10,
        )
    return _save(plt, fig, path)


def plot_separation_histogram(
    results: list[TrialResult], predicted_deg: float | None, path: str | Path, title: str
) -> Path:
    """Histogram of the measured decision separations against the prediction."""
    plt = _mpl()
    seps = np.array([r.separation_at_decision_deg for r in results])
    seps = seps[np.isfinite(seps)]
    commits = np.array([r.separation_at_commit_deg for r in results])
    commits = commits[np.isfinite(commits)]
    fig, ax = plt.subplots(figsize=(6.5, 3.8), constrained_layout=True)
    if seps.size:
        ax.hist(
            seps, bins=30, color="tab:orange", alpha=0.8, label="loss of stability (lambda = 0)"
        )
    if commits.size:
        ax.hist(commits, bins=30, color="tab:blue", alpha=0.5, label="commitment")
    if predicted_deg is not None:
        ax.axvline(predicted_deg, color="k", ls="--", label=f"predicted {predicted_deg:.1f} deg")
    ax.set_xlabel("angular separation of the two targets (deg)")
    ax.set_ylabel("trials")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8)
    return _save(plt, fig, path)


def plot_predictor_check(rows_2d: list, rows_3d: list, path: str | Path) -> Path:
    """Left: measured vs predicted decision separation (2-D closed loop, kappa x alpha_eff).
    Right: 3-D sweep, decision separation against target size, adaptive vs fixed gain."""
    plt = _mpl()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.3), constrained_layout=True)
    pred = np.array([r.predicted_deg for r in rows_2d])
    meas = np.array([r.measured_deg for r in rows_2d])
    err = np.array([r.measured_std_deg for r in rows_2d])
    lo, hi = float(np.nanmin(pred)) - 8, float(np.nanmax(pred)) + 8
    ax1.fill_between(
        [lo, hi], [lo - 10, hi - 10], [lo + 10, hi + 10], color="0.9", label="+-10 deg"
    )
    ax1.plot([lo, hi], [lo, hi], "k--", lw=1)
    for ae in sorted({r.alpha_eff for r in rows_2d}):
        sel = np.array([r.alpha_eff == ae for r in rows_2d])
        ax1.errorbar(pred[sel], meas[sel], yerr=err[sel], fmt="o", ms=6, label=f"alpha_eff {ae:g}")
    ax1.set_xlabel("predicted theta*(alpha_eff) / kappa (deg)")
    ax1.set_ylabel("measured separation at lambda = 0 (deg)")
    ax1.set_title("2-D closed loop, 64 neurons, FOV 110 deg", fontsize=10)
    ax1.legend(fontsize=8)
    labels = sorted({r.experiment for r in rows_3d})
    for lab in labels:
        rows = [r for r in rows_3d if r.experiment == lab]
        ha = [float(r.target.split()[1]) for r in rows]
        ax2.plot(ha, [r.measured_deg for r in rows], "o-", label=lab.replace("3d-sweep ", ""))
    if rows_3d:
        ax2.axhline(
            float(np.nanmax([r.predicted_deg for r in rows_3d])),
            color="k",
            ls="--",
            lw=1,
            label="predicted",
        )
        ax2.axhline(90.0, color="tab:red", ls=":", lw=1, label="targets leave the 90 deg FOV")
    ax2.set_xlabel("target angular radius (deg)")
    ax2.set_ylabel("decision separation (deg)")
    ax2.set_ylim(40, 95)
    ax2.set_title("3-D, 36 x 64 neurons, 90 deg pinhole (missing = no decision)", fontsize=10)
    ax2.legend(fontsize=8)
    return _save(plt, fig, path)

"""Which target does the flow stage + neural controller steer to in ``track3``?

``python -m benchmarks.track3_steer [--config JSON] [--controller JSON] [--speed-m-s 0.5]``
renders ``track3`` along a scripted follow path (north at ``--speed-m-s``, level, with the
SITL-like attitude jitter of :mod:`benchmarks.track3_offline`), runs the product's ``FlowStage``
and ``NeuralController`` open loop (the vehicle does not turn), and prints per 3 s the median
commanded azimuth against the true azimuths of the `a`-`b` midpoint and of `c`, and the share
of frames in 42-52 s (after `c` breaks off, before it leaves the view) whose command is nearer
`c` than the pair.

``--figure PNG`` writes the camera frame, the evidence and the neural state at a few moments.

``python -m benchmarks.track3_steer --truth out/.../truth.jsonl [...]`` scores flights instead
(the SITL's ground truth of the e2e test or of ``companion demo --scenario track3``): the test's
two criteria (group centroid within +-45 deg of the heading; nearer the pair than `c` in
50-60 s) and a stricter one, the share of 44-56 s during which the heading points nearer the
pair than `c` (the test's distance criterion passes when a follower slower than the targets
turned to `c`: `c` flies off sideways and ends farther away anyway).

Tooling only: imports both ``sitl`` and ``companion``.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import cv2
import numpy as np

from benchmarks.track3_offline import Phase, camera_path
from companion.controller import ControllerConfig, NeuralController
from companion.evidence import create_stage
from companion.missions.truth import Truth, read_truth
from companion.types import Frame
from sitl.render import Renderer
from sitl.scenario import load_scenario
from sitl.world import World


def _azimuth_deg(p_ned: np.ndarray, yaw_deg: float, q_ned: np.ndarray) -> float:
    d = q_ned - p_ned
    return (math.degrees(math.atan2(d[1], d[0])) - yaw_deg + 180.0) % 360.0 - 180.0


FIGURE_TIMES_S = (30.0, 42.0, 44.0, 46.0, 48.0)


def _figure_row(t_s: float, frame: np.ndarray, evidence: np.ndarray,
                state: np.ndarray) -> np.ndarray:
    """One row of the figure: camera frame, evidence, neural state (colour map), 256 x 144
    each."""
    h, w = evidence.shape
    e = cv2.cvtColor((np.clip(evidence, 0, 1) * 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)
    n = (state / max(float(state.max()), 1e-12) * 255).astype(np.uint8)
    n = cv2.applyColorMap(cv2.resize(n, (w, h), interpolation=cv2.INTER_NEAREST),
                          cv2.COLORMAP_JET)
    row = np.hstack([frame, e, n])
    cv2.putText(row, f"t = {t_s:.0f} s", (4, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                (0, 0, 255), 1, cv2.LINE_AA)
    return row


def steer(config: dict, controller: dict, speed_m_s: float, rate_hz: float = 15.0,
          jitter_deg: float = 0.4, figure: Path | None = None,
          ) -> list[tuple[float, float, float, float]]:
    """(t_s, commanded azimuth (deg, nan without a command), azimuth of the a-b midpoint,
    azimuth of c) per frame, open loop along a straight follow path. With ``figure``, writes a
    PNG there: frame, evidence and neural state at :data:`FIGURE_TIMES_S`."""
    s = load_scenario("track3")
    renderer = Renderer(s.camera, World(s))
    world = World(s)
    stage = create_stage({"kind": "flow", **config})
    ctl = NeuralController(ControllerConfig(**{
        "evidence_width": s.camera.width_px, "evidence_height": s.camera.height_px,
        "hfov_deg": s.camera.hfov_deg, "speed_m_s": 0.5, "vertical": False, **controller}))
    phases = (Phase("follow", 18.0, 63.0, (speed_m_s, 0.0, 0.0), 0.0),)
    out = []
    rows = []
    for i, (_, t_s, pose) in enumerate(camera_path(rate_hz, phases, jitter_deg)):
        image = renderer.render(t_s, pose)
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, s.camera.jpeg_quality])
        if not ok:
            raise RuntimeError("steer: expected ok")
        frame = cv2.imdecode(buf, cv2.IMREAD_COLOR)
        evidence = stage.process(Frame(i, t_s, frame))
        cmd = ctl.update(evidence, 1.0 / rate_hz).direction_body
        if figure is not None and any(abs(t_s - t) < 0.5 / rate_hz for t in FIGURE_TIMES_S):
            rows.append(_figure_row(t_s, frame, evidence,
                                    ctl.state.reshape(ctl.config.rows, ctl.config.cols)))
        targets = {t.id: np.asarray(t.position_ned_m) for t in world.targets_at(t_s)}
        p = np.asarray(pose.position_ned_m)
        out.append((
            t_s,
            float("nan") if cmd is None else math.degrees(math.atan2(cmd[1], cmd[0])),
            _azimuth_deg(p, pose.yaw_deg, 0.5 * (targets["a"] + targets["b"])),
            _azimuth_deg(p, pose.yaw_deg, targets["c"]),
        ))
    if figure is not None and rows:
        cv2.imwrite(str(figure), np.vstack(rows))
    return out


def score_truth(path: Path) -> dict[str, float]:
    """The e2e test's criteria and the stricter heading criterion for one flight's truth."""
    records = read_truth(path)
    truth = Truth(records)
    offboard = [r for r in records if r.get("event") == "state"
                and r.get("mode") in ("OFFBOARD", "GUIDED")]
    if not offboard:
        return {"in_view": float("nan"), "follow_ab": float("nan"),
                "heading_ab_44_56": float("nan")}
    in_view, follow_ab, heading_ab = [], [], []
    for state in truth.states_between(offboard[0]["wall_time_s"], offboard[-1]["wall_time_s"]):
        targets = truth.targets_at(float(state["wall_time_s"]))
        p = np.asarray(state["position_ned_m"], dtype=float)[:2]
        yaw = float(state["yaw_deg"])
        t_s = float(state["t_s"])
        centroid = np.mean([targets[k] for k in ("a", "b", "c")], axis=0)[:2]
        in_view.append(abs(_azimuth_deg(p, yaw, centroid)) < 45.0)
        ab = 0.5 * (targets["a"] + targets["b"])[:2]
        c = targets["c"][:2]
        if 50.0 <= t_s <= 60.0:
            follow_ab.append(np.linalg.norm(p - ab) < np.linalg.norm(p - c))
        if 44.0 <= t_s <= 56.0:
            heading_ab.append(abs(_azimuth_deg(p, yaw, ab)) < abs(_azimuth_deg(p, yaw, c)))

    def share(x: list[bool]) -> float:
        return float(np.mean(x)) if x else float("nan")

    return {"in_view": share(in_view), "follow_ab": share(follow_ab),
            "heading_ab_44_56": share(heading_ab)}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.track3_steer", description=__doc__)
    ap.add_argument("--config", default="{}", help="FlowConfig overrides as JSON")
    ap.add_argument("--controller", default="{}", help="ControllerConfig overrides as JSON")
    ap.add_argument("--speed-m-s", type=float, default=0.5)
    ap.add_argument("--truth", nargs="*", type=Path, help="score these truth files instead")
    ap.add_argument("--figure", type=Path, help="write frame / evidence / neural state here")
    args = ap.parse_args(argv)
    if args.truth:
        for path in args.truth:
            row = score_truth(path)
            print(f"{path}: " + " ".join(f"{k}={v:.2f}" for k, v in row.items()))
        return
    rows = steer(json.loads(args.config), json.loads(args.controller), args.speed_m_s,
                 figure=args.figure)
    print(f"{'t_s':>5s} {'cmd_deg':>8s} {'ab_deg':>7s} {'c_deg':>7s} {'no_cmd':>7s}")
    for t0 in range(18, 63, 3):
        sel = np.array([r for r in rows if t0 <= r[0] < t0 + 3])
        cmd = sel[:, 1]
        print(f"{t0:5d} {np.nanmedian(cmd) if np.isfinite(cmd).any() else math.nan:8.1f} "
              f"{np.median(sel[:, 2]):7.1f} {np.median(sel[:, 3]):7.1f} "
              f"{np.mean(~np.isfinite(cmd)):7.2f}")
    split = [r for r in rows if 42.0 <= r[0] < 52.0 and math.isfinite(r[1])]
    to_c = np.mean([abs(r[1] - r[3]) < abs(r[1] - r[2]) for r in split]) if split else math.nan
    print(f"42-52 s: command nearer c than the a-b pair in {to_c:.0%} of the frames")


if __name__ == "__main__":
    main()

"""Offline harness for the tracking scenario (``track3``) and the optical-flow stage.

``python -m benchmarks.track3_offline [--rate-hz 15] [--config '{"fit": "affine"}'] [--json]``

Renders ``track3`` with the SITL's own renderer along a scripted camera path (hover, forward
translation, yaw, forward + yaw, sideways), sends every frame through a JPEG round trip (as the
SITL camera stream does), runs the product's ``FlowStage`` and measures, per phase:

- ``tgt_mean``: mean evidence on the targets' pixels (ground-truth mask, dilated by 1 px);
- ``tgt_hit``: fraction of frames with any evidence > 0.5 on a target;
- ``sky`` / ``ground`` / ``horizon``: mean evidence on background pixels of each kind
  (more than 3 px from a target; horizon = within 2 deg of elevation 0);
- ``mass_on_tgt``: share of the evidence mass within 4 px of a target (what steers the
  controller);
- ``share``: the controller's ``target_share`` (fraction of 36 x 64 cells with pooled evidence
  above 0.02; the service treats >= 0.5 as "target reached");
- ``ms`` / ``cpu_ms``: median wall / thread CPU time of ``FlowStage.process`` (noisy on a
  shared machine; CPU time excludes preemption).

``--config '{"fit": "irls", "baseline_s": 0, "min_texture": 0, "persistence_s": 0,
"ratio_threshold": 3}'`` is the stage as it was before the tracking fix (the paper's single
affine fit, frame-to-frame flow).

Tooling only: imports both ``sitl`` and ``companion``.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import dataclass

import cv2
import numpy as np

from companion.evidence import create_stage
from companion.types import Frame
from sitl.pose import Pose
from sitl.render import Renderer, camera_to_ned
from sitl.scenario import load_scenario
from sitl.world import World


@dataclass(frozen=True)
class Phase:
    name: str
    t0_s: float
    t1_s: float
    velocity_ned_m_s: tuple[float, float, float]
    yaw_rate_deg_s: float  # amplitude of a sinusoidal yaw rate (period 4 s) if > 0


PHASES = (
    Phase("hover", 18.0, 28.0, (0.0, 0.0, 0.0), 0.0),
    Phase("forward", 28.0, 38.0, (0.75, 0.0, 0.0), 0.0),
    Phase("yaw", 38.0, 46.0, (0.0, 0.0, 0.0), 20.0),
    Phase("fwd+yaw", 46.0, 56.0, (0.75, 0.0, 0.0), 15.0),
    Phase("sideways", 56.0, 62.0, (0.3, 0.5, 0.0), 0.0),
)


PATHS = {
    "mixed": PHASES,
    # the vehicle stays where it took off while the group flies away and splits (the worst
    # case for flow: the targets recede along the line of sight)
    "hover": (
        Phase("hover-form", 18.0, 40.0, (0.0, 0.0, 0.0), 0.0),
        Phase("hover-split", 40.0, 55.0, (0.0, 0.0, 0.0), 0.0),
        Phase("hover-sep", 55.0, 70.0, (0.0, 0.0, 0.0), 0.0),
    ),
    # the vehicle follows north at 0.4 m/s (slower than the group)
    "follow": (
        Phase("follow-form", 18.0, 40.0, (0.4, 0.0, 0.0), 0.0),
        Phase("follow-split", 40.0, 55.0, (0.4, 0.0, 0.0), 0.0),
        Phase("follow-sep", 55.0, 70.0, (0.4, 0.0, 0.0), 3.0),
    ),
}


def camera_path(rate_hz: float, phases: tuple[Phase, ...] = PHASES, jitter_deg: float = 0.4,
                seed: int = 1) -> list[tuple[str, float, Pose]]:
    """(phase, t_s, pose) per frame; the vehicle tilts with its acceleration like the SITL,
    plus white attitude jitter (pitch ``jitter_deg``, roll and yaw a quarter of it, std per
    frame) like the SITL vehicle's velocity noise produces (measured in an e2e flight's truth:
    pitch changes by 0.3-0.6 deg from one frame to the next while hovering)."""
    rng = np.random.default_rng(seed)
    dt = 1.0 / rate_hz
    out = []
    p = np.array([0.0, 0.0, -2.5])
    yaw = 0.0
    v_prev = np.zeros(3)
    for ph in phases:
        t = ph.t0_s
        while t < ph.t1_s - 1e-9:
            v = np.asarray(ph.velocity_ned_m_s, float)
            # first-order response of the velocity (time constant 0.5 s): realistic tilt
            v = v_prev + (v - v_prev) * min(1.0, dt / 0.5)
            a = (v - v_prev) / dt
            v_prev = v
            rate = ph.yaw_rate_deg_s * math.sin(2 * math.pi * (t - ph.t0_s) / 4.0)
            yaw += rate * dt
            c, s = math.cos(math.radians(yaw)), math.sin(math.radians(yaw))
            a_fwd, a_right = c * a[0] + s * a[1], -s * a[0] + c * a[1]
            pitch = -math.degrees(math.atan2(a_fwd, 9.81))
            roll = math.degrees(math.atan2(a_right, 9.81))
            p = p + v * dt
            jp, jr, jy = rng.normal(0.0, jitter_deg, 3) * np.array([1.0, 0.25, 0.25])
            out.append((ph.name, t, Pose(tuple(p), yaw + jy, pitch + jp, roll + jr)))
            t += dt
    return out


def masks(renderer: Renderer, bare: Renderer, t_s: float, pose: Pose,
          jpeg_quality: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The JPEG-round-tripped frame and the pixel classes (target, sky, ground, horizon)."""
    img = renderer.render(t_s, pose)
    empty = bare.render(t_s, pose)
    target = np.any(img != empty, axis=2)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
    if not ok:
        raise RuntimeError("masks: expected ok")
    frame = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    cam = renderer.camera
    r_nc = camera_to_ned(pose, cam)
    h, w = cam.height_px, cam.width_px
    f = renderer.focal_px
    u = (np.arange(w) + 0.5 - w / 2.0) / f
    v = (np.arange(h) + 0.5 - h / 2.0) / f
    uu, vv = np.meshgrid(u, v)
    rays = np.stack([np.ones_like(uu), uu, vv], axis=-1)
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    down = rays @ r_nc[2]
    elev_deg = -np.degrees(np.arcsin(np.clip(down, -1, 1)))
    k3 = np.ones((3, 3), np.uint8)
    near = cv2.dilate(target.astype(np.uint8), k3, iterations=1).astype(bool)
    far = ~cv2.dilate(target.astype(np.uint8), k3, iterations=3).astype(bool)
    around = cv2.dilate(target.astype(np.uint8), k3, iterations=4).astype(bool)
    horizon = np.abs(elev_deg) < 2.0
    classes = {
        "target": near,
        "around": around,
        "sky": far & (elev_deg >= 2.0),
        "ground": far & (elev_deg <= -2.0),
        "horizon": far & horizon,
    }
    return frame, classes


def project(renderer: Renderer, pose: Pose, point_ned: np.ndarray,
            direction_only: bool = False) -> np.ndarray | None:
    """Pixel (column, row) of a NED point (or of the direction ``point_ned`` at infinity)."""
    r_cn = camera_to_ned(pose, renderer.camera).T
    rel = point_ned if direction_only else point_ned - np.asarray(pose.position_ned_m)
    c = r_cn @ rel
    if c[0] <= 0.1:
        return None
    f = renderer.focal_px
    cam = renderer.camera
    return np.array([cam.width_px / 2 + f * c[1] / c[0], cam.height_px / 2 + f * c[2] / c[0]])


def target_residual_px(renderer: Renderer, world: World, t0_s: float, pose0: Pose,
                       t1_s: float, pose1: Pose) -> float:
    """Mean image motion of the targets' centres between two frames relative to the sky
    (a point at infinity in the same direction): the flow residual an ideal stage sees."""
    out = []
    for a, b in zip(world.targets_at(t0_s), world.targets_at(t1_s), strict=True):
        p0 = np.asarray(a.position_ned_m)
        p1 = np.asarray(b.position_ned_m)
        x0 = project(renderer, pose0, p0)
        x1 = project(renderer, pose1, p1)
        d = p0 - np.asarray(pose0.position_ned_m)
        s1 = project(renderer, pose1, d, direction_only=True)
        if x0 is None or x1 is None or s1 is None:
            continue
        out.append(float(np.linalg.norm((x1 - x0) - (s1 - x0))))
    return float(np.mean(out)) if out else float("nan")


def pooled_share(evidence: np.ndarray, rows: int = 36, cols: int = 64,
                 floor: float = 0.02) -> float:
    pooled = cv2.resize(evidence, (cols, rows), interpolation=cv2.INTER_AREA)
    return float(np.count_nonzero(pooled > floor)) / (rows * cols)


def run(config: dict, rate_hz: float, scenario: str = "track3",
        path_name: str = "mixed", jitter_deg: float = 0.4) -> dict[str, dict[str, float]]:
    s = load_scenario(scenario)
    renderer = Renderer(s.camera, World(s))
    bare = Renderer(s.camera, World(s.model_copy(update={"targets": ()})))
    stage = create_stage({"kind": "flow", **config})
    acc: dict[str, dict[str, list[float]]] = {}
    path = camera_path(rate_hz, PATHS[path_name], jitter_deg)
    for i, (phase, t_s, pose) in enumerate(path):
        frame, cls = masks(renderer, bare, t_s, pose, s.camera.jpeg_quality)
        t0, c0 = time.perf_counter(), time.thread_time()
        ev = stage.process(Frame(i, t_s, frame))
        ms = (time.perf_counter() - t0) * 1e3
        cpu_ms = (time.thread_time() - c0) * 1e3
        if i == 0:
            continue
        a = acc.setdefault(phase, {})
        a.setdefault("ms", []).append(ms)
        a.setdefault("cpu_ms", []).append(cpu_ms)
        _, t_prev, pose_prev = path[i - 1]
        a.setdefault("tgt_px", []).append(
            target_residual_px(renderer, renderer.world, t_prev, pose_prev, t_s, pose))
        if cls["target"].any():
            a.setdefault("tgt_mean", []).append(float(ev[cls["target"]].mean()))
            a.setdefault("tgt_hit", []).append(float(ev[cls["target"]].max() > 0.5))
        for k in ("sky", "ground", "horizon"):
            if cls[k].any():
                a.setdefault(k, []).append(float(ev[cls[k]].mean()))
        total = float(ev.sum())
        if total > 0:
            a.setdefault("mass_on_tgt", []).append(float(ev[cls["around"]].sum()) / total)
        else:
            a.setdefault("empty", []).append(1.0)
        a.setdefault("share", []).append(pooled_share(ev))
    out: dict[str, dict[str, float]] = {}
    for phase, a in acc.items():
        row = {k: float(np.median(v)) if k.endswith("ms") else float(np.mean(v))
               for k, v in a.items()}
        row["empty"] = float(np.sum(a.get("empty", []))) / len(a["ms"])
        row["share_max"] = float(np.max(a["share"]))
        out[phase] = row
    return out


COLUMNS = ("tgt_px", "tgt_mean", "tgt_hit", "sky", "ground", "horizon", "mass_on_tgt", "share",
           "share_max", "empty", "ms", "cpu_ms")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.track3_offline", description=__doc__)
    ap.add_argument("--rate-hz", type=float, default=15.0)
    ap.add_argument("--config", default="{}", help="FlowConfig overrides as JSON")
    ap.add_argument("--scenario", default="track3")
    ap.add_argument("--path", choices=sorted(PATHS), default="mixed")
    ap.add_argument("--jitter-deg", type=float, default=0.4)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    result = run(json.loads(args.config), args.rate_hz, args.scenario, args.path,
                 args.jitter_deg)
    if args.json:
        print(json.dumps(result))
        return
    print(f"{'phase':10s}" + "".join(f"{c:>12s}" for c in COLUMNS))
    for phase, row in result.items():
        print(f"{phase:10s}" + "".join(f"{row.get(c, float('nan')):12.3f}" for c in COLUMNS))


if __name__ == "__main__":
    main()

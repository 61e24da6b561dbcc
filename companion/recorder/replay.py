"""Re-run a flight log's evidence and neural dynamics on its recorded frames, and compare
decisions with the ones taken in flight.

The log supplies, in write order: frames (``/camera/image``), one record per controller update
(``/control/step``: frame ``seq``, ``dt_s``, phase, ``committed_now``, direction) and events.
Replay feeds the same frames, in the same updates with the same steps, to a fresh evidence stage
and controller built from the run's configuration (``/meta/config`` in the log, or a config
file), and pairs the commitments: same commitment time within ``time_tolerance_s`` (capture
time of the frame of the update) and same chosen direction within ``angle_tolerance_deg``.

Logs written by the service before it used the channel constants (channels ``frame``,
``controller``, ``events``) are read too: frames are matched to updates by capture time, and
``dt_s`` is recomputed the way the control loop does.

What replay cannot reproduce: evidence masking by the behaviour layer (the hidden disc or sector of
a reached target), JPEG loss in the recorded frames, frames the recorder dropped, and controller
noise without a fixed ``noise_seed``. The report says how many updates had their frame.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from companion.config_file import read_config_file
from companion.errors import ConfigError, LogReadError
from companion.imaging import fit_size
from companion.recorder import channels
from companion.recorder.reader import LogRecord, decode_image, read_log
from companion.types import Frame

IMAGE_CHANNELS = (channels.IMAGE, "frame")
STEP_CHANNELS = (channels.CONTROL_STEP, "controller")
EVENT_CHANNELS = (channels.DECISION, "events")
RESET_AFTER_STEP_EVENTS = frozenset({"turn_complete"})  # the loop resets after that update
RESET_BEFORE_STEP_EVENTS = frozenset({"started"})
DT_MIN_S, DT_MAX_S = 1e-3, 0.5  # the control loop's clamp of dt between frames


@dataclass(frozen=True, slots=True)
class Commit:
    """A commitment: capture time of the frame of the update (s) and the chosen direction."""

    t_s: float
    direction_body: tuple[float, float, float] | None

    def azimuth_deg(self) -> float | None:
        if self.direction_body is None:
            return None
        f, r, _ = self.direction_body
        return math.degrees(math.atan2(r, f))


@dataclass(frozen=True, slots=True)
class CommitPair:
    recorded: Commit | None
    replayed: Commit | None
    dt_s: float | None = None
    angle_deg: float | None = None
    ok: bool = False


@dataclass
class ReplayResult:
    """The outcome of :func:`replay_log`."""

    steps: int = 0
    steps_with_frame: int = 0
    resized_frames: int = 0
    recorded: list[Commit] = field(default_factory=list)
    replayed: list[Commit] = field(default_factory=list)
    pairs: list[CommitPair] = field(default_factory=list)
    eigen_recorded: list[float] = field(default_factory=list)
    eigen_replayed: list[float] = field(default_factory=list)
    time_tolerance_s: float = 0.5
    angle_tolerance_deg: float = 15.0

    @property
    def match(self) -> bool:
        """Every recorded commitment has a replayed one in tolerance, and no extra ones."""
        return all(p.ok for p in self.pairs)

    def eigen_agreement(self) -> tuple[float, float] | None:
        """(median, max) of |Re(lambda) replayed - recorded| over the updates that recorded an
        eigenvalue; None if none did."""
        rec = np.asarray(self.eigen_recorded, dtype=float)
        rep = np.asarray(self.eigen_replayed, dtype=float)
        ok = np.isfinite(rec) & np.isfinite(rep)
        if not ok.any():
            return None
        diff = np.abs(rep[ok] - rec[ok])
        return float(np.median(diff)), float(diff.max())

    @property
    def frame_coverage(self) -> float:
        return self.steps_with_frame / self.steps if self.steps else 0.0


def load_run_sections(log: str | Path, config_file: str | Path | None
                      ) -> tuple[dict[str, Any], dict[str, Any]]:
    """The ``evidence`` and ``controller`` sections (plain dicts) for replaying ``log``: from
    ``config_file`` (YAML, the service's config file) when given, else from the log's
    ``/meta/config`` message. Raises ConfigError naming the file and the missing section."""
    if config_file is not None:
        path = Path(config_file)
        data = read_config_file(path)  # bounded, ConfigError for every problem
        source = str(path)
    else:
        data = None
        for record in read_log(log, channels=[channels.CONFIG]):
            data = record.message.get("config")
            break
        if data is None:
            raise ConfigError(
                f"{log}: the log has no {channels.CONFIG} message; pass the run's config file "
                "with --config FILE"
            )
        source = f"{log} ({channels.CONFIG})"
    if not isinstance(data, Mapping):
        raise ConfigError(f"{source}: the top level must be a mapping of sections")
    evidence = data.get("evidence", {"kind": "hsv"})
    controller = data.get("controller", {})
    for key, value in (("evidence", evidence), ("controller", controller)):
        if not isinstance(value, Mapping):
            raise ConfigError(f"{source}: key '{key}' must be a mapping, got {value!r}")
    return dict(evidence), dict(controller)


def _describe(section: str, source: str, exc: ValidationError) -> str:
    lines = [
        f"  {section}.{'.'.join(str(p) for p in err['loc'])}: {err['msg']}" for err in exc.errors()
    ]
    return (
        f"{source}: the {section} section does not validate (a log from another version of the "
        "software? pass a matching --config FILE):\n" + "\n".join(lines)
    )


def _vec3(value: Any) -> tuple[float, float, float] | None:
    if not isinstance(value, list | tuple) or len(value) != 3:
        return None
    return (float(value[0]), float(value[1]), float(value[2]))


def _angle_deg(a: tuple[float, float, float] | None, b: tuple[float, float, float] | None
               ) -> float | None:
    if a is None or b is None:
        return None
    va, vb = np.asarray(a, float), np.asarray(b, float)
    na, nb = float(np.linalg.norm(va)), float(np.linalg.norm(vb))
    if na == 0.0 or nb == 0.0:
        return None
    return math.degrees(math.acos(max(-1.0, min(1.0, float(va @ vb) / (na * nb)))))


def pair_commits(recorded: list[Commit], replayed: list[Commit], time_tolerance_s: float,
                 angle_tolerance_deg: float) -> list[CommitPair]:
    """Pair commitments in order, each recorded one with the nearest unused replayed one within
    ``time_tolerance_s``; unpaired ones on either side are mismatches."""
    pairs: list[CommitPair] = []
    used: set[int] = set()
    for rec in recorded:
        best: int | None = None
        for j, rep in enumerate(replayed):
            if j in used or abs(rep.t_s - rec.t_s) > time_tolerance_s:
                continue
            if best is None or abs(rep.t_s - rec.t_s) < abs(replayed[best].t_s - rec.t_s):
                best = j
        if best is None:
            pairs.append(CommitPair(rec, None))
            continue
        used.add(best)
        rep = replayed[best]
        angle = _angle_deg(rec.direction_body, rep.direction_body)
        same_dir = (angle is not None and angle <= angle_tolerance_deg) or (
            rec.direction_body is None and rep.direction_body is None
        )
        pairs.append(CommitPair(rec, rep, rep.t_s - rec.t_s, angle, same_dir))
    pairs.extend(CommitPair(None, rep) for j, rep in enumerate(replayed) if j not in used)
    pairs.sort(key=lambda p: (p.recorded or p.replayed).t_s)  # type: ignore[union-attr]
    return pairs


def _eig_re(msg: Mapping[str, Any]) -> float:
    for key in ("eigenvalue_re", "eigenvalue_real"):
        if key in msg and msg[key] is not None:
            return float(msg[key])
    return math.nan


class _Images:
    """The log's frames in write order, decoded only when an update needs them."""

    def __init__(self, records: Iterator[LogRecord]) -> None:
        self._it = records
        self._next: LogRecord | None = None
        self._held: LogRecord | None = None  # the newest frame passed so far
        self._advance()

    def _advance(self) -> None:
        self._next = next(self._it, None)

    @staticmethod
    def _key(record: LogRecord) -> tuple[int | None, float]:
        msg = record.message
        seq = int(msg["seq"]) if "seq" in msg else None
        return seq, float(msg.get("t_capture_s", record.t_s))

    def frame_for(self, seq: int | None, t_capture_s: float | None
                  ) -> tuple[Frame | None, bool]:
        """The frame of an update (exact, True) or the newest earlier one (held, False)."""
        while self._next is not None:
            img_seq, img_t = self._key(self._next)
            if seq is not None and img_seq is not None:
                if img_seq == seq:
                    return self._take(), True
                before = img_seq < seq
            elif t_capture_s is not None:
                if abs(img_t - t_capture_s) < 1e-6:
                    return self._take(), True
                before = img_t < t_capture_s
            else:
                break
            if not before:
                break
            self._held = self._next
            self._advance()
        return (self._decode(self._held) if self._held is not None else None), False

    def _take(self) -> Frame | None:
        record = self._next
        if record is None:
            raise RuntimeError("_take: expected record is not None")
        self._held = record
        self._advance()
        return self._decode(record)

    def _decode(self, record: LogRecord) -> Frame | None:
        try:
            image = decode_image(record.message)
        except (LogReadError, KeyError, ValueError):
            return None
        seq, t_cap = self._key(record)
        return Frame(-1 if seq is None else seq, t_cap, image)


def replay_log(log: str | Path, config_file: str | Path | None = None, *,
               time_tolerance_s: float = 0.5, angle_tolerance_deg: float = 15.0,
               default_dt_s: float = 0.05) -> ReplayResult:
    """Replay ``log`` with the run's configuration (see module docstring).

    Two passes over the log: the small records (updates, events) first, then the frames,
    streamed and decoded only when an update uses them, so memory stays flat for long flights.
    """
    from companion.controller import ControllerConfig, NeuralController
    from companion.evidence import create_stage
    from companion.types import DecisionPhase

    evidence_cfg, controller_cfg = load_run_sections(log, config_file)
    source = str(config_file) if config_file is not None else f"{log} ({channels.CONFIG})"
    try:
        stage = create_stage(evidence_cfg)
    except ValidationError as exc:
        raise ConfigError(_describe("evidence", source, exc)) from None
    try:
        controller_config = ControllerConfig.model_validate(controller_cfg)
    except ValidationError as exc:
        raise ConfigError(_describe("controller", source, exc)) from None
    controller = NeuralController.from_config(controller_config)
    result = ReplayResult(time_tolerance_s=time_tolerance_s,
                          angle_tolerance_deg=angle_tolerance_deg)
    size_hw = (controller.config.evidence_height, controller.config.evidence_width)
    size_wh = (size_hw[1], size_hw[0])
    images = _Images(read_log(log, channels=IMAGE_CHANNELS))
    prev_capture_s: float | None = None
    recorded_phase = DecisionPhase.NO_EVIDENCE.value
    last_used: Frame | None = None
    evidence: np.ndarray | None = None
    reset_after = False
    for record in read_log(log, channels=STEP_CHANNELS + EVENT_CHANNELS):
        msg = record.message
        if record.channel in EVENT_CHANNELS:
            name = str(msg.get("event", ""))
            if name in RESET_BEFORE_STEP_EVENTS:
                controller.reset()
                stage.reset()
                prev_capture_s = None
            elif name in RESET_AFTER_STEP_EVENTS:
                reset_after = True
            continue
        result.steps += 1
        seq = int(msg["seq"]) if "seq" in msg else None
        t_cap = float(msg["t_capture_s"]) if msg.get("t_capture_s") is not None else None
        frame, exact = images.frame_for(seq, t_cap)
        if frame is None:
            continue  # nothing to feed yet
        result.steps_with_frame += int(exact)
        t_capture_s = t_cap if t_cap is not None else frame.t_capture_s
        if "dt_s" in msg:
            dt_s = float(msg["dt_s"])
        elif prev_capture_s is None:
            dt_s = default_dt_s
        else:
            dt_s = min(max(t_capture_s - prev_capture_s, DT_MIN_S), DT_MAX_S)
        prev_capture_s = t_capture_s
        if last_used is None or frame.seq != last_used.seq or frame.seq < 0:
            last_used = frame
            if frame.image_bgr.shape[:2] != size_hw:  # logged smaller than it was flown
                result.resized_frames += 1
                frame = Frame(frame.seq, frame.t_capture_s, fit_size(frame.image_bgr, size_wh))
            evidence = stage.process(frame)
        if evidence is None:
            raise RuntimeError("replay_log: expected evidence is not None")
        out = controller.update(evidence, dt_s)
        phase = str(msg.get("phase", recorded_phase))
        if "committed_now" in msg:
            committed = bool(msg["committed_now"])
        else:
            committed = phase == DecisionPhase.COMMITTED.value and recorded_phase != phase
        recorded_phase = phase
        if committed:
            result.recorded.append(Commit(t_capture_s, _vec3(msg.get("direction_body"))))
        if out.committed_now:
            result.replayed.append(Commit(t_capture_s, out.direction_body))
        result.eigen_recorded.append(_eig_re(msg))
        result.eigen_replayed.append(float(np.real(out.eigenvalue)))
        if reset_after:
            controller.reset()
            reset_after = False
    result.pairs = pair_commits(result.recorded, result.replayed, time_tolerance_s,
                                angle_tolerance_deg)
    return result

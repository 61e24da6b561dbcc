"""The synthetic camera's frame loop and its faults.

``CameraLoop.run()`` renders a frame from the current pose at ``rate_hz`` (fixed-rate ticks on
the event loop's monotonic clock; a late tick is skipped rather than bunched), stamps it with
``time.time()`` at render, encodes it and publishes it on the stream. ``inject(fault)`` applies a
camera fault (from the scenario's schedule or at run time):

- ``camera_freeze`` ``mode: stall``: no frames and no sequence numbers for the duration.
  ``mode: stuck``: the last image is re-sent at the frame rate with its old capture time (new
  sequence numbers unless ``repeat_seq``), like a wedged capture driver.
- ``frame_drop``: frames are captured (they consume a sequence number, so the receiver sees the
  gap) but not delivered, each with ``probability`` and/or every ``every_nth``.
- ``corrupt_frames``: damaged-cable garbage: bands of rows replaced by noise, bands of rows
  shifted sideways, colour channels permuted, or truncated JPEG bytes.
- ``camera_latency``: frames are delivered ``latency_s`` after capture, with their true capture
  time, in order.

The capture time is stamped when the pose is sampled, just before rendering. A fault injected
before its ``at_s`` waits for it; one injected later starts at once; either way
it lasts ``duration_s`` of scenario time.
"""

from __future__ import annotations

import asyncio
import collections
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from sitl.pose import Pose
from sitl.scenario import (
    CAMERA_FAULT_KINDS,
    CameraFreezeParams,
    CameraLatencyParams,
    CameraSpec,
    CorruptFramesParams,
    FaultSpec,
    FrameDropParams,
    ScenarioError,
    camera_fault_params,
)
from sitl.stream import JpegFrame, encode_jpeg

__all__ = ["CameraLoop", "FramePublisher", "FrameRenderer", "corrupt_image"]

_MAX_DELAYED_FRAMES = 512


class FrameRenderer(Protocol):
    def render(self, t_s: float, pose: Pose) -> np.ndarray: ...


class FramePublisher(Protocol):
    def publish_jpeg(self, frame: JpegFrame) -> None: ...


@dataclass(frozen=True)
class _Shot:
    """A frame decided on the event loop, to be rendered (possibly in a worker thread)."""

    seq: int
    t_s: float
    t_capture_s: float
    pose: Pose
    faults: tuple[_ActiveFault, ...]
    damage: tuple[tuple[str, float], ...]  # (corruption mode, rows_fraction)
    truncate_to: float | None


@dataclass(frozen=True)
class _ActiveFault:
    kind: str
    start_s: float
    end_s: float
    params: object


def corrupt_image(
    image_bgr: np.ndarray, mode: str, rows_fraction: float, rng: np.random.Generator
) -> np.ndarray:
    """A damaged copy of an (H, W, 3) uint8 BGR image.

    ``noise_rows``: bands of rows (``rows_fraction`` of the image in total) become uniform
    noise. ``shift_rows``: bands of rows are rolled sideways by a random amount and take a
    colour cast. ``swap_channels``: the colour channels are permuted (never the identity).
    """
    out = image_bgr.copy()
    h, w = out.shape[:2]
    if mode == "swap_channels":
        perms = [(0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)]
        return np.ascontiguousarray(out[:, :, list(perms[rng.integers(len(perms))])])
    n_rows = max(1, int(round(rows_fraction * h)))
    n_bands = int(rng.integers(1, 4))
    sizes = np.diff(np.linspace(0, n_rows, n_bands + 1).astype(int))
    for size in sizes:
        if size <= 0:
            continue
        r0 = int(rng.integers(0, max(1, h - size + 1)))
        band = slice(r0, r0 + int(size))
        if mode == "noise_rows":
            out[band] = rng.integers(0, 256, out[band].shape, dtype=np.uint8)
        elif mode == "shift_rows":
            shifted = np.roll(out[band], int(rng.integers(w // 8, w - w // 8)), axis=1)
            cast = rng.integers(-60, 61, 3)
            out[band] = np.clip(shifted.astype(np.int16) + cast, 0, 255).astype(np.uint8)
        else:
            raise ValueError(
                f"unknown corruption mode {mode!r}; allowed: noise_rows, shift_rows, swap_channels"
            )
    return out


class CameraLoop:
    """Renders, stamps, damages (when told) and publishes camera frames at ``camera.rate_hz``.

    ``pose_source()`` returns the current vehicle pose; ``clock()`` the current scenario time in
    seconds (what the world and the fault schedule run on); ``wall_clock()`` the capture time
    stamped on each frame (``time.time`` by default, as the stream convention requires).
    ``render_in_thread``: render and encode in a worker thread (numpy and OpenCV release the
    GIL), so the event loop (MAVLink, vehicle dynamics) keeps its timing while a frame renders;
    pose, clock and faults are still sampled on the event loop.
    """

    def __init__(
        self,
        camera: CameraSpec,
        renderer: FrameRenderer,
        server: FramePublisher,
        pose_source: Callable[[], Pose],
        clock: Callable[[], float],
        *,
        rng: np.random.Generator | None = None,
        wall_clock: Callable[[], float] = time.time,
        render_in_thread: bool = True,
    ) -> None:
        self.camera = camera
        self._renderer = renderer
        self._server = server
        self._pose_source = pose_source
        self._clock = clock
        self._wall_clock = wall_clock
        self._render_in_thread = render_in_thread
        self._rng = rng if rng is not None else np.random.default_rng(0)
        self._faults: list[_ActiveFault] = []
        self._delayed: collections.deque[tuple[float, JpegFrame]] = collections.deque()
        self._last_frame: JpegFrame | None = None
        self.seq = 0  # the last sequence number used
        self.frames_delivered = 0
        self.frames_dropped = 0
        self.frames_corrupted = 0

    # ------------------------------------------------------------------------------ faults

    def inject(self, fault: FaultSpec) -> None:
        """Apply a camera fault over [max(now, fault.at_s), that + fault.duration_s) of scenario
        time. Raises ScenarioError for a fault that is not a camera fault."""
        if fault.kind not in CAMERA_FAULT_KINDS:
            raise ScenarioError(
                f"CameraLoop.inject: {fault.kind!r} is not a camera fault; "
                f"allowed: {list(CAMERA_FAULT_KINDS)}"
            )
        start = max(self._clock(), fault.at_s)
        params = camera_fault_params(fault)
        self._faults.append(_ActiveFault(fault.kind, start, start + fault.duration_s, params))

    def active_faults(self, t_s: float | None = None) -> tuple[str, ...]:
        """Kinds of the faults in effect at scenario time ``t_s`` (default: now)."""
        t = self._clock() if t_s is None else t_s
        return tuple(f.kind for f in self._faults if f.start_s <= t < f.end_s)

    def _active(self, t_s: float) -> list[_ActiveFault]:
        self._faults = [f for f in self._faults if f.end_s > t_s]
        return [f for f in self._faults if f.start_s <= t_s]

    # -------------------------------------------------------------------------------- loop

    async def run(self) -> None:
        """Produce frames until cancelled."""
        loop = asyncio.get_running_loop()
        period_s = 1.0 / self.camera.rate_hz
        next_tick = loop.time()
        while True:
            now = loop.time()
            if now >= next_tick:
                shot = self._plan(now)
                if shot is not None:
                    if self._render_in_thread:
                        frame = await asyncio.to_thread(self._develop, shot)
                    else:
                        frame = self._develop(shot)
                    self._finish(now, shot, frame)
                next_tick += period_s
                if next_tick <= now:  # fell behind: skip ticks, do not bunch them
                    next_tick = now + period_s
            self._deliver_due(loop.time())
            wake = next_tick
            if self._delayed:
                wake = min(wake, self._delayed[0][0])
            await asyncio.sleep(max(0.0, wake - loop.time()))

    def tick(self, now_mono_s: float) -> None:
        """One frame period, synchronously: capture (or not, under faults) and queue the frame
        for delivery. ``now_mono_s`` is the monotonic time that latency is counted from."""
        shot = self._plan(now_mono_s)
        if shot is not None:
            self._finish(now_mono_s, shot, self._develop(shot))

    def _plan(self, now_mono_s: float) -> _Shot | None:
        """Decide what this tick produces: nothing (stall, drop), a stuck repeat (queued here),
        or a new frame to render (returned). Runs on the event loop: samples pose and clock."""
        t_s = self._clock()
        faults = self._active(t_s)
        freeze = next((f for f in faults if f.kind == "camera_freeze"), None)
        if freeze is not None:
            if not isinstance(freeze.params, CameraFreezeParams):
                raise TypeError("_plan: expected isinstance(freeze.params, CameraFreezeParams)")
            if freeze.params.mode == "stuck" and self._last_frame is not None:
                old = self._last_frame
                if not freeze.params.repeat_seq:
                    self.seq += 1
                seq = old.seq if freeze.params.repeat_seq else self.seq
                self._enqueue(now_mono_s, faults, JpegFrame(seq, old.t_capture_s, old.jpeg))
            return None

        self.seq += 1
        t_capture = self._wall_clock()
        pose = self._pose_source()
        for f in faults:
            if f.kind == "frame_drop":
                if not isinstance(f.params, FrameDropParams):
                    raise TypeError("_plan: expected isinstance(f.params, FrameDropParams)")
                nth = f.params.every_nth
                if (nth is not None and self.seq % nth == 0) or (
                    f.params.probability > 0 and self._rng.random() < f.params.probability
                ):
                    self.frames_dropped += 1
                    return None

        damage: list[tuple[str, float]] = []
        truncate_to: float | None = None
        for f in faults:
            if f.kind == "corrupt_frames":
                if not isinstance(f.params, CorruptFramesParams):
                    raise TypeError("_plan: expected isinstance(f.params, CorruptFramesParams)")
                if self._rng.random() >= f.params.probability:
                    continue
                mode = f.params.modes[int(self._rng.integers(len(f.params.modes)))]
                self.frames_corrupted += 1
                if mode == "truncate_jpeg":
                    truncate_to = f.params.truncate_keep_fraction
                else:
                    damage.append((mode, f.params.rows_fraction))
        return _Shot(self.seq, t_s, t_capture, pose, tuple(faults), tuple(damage), truncate_to)

    def _develop(self, shot: _Shot) -> JpegFrame:
        """Render, damage and encode one frame (safe to run in a worker thread)."""
        image = self._renderer.render(shot.t_s, shot.pose)
        for mode, rows_fraction in shot.damage:
            image = corrupt_image(image, mode, rows_fraction, self._rng)
        jpeg = encode_jpeg(image, self.camera.jpeg_quality)
        if shot.truncate_to is not None:
            jpeg = jpeg[: max(1, int(len(jpeg) * shot.truncate_to))]
        return JpegFrame(shot.seq, shot.t_capture_s, jpeg)

    def _finish(self, now_mono_s: float, shot: _Shot, frame: JpegFrame) -> None:
        self._last_frame = frame
        self._enqueue(now_mono_s, list(shot.faults), frame)

    def _enqueue(self, now_mono_s: float, faults: list[_ActiveFault], frame: JpegFrame) -> None:
        latency = 0.0
        for f in faults:
            if f.kind == "camera_latency":
                if not isinstance(f.params, CameraLatencyParams):
                    raise TypeError("_enqueue: expected isinstance(f.params, CameraLatencyParams)")
                latency = max(latency, f.params.latency_s)
        due = now_mono_s + latency
        if self._delayed:
            due = max(due, self._delayed[-1][0])  # never reorder frames
        if len(self._delayed) >= _MAX_DELAYED_FRAMES:
            self._delayed.popleft()
            self.frames_dropped += 1
        self._delayed.append((due, frame))
        self._deliver_due(now_mono_s)

    def _deliver_due(self, now_mono_s: float) -> None:
        while self._delayed and self._delayed[0][0] <= now_mono_s:
            _, frame = self._delayed.popleft()
            self._server.publish_jpeg(frame)
            self.frames_delivered += 1

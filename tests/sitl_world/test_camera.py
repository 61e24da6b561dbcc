"""Camera faults do what they say: freeze (stall, stuck), drops, corruption, latency."""

from __future__ import annotations

import asyncio
import time

import cv2
import numpy as np
import pytest

from sitl.camera import CameraLoop
from sitl.pose import Pose
from sitl.render import Renderer
from sitl.scenario import CameraSpec, FaultSpec, ScenarioError, load_scenario
from sitl.stream import JpegFrame, MjpegServer
from sitl.world import World

from .mjpeg_client import MjpegReader

RATE_HZ = 15.0


class FakeClock:
    def __init__(self) -> None:
        self.t_s = 0.0

    def __call__(self) -> float:
        return self.t_s


class Sink:
    def __init__(self) -> None:
        self.frames: list[tuple[float, JpegFrame]] = []  # (scenario time delivered, frame)
        self.clock: FakeClock | None = None

    def publish_jpeg(self, frame: JpegFrame) -> None:
        assert self.clock is not None
        self.frames.append((self.clock.t_s, frame))


@pytest.fixture(scope="module")
def renderer() -> Renderer:
    s = load_scenario("sym2")
    return Renderer(s.camera, World(s))


def _loop(renderer: Renderer, **camera: object) -> tuple[CameraLoop, FakeClock, Sink]:
    clock, sink = FakeClock(), Sink()
    sink.clock = clock
    cam = CameraSpec(rate_hz=RATE_HZ, **camera)
    loop = CameraLoop(
        cam,
        renderer,
        sink,
        pose_source=lambda: Pose((clock.t_s * 0.5, 0.0, -2.5), 0.0),
        clock=clock,
        rng=np.random.default_rng(5),
        wall_clock=lambda: 1000.0 + clock.t_s,
    )
    return loop, clock, sink


def _run_ticks(loop: CameraLoop, clock: FakeClock, seconds: float) -> None:
    for i in range(int(round(seconds * RATE_HZ))):
        clock.t_s = i / RATE_HZ
        loop.tick(now_mono_s=clock.t_s)


def _decode(jpeg: bytes) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)


def test_without_faults_every_tick_delivers_the_next_frame(renderer: Renderer) -> None:
    loop, clock, sink = _loop(renderer)
    _run_ticks(loop, clock, 2.0)
    assert [f.seq for _, f in sink.frames] == list(range(1, 31))
    assert [f.t_capture_s for _, f in sink.frames] == pytest.approx(
        [1000.0 + t for t, _ in sink.frames]
    )


def test_freeze_stall_sends_nothing_for_the_duration(renderer: Renderer) -> None:
    loop, clock, sink = _loop(renderer)
    loop.inject(FaultSpec(kind="camera_freeze", at_s=1.0, duration_s=0.6))
    _run_ticks(loop, clock, 3.0)
    delivered = [t for t, _ in sink.frames]
    assert not [t for t in delivered if 1.0 <= t < 1.6]
    assert [t for t in delivered if t >= 1.6], "frames resume after the freeze"
    seqs = [f.seq for _, f in sink.frames]
    assert seqs == sorted(set(seqs))


@pytest.mark.parametrize("repeat_seq", [False, True])
def test_freeze_stuck_repeats_the_last_image_with_its_old_time(
    renderer: Renderer, repeat_seq: bool
) -> None:
    loop, clock, sink = _loop(renderer)
    loop.inject(
        FaultSpec(
            kind="camera_freeze",
            at_s=1.0,
            duration_s=1.0,
            params={"mode": "stuck", "repeat_seq": repeat_seq},
        )
    )
    _run_ticks(loop, clock, 3.0)
    before = [f for t, f in sink.frames if t < 1.0][-1]
    stuck = [f for t, f in sink.frames if 1.0 <= t < 2.0]
    after = [f for t, f in sink.frames if t >= 2.0]
    assert len(stuck) == 15  # still at the frame rate
    assert all(f.jpeg == before.jpeg and f.t_capture_s == before.t_capture_s for f in stuck)
    if repeat_seq:
        assert {f.seq for f in stuck} == {before.seq}
    else:
        assert [f.seq for f in stuck] == list(range(before.seq + 1, before.seq + 16))
    assert after[0].t_capture_s > before.t_capture_s and after[0].jpeg != before.jpeg


def test_frame_drop_every_nth_leaves_gaps_in_seq(renderer: Renderer) -> None:
    loop, clock, sink = _loop(renderer)
    loop.inject(FaultSpec(kind="frame_drop", at_s=1.0, duration_s=2.0, params={"every_nth": 3}))
    _run_ticks(loop, clock, 4.0)
    seqs = {f.seq for _, f in sink.frames}
    window = range(16, 46)  # ticks at 1.0 .. 3.0 s
    assert all(s not in seqs for s in window if s % 3 == 0)
    assert all(s in seqs for s in window if s % 3)
    assert set(range(1, 16)) <= seqs and set(range(46, 61)) <= seqs
    assert loop.frames_dropped == 10


def test_frame_drop_probability(renderer: Renderer) -> None:
    loop, clock, sink = _loop(renderer)
    loop.inject(FaultSpec(kind="frame_drop", at_s=0.0, duration_s=100, params={"probability": 0.4}))
    _run_ticks(loop, clock, 200 / RATE_HZ)
    dropped = 200 - len(sink.frames)
    assert 55 <= dropped <= 105  # 80 expected; binomial sd 7
    assert max(f.seq for _, f in sink.frames) >= 195  # drops consume sequence numbers


def _corrupted(renderer: Renderer, mode: str) -> tuple[np.ndarray, JpegFrame, JpegFrame]:
    """A clean frame and a corrupted frame of the same pose and time."""
    clean_loop, c1, clean_sink = _loop(renderer)
    clean_loop.tick(0.0)
    loop, c2, sink = _loop(renderer)
    loop.inject(
        FaultSpec(
            kind="corrupt_frames",
            at_s=0.0,
            duration_s=1.0,
            params={"modes": [mode], "rows_fraction": 0.25},
        )
    )
    loop.tick(0.0)
    return _decode(clean_sink.frames[0][1].jpeg), clean_sink.frames[0][1], sink.frames[0][1]


@pytest.mark.parametrize("mode", ["noise_rows", "shift_rows"])
def test_corrupt_rows(renderer: Renderer, mode: str) -> None:
    clean, _, bad = _corrupted(renderer, mode)
    img = _decode(bad.jpeg)
    row_err = np.abs(img.astype(int) - clean.astype(int)).mean(axis=(1, 2))
    damaged = int((row_err > 12).sum())
    assert 0.15 * 144 <= damaged <= 0.4 * 144  # about rows_fraction of the rows, in bands
    assert (row_err < 4).sum() > 0.5 * 144  # the rest is the clean picture


def test_corrupt_swap_channels(renderer: Renderer) -> None:
    clean, _, bad = _corrupted(renderer, "swap_channels")
    img = _decode(bad.jpeg).astype(int)
    errs = {
        perm: np.abs(img - clean[:, :, list(perm)].astype(int)).mean()
        for perm in [(0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)]
    }
    best = min(errs, key=errs.get)
    assert best != (0, 1, 2) and errs[best] < 3 and errs[(0, 1, 2)] > 10


def test_corrupt_truncated_jpeg(renderer: Renderer) -> None:
    _, clean, bad = _corrupted(renderer, "truncate_jpeg")
    assert clean.jpeg.endswith(b"\xff\xd9")  # a complete JPEG ends with EOI
    assert bad.jpeg == clean.jpeg[: len(bad.jpeg)]
    assert len(bad.jpeg) == pytest.approx(len(clean.jpeg) / 2, abs=2)
    assert not bad.jpeg.endswith(b"\xff\xd9")


def test_corruption_probability_and_window(renderer: Renderer) -> None:
    loop, clock, sink = _loop(renderer)
    loop.inject(
        FaultSpec(kind="corrupt_frames", at_s=2.0, duration_s=2.0, params={"probability": 0.5})
    )
    _run_ticks(loop, clock, 6.0)
    assert 6 <= loop.frames_corrupted <= 24  # of 30 frames in the window, p = 0.5
    assert len(sink.frames) == 90  # corrupt frames are still delivered


def test_inject_rejects_vehicle_faults_and_times_windows(renderer: Renderer) -> None:
    loop, clock, _ = _loop(renderer)
    with pytest.raises(ScenarioError, match="camera_freeze"):
        loop.inject(FaultSpec(kind="link_loss", at_s=0.0, duration_s=1.0))
    clock.t_s = 5.0
    loop.inject(FaultSpec(kind="frame_drop", at_s=8.0, duration_s=1.0, params={"every_nth": 2}))
    loop.inject(
        FaultSpec(kind="camera_latency", at_s=1.0, duration_s=2.0, params={"latency_s": 0.1})
    )
    assert loop.active_faults(5.0) == ("camera_latency",)  # late injection starts now
    assert loop.active_faults(7.5) == ()
    assert loop.active_faults(8.5) == ("frame_drop",)  # early injection waits for at_s


# ------------------------------------------------------------------ over the real stream


async def _stream_parts(fault: FaultSpec, seconds: float) -> tuple[list, float]:
    s = load_scenario("sym2")
    cam = CameraSpec(rate_hz=30)
    renderer = Renderer(cam, World(s))
    t0 = time.monotonic()
    wall0 = time.time()
    async with MjpegServer() as server:
        loop = CameraLoop(
            cam,
            renderer,
            server,
            lambda: Pose((0.0, 0.0, -2.5), 0.0),
            clock=lambda: time.monotonic() - t0,
        )
        loop.inject(fault)
        reader = await MjpegReader.open("127.0.0.1", server.port)
        parts = []
        try:
            async with asyncio.TaskGroup() as tg:
                task = tg.create_task(loop.run())
                try:
                    async with asyncio.timeout(seconds):
                        while True:
                            parts.append(await reader.next_part())
                except TimeoutError:
                    pass
                task.cancel()
        finally:
            await reader.close()
    return parts, wall0


async def test_latency_over_the_stream() -> None:
    """Arrival minus X-Capture-Time is at least the injected latency, inside the window."""
    latency = 0.25
    parts, wall0 = await _stream_parts(
        FaultSpec(kind="camera_latency", at_s=0.6, duration_s=0.8, params={"latency_s": latency}),
        2.2,
    )
    delays_in = [
        p.t_arrival_s - p.t_capture_s for p in parts if 0.65 <= p.t_capture_s - wall0 < 1.35
    ]
    delays_out = [p.t_arrival_s - p.t_capture_s for p in parts if p.t_capture_s - wall0 < 0.5]
    assert len(delays_in) >= 10 and len(delays_out) >= 5
    assert min(delays_in) >= latency - 0.005  # never early (and the capture time is true)
    assert np.median(delays_in) < latency + 0.2
    assert np.median(delays_out) < latency / 2
    seqs = [p.seq for p in parts]
    assert seqs == sorted(seqs)  # in order through the delay line


async def test_freeze_over_the_stream() -> None:
    parts, wall0 = await _stream_parts(
        FaultSpec(kind="camera_freeze", at_s=0.5, duration_s=0.7), 1.8
    )
    captures = [p.t_capture_s - wall0 for p in parts]
    assert not [c for c in captures if 0.52 <= c < 1.18]  # nothing captured while frozen
    arrivals = np.array([p.t_arrival_s for p in parts])
    assert np.diff(arrivals).max() >= 0.6  # the client saw no new seq for the duration
    assert [c for c in captures if c >= 1.2], "frames resume"
    seqs = [p.seq for p in parts]
    assert seqs == sorted(set(seqs))

"""Contract tests run over EVERY registered evidence stage (built-ins and entry points)."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from companion.errors import EvidenceError
from companion.evidence import EvidenceStage, available_stages, create_stage
from companion.types import Frame
from tests.io.scenes import H_PX, W_PX, scene_frame

STAGES = sorted(available_stages())
N_FRAMES = 6


def _stage(name: str) -> EvidenceStage:
    plugin = available_stages()[name]
    return plugin.factory(plugin.config_type.model_validate({"kind": name}))


def _run(stage: EvidenceStage, frames: list[Frame]) -> list[np.ndarray]:
    return [stage.process(f) for f in frames]


FRAMES = [scene_frame(i) for i in range(N_FRAMES)]

CORRUPT = {
    "float image": Frame(99, 0.0, np.zeros((H_PX, W_PX, 3), np.float64)),
    "grey image": Frame(99, 0.0, np.zeros((H_PX, W_PX), np.uint8)),
    "four channels": Frame(99, 0.0, np.zeros((H_PX, W_PX, 4), np.uint8)),
    "empty": Frame(99, 0.0, np.zeros((0, 0, 3), np.uint8)),
    "not an array": Frame(99, 0.0, None),  # type: ignore[arg-type]
    "list": Frame(99, 0.0, [[1, 2, 3]]),  # type: ignore[arg-type]
}


def test_builtins_are_registered():
    assert {"hsv", "flow"} <= set(STAGES)


@pytest.mark.parametrize("name", STAGES)
def test_output_shape_dtype_finite_nonnegative(name):
    stage = _stage(name)
    assert isinstance(stage, EvidenceStage)
    assert stage.name == name
    for out in _run(stage, FRAMES):
        assert out.shape == (H_PX, W_PX)
        assert out.dtype == np.float32
        assert np.isfinite(out).all()
        assert (out >= 0).all()


@pytest.mark.parametrize("name", STAGES)
def test_responds_to_the_scene(name):
    """Some evidence appears somewhere in the synthetic scene (a green disk, a moving square)."""
    outs = _run(_stage(name), FRAMES)
    assert max(float(o.max()) for o in outs) > 0.0


@pytest.mark.parametrize("name", STAGES)
@pytest.mark.parametrize("bad", sorted(CORRUPT))
def test_corrupt_frame_rejected_and_state_unchanged(name, bad):
    stage, twin = _stage(name), _stage(name)
    stage.process(FRAMES[0])
    twin.process(FRAMES[0])
    with pytest.raises(EvidenceError):
        stage.process(CORRUPT[bad])
    np.testing.assert_array_equal(stage.process(FRAMES[1]), twin.process(FRAMES[1]))


@pytest.mark.parametrize("name", STAGES)
def test_deterministic(name):
    a, b = _run(_stage(name), FRAMES), _run(_stage(name), FRAMES)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("name", STAGES)
def test_reset_forgets_history(name):
    fresh = _run(_stage(name), FRAMES[3:])
    stage = _stage(name)
    _run(stage, FRAMES[:3])
    stage.reset()
    for x, y in zip(_run(stage, FRAMES[3:]), fresh, strict=True):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("name", STAGES)
def test_config_is_frozen_and_strict(name):
    plugin = available_stages()[name]
    cfg = plugin.config_type.model_validate({"kind": name})
    with pytest.raises(ValidationError):
        plugin.config_type.model_validate({"kind": name, "no_such_parameter": 1})
    with pytest.raises(ValidationError):
        cfg.kind = "other"  # type: ignore[misc]
    assert create_stage(cfg).name == name
    assert create_stage(cfg.model_dump()).name == name

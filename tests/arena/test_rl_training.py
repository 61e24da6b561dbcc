"""A tiny PPO training run exports weights whose numpy forward pass equals the torch policy.

Needs the optional `rl` extra; skipped where it is not installed (CI installs only `dev`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("torch")


@pytest.mark.slow
def test_exported_weights_reproduce_the_trained_policy(tmp_path: Path) -> None:
    from stable_baselines3 import PPO

    from companion.research.arena.planners.rl import OBS_DIM, load_weights
    from companion.research.arena.rl_train import TrainSettings, train

    out = tmp_path / "policy.npz"
    settings = TrainSettings(total_steps=1024, n_envs=1, n_steps=512, seed=3)
    model = train(settings, out, return_model=True)
    assert isinstance(model, PPO)
    w = load_weights(out)
    obs = np.random.default_rng(0).normal(size=(8, OBS_DIM)).astype(np.float32)
    action, _ = model.predict(obs, deterministic=True)
    np.testing.assert_allclose(np.tanh(action), [w.forward(o) for o in obs], atol=1e-5)

"""The Gymnasium env: spaces, Algorithm 1 rewards, and Stable-Baselines3's DQN runs on it."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from synthetic_homes import LABELS, synthetic_arrays, synthetic_home

from scenepolicy.labelling import LabellingRule


def _env(tmp_path, **kw):
    from scenepolicy.training.gym_env import SceneLabelEnv

    home = synthetic_home("Home_960_1", rows=3, cols=4, rooms=(0, 0, 3, 3), root=tmp_path / "Home_960_1")
    (home.root / "jpg_rgb").mkdir(parents=True)
    rng = np.random.default_rng(0)
    for p in home.points:
        base = rng.integers(0, 255, 3)
        for name in p.views:
            img = np.clip(base + rng.normal(0, 30, (48, 48, 3)), 0, 255).astype(np.uint8)
            Image.fromarray(img).save(home.root / "jpg_rgb" / name)
    return SceneLabelEnv([home], [synthetic_arrays(home)], LABELS, n_paths_per_home=20, **kw)


def test_env_spaces_and_rewards(tmp_path):
    from gymnasium.utils.env_checker import check_env

    env = _env(tmp_path, image_size=36, with_prev_probs=True, rule=LabellingRule("bayes", 0.9))
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=0, options={"path": 3})
    assert obs["prev"].shape == (3, 36, 36) and obs["prev"].dtype == np.uint8
    np.testing.assert_array_equal(obs["prev"], obs["cur"])  # first node: previous image = current
    np.testing.assert_allclose(obs["prev_probs"], 0.2)
    n = len(env.paths[3][1])
    total = 0
    for t in range(n):
        obs, r, term, trunc, info = env.step(5 if t else 2)
        assert r == info["reward_vector"][5 if t else 2] and r in (0.0, 1.0, 2.0)
        total += 1
        assert term == (t == n - 1) and not trunc
    assert total == n


def test_stable_baselines3_dqn_runs(tmp_path):
    sb3 = pytest.importorskip("stable_baselines3")
    import torch

    torch.set_num_threads(1)
    env = _env(tmp_path, image_size=36)
    model = sb3.DQN(
        "MultiInputPolicy", env, learning_starts=100, buffer_size=200, batch_size=16, learning_rate=2.5e-4,
        target_update_interval=400, gamma=0.0, train_freq=1, exploration_fraction=0.5, seed=5, verbose=0,
        policy_kwargs={"features_extractor_kwargs": {"cnn_output_dim": 32}, "net_arch": [32]},
    )
    model.learn(total_timesteps=300)
    assert model.num_timesteps >= 300
    obs, _ = env.reset(seed=1)
    a, _ = model.predict(obs, deterministic=True)
    assert 0 <= int(a) < 6


def test_features_observation(tmp_path):
    env = _env(tmp_path, obs="features", with_prev_probs=True)
    obs, _ = env.reset(seed=0)
    assert obs.shape == env.observation_space.shape == (16 * 2 + 5,)

"""The paper's Gymnasium env: spaces, Algorithm 1 rewards, Stable-Baselines3's DQN runs on it, and
`gymnasium.make("scenepolicy/NodeLabelling-v0", homes=DIR, bundle=DIR)` builds it from folders
(tests/test_gym_make.py: with no arguments, and after `import gymnasium` alone)."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

import requires

from synthetic_homes import LABELS, synthetic_arrays, synthetic_home

from scenepolicy.labelling import LabellingRule


def _env(tmp_path, **kw):
    from scenepolicy.training.paper.gym_env import SceneLabelEnv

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
    sb3 = requires.module("stable_baselines3", requires.DEV_EXTRA)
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
    space = env.observation_space
    assert np.isfinite(space.low).all() and np.isfinite(space.high).all()
    np.testing.assert_array_equal(space.low[-5:], 0.0)
    np.testing.assert_array_equal(space.high[-5:], 1.0)
    for _ in range(5):
        assert space.contains(obs)
        obs, _, term, _, _ = env.step(env.action_space.sample())
        if term:
            obs, _ = env.reset()


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    """Two small AVD-layout homes and a tiny bundle, as a user has them: folders on disk."""
    from avd_fixture import write_small_homes
    from scenepolicy.export.tiny_bundle import make_tiny_bundle

    root = tmp_path_factory.mktemp("gym")
    return write_small_homes(root / "homes", (21, 22)), make_tiny_bundle(root / "bundle", size=32)


@pytest.mark.parametrize("obs", ["images", "features"])
def test_gym_make_from_a_homes_folder_and_a_bundle(folders, obs, tmp_path):
    import warnings

    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    import scenepolicy.training  # noqa: F401  (registers the id)

    homes, bundle = folders
    env = gym.make("scenepolicy/NodeLabelling-v0", homes=str(homes), bundle=str(bundle), obs=obs, with_prev_probs=True,
                   render_mode="rgb_array", n_paths_per_home=10, render_path=str(tmp_path / "human.png"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # every checker warning fails the test
        check_env(env.unwrapped)  # renders too: rgb_array, and human through the spec
    assert (tmp_path / "human.png").is_file()
    spaces = env.observation_space.spaces.values() if obs == "images" else [env.observation_space]
    for sp in spaces:
        assert np.isfinite(sp.low).all() and np.isfinite(sp.high).all()
    inner = env.unwrapped
    assert [h.name for h in inner.data.homes] == ["Home_021_1", "Home_022_1"]
    assert inner.rule.to_dict() == {"kind": "bayes", "stay_prob": 0.9}  # the bundle's labelling rule
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3 and frame.shape[1] > frame.shape[0]
    env.step(0)
    assert not np.array_equal(env.render(), frame)  # the picture follows the walk
    env.close()


def test_human_render_writes_a_png(folders, tmp_path):
    import gymnasium as gym

    import scenepolicy.training  # noqa: F401

    homes, bundle = folders
    png = tmp_path / "frame.png"
    env = gym.make("scenepolicy/NodeLabelling-v0", homes=str(homes / "Home_021_1"), bundle=str(bundle), render_mode="human",
                   render_path=str(png))
    env.reset(seed=2)
    assert png.is_file()
    first = png.read_bytes()
    assert env.render() is None
    env.step(5)
    assert png.read_bytes() != first
    with Image.open(png) as im:
        assert im.mode == "RGB" and im.size[0] > 200


def test_make_env_names_a_missing_bundle(folders):
    from scenepolicy.errors import UserError
    from scenepolicy.training.paper.gym_env import make_env

    homes, _ = folders
    with pytest.raises(UserError, match="bundle folder not found"):
        make_env(homes, homes / "no_bundle")


def test_registered_on_import_and_declared_as_plugin():
    import subprocess
    import sys
    from pathlib import Path

    code = ("import gymnasium, scenepolicy.training; "
            "print(gymnasium.spec('scenepolicy/NodeLabelling-v0').entry_point, gymnasium.spec('scenepolicy/LookAround-v0').entry_point)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["scenepolicy.training.paper.gym_env:make_env", "scenepolicy.training.gated.lookaround_gym:make_lookaround_env"]
    text = (Path(__file__).resolve().parents[1] / "pyproject.toml").read_text()
    section = text.split('[project.entry-points."gymnasium.envs"]')[1].split("\n[")[0]
    assert '__root__ = "scenepolicy.training:register_envs"' in section

"""`scenepolicy/LookAround-v0`: Gymnasium's checker passes, its rewards and states are the training
walk's (training.gated.lookaround_env.LookAround) step for step, forbidden actions fall back as
documented, and Stable-Baselines3's DQN learns on it."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from scenepolicy import gated_state as G


@pytest.fixture(scope="module")
def homes(tmp_path_factory):
    from avd_fixture import write_small_homes

    return write_small_homes(tmp_path_factory.mktemp("lookaround-gym") / "homes", (41, 42))


@pytest.fixture
def make(homes, gated_bundle, tmp_path):
    import gymnasium as gym

    import scenepolicy.training  # noqa: F401  (registers the ids)

    def make(**kw):
        return gym.make("scenepolicy/LookAround-v0", homes=str(homes), bundle=str(gated_bundle), cache=str(tmp_path),
                        n_paths_per_home=10, **kw)
    return make


def test_check_env_passes(make):
    from gymnasium.utils.env_checker import check_env

    env = make()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # every checker warning fails the test
        check_env(env.unwrapped)
    space = env.observation_space
    assert space.shape == (G.state_dim(5),) and np.isfinite(space.low).all() and np.isfinite(space.high).all()
    np.testing.assert_allclose(space.high[-2:], [0.8, 0.05])  # the price part spans train gated's price ranges


def test_steps_are_the_training_walk(make, gated_bundle):
    """Random allowed actions at a fixed price: every state and reward equals LookAround's, the
    episode ends with the path, and the node records give the labels."""
    from scenepolicy.bundle import load_bundle
    from scenepolicy.training.gated.lookaround_env import LookAround

    env = make(run_price=0.3, turn_price=0.02)
    inner = env.unwrapped
    rng = np.random.default_rng(0)
    for path in (0, 7, 13):
        obs, info = env.reset(seed=1, options={"path": path, "pose": True})
        assert info["price"] == (0.3, 0.02) and info["pose"]
        twin = LookAround(inner.paths, np.array([path]), np.array([[0.3, 0.02]], np.float32), np.array([True]),
                          load_bundle(gated_bundle).labelling.stay_prob, parts=inner.parts)
        nodes, total, twin_total, steps = 0, 0.0, 0.0, 0
        terminated = False
        while not terminated:
            np.testing.assert_allclose(obs, twin.state()[0], atol=1e-6)
            np.testing.assert_array_equal(env.unwrapped.action_masks(), twin.mask()[0])
            a = int(rng.choice(np.nonzero(twin.mask()[0])[0]))
            obs, r, terminated, truncated, info = env.step(a)
            tr, _ = twin.step(np.array([a]))
            assert not info["masked"] and not truncated and r == pytest.approx(float(tr[0]))
            total, twin_total, steps = total + r, twin_total + float(tr[0]), steps + 1
            nodes += info["node_ended"]
            if info["node_ended"]:
                assert info["correct"] == (info["label"] == info["truth"])
        assert nodes == int(inner.paths.length[path]) and terminated == bool(twin.done[0])
        assert total == pytest.approx(twin_total) and steps >= nodes


def test_forbidden_actions_fall_back(make):
    env = make(run_price=0.1, turn_price=0.0)
    env.reset(seed=0, options={"path": 0})
    _, r, _, _, info = env.step(G.ACCEPT)  # inherit at a path's first node: classify the frame in hand
    assert info["masked"] and info["action"] == "rotate_0" and r == pytest.approx(-0.1) and not info["node_ended"]
    _, r, _, _, info = env.step(2)  # the same view again: accept
    assert info["masked"] and info["action"] == "accept" and info["node_ended"] and r in (0.0, 1.0)
    with pytest.raises(ValueError, match="outside 0..5"):
        env.step(6)


def test_prices_drawn_per_episode_within_the_space(make):
    env = make()
    prices = {env.reset(seed=s)[1]["price"] for s in range(6)}
    assert len(prices) == 6
    assert all(0.01 <= run <= 0.8 and 0.0 <= turn <= 0.05 for run, turn in prices)
    with pytest.raises(ValueError, match="run prices 0..0.8"):
        env.reset(options={"price": (2.0, 0.0)})


def test_a_bundle_without_a_gate_is_refused(homes, shared_bundle, tmp_path):
    from scenepolicy.errors import UserError
    from scenepolicy.training.gated.lookaround_gym import make_lookaround_env

    with pytest.raises(UserError, match="needs a gated bundle"):
        make_lookaround_env(homes, shared_bundle, cache=tmp_path)


def test_stable_baselines3_dqn_runs(make):
    sb3 = pytest.importorskip("stable_baselines3")
    import torch

    torch.set_num_threads(1)
    env = make()
    model = sb3.DQN("MlpPolicy", env, learning_starts=100, buffer_size=500, batch_size=16, train_freq=1,
                    target_update_interval=100, exploration_fraction=0.5, seed=3, verbose=0, policy_kwargs={"net_arch": [32]})
    model.learn(total_timesteps=300)
    assert model.num_timesteps >= 300
    obs, _ = env.reset(seed=2)
    action, _ = model.predict(obs, deterministic=True)
    assert 0 <= int(action) < 6

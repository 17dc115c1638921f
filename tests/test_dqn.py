"""The DQN trainer: Table I config, the replay / target / checkpoint schedule, smoke runs."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest
import torch

from synthetic_homes import LABELS, synthetic_arrays, synthetic_home

from scenepolicy.actions import INHERIT
from scenepolicy.labelling import LabellingRule


def _data(n_homes=2, seed=0):
    from scenepolicy.training.paper.dqn import HomeSet

    homes = [synthetic_home(f"Home_9{i:02d}_1", rooms=((0, 0, 1, 1, 3, 3), (4, 4, 2, 2, 0, 1))[i % 2]) for i in range(n_homes)]
    return HomeSet(homes, [synthetic_arrays(h, seed=seed + i) for i, h in enumerate(homes)], LABELS)


def test_table_one_defaults():
    from scenepolicy.training.paper.dqn import VARIANTS, DQNConfig, variant_config

    c = DQNConfig()
    assert set(VARIANTS) == {"paper", "faithful", "vsm"} and variant_config("faithful") == c  # the defaults are the reference row
    assert (c.random_steps, c.greedy_prob, c.replay_size, c.train_start, c.batch_size) == (200, 0.9, 200, 100, 16)
    assert (c.lr, c.target_update, c.gamma, c.checkpoint_every) == (2.5e-4, 400, 0.0, 25)
    assert c.seeds == (5, 10, 15, 20, 25)
    assert c.run_cost == 0.0 and c.labelling == "overwrite" and c.targets == "taken"
    assert DQNConfig.from_dict(c.to_dict()) == c
    assert variant_config("vsm").method == "vsm" and variant_config("vsm").labelling == "bayes"
    assert variant_config("faithful", run_cost=0.25).run_cost == 0.25
    assert variant_config("paper").model == "two_input" and not variant_config("paper").freeze_backbone
    assert variant_config("vsm", stay_prob=None).stay_prob is None  # a flag given as none: tuned on the training homes
    with pytest.raises(ValueError):
        variant_config("nope")
    with pytest.raises(ValueError):
        DQNConfig(model="two_input", freeze_backbone=True)


def test_schedule_functions():
    from scenepolicy.training.paper.dqn import DQNConfig, is_random_step, should_checkpoint, should_copy_target, should_train

    c = DQNConfig()
    rng = np.random.default_rng(0)
    assert all(is_random_step(s, c, rng) for s in range(200))
    later = np.mean([is_random_step(s, c, rng) for s in range(200, 20200)])
    assert 0.08 < later < 0.12  # greedy with p = 0.9
    assert not should_train(99, c) and should_train(100, c)
    assert [s for s in range(1, 1300) if should_copy_target(s, c)] == [400, 800, 1200]
    assert [s for s in range(1, 101) if should_checkpoint(s, c)] == [25, 50, 75, 100]


def test_replay_memory_ring():
    from scenepolicy.training.paper.dqn import ReplayMemory

    m = ReplayMemory(200, 5)
    for i in range(450):
        m.push(i, i, np.full(5, 0.2), i % 6, float(i), np.zeros(6), -1)
    assert len(m) == 200 and m.n == 450
    assert set(m.cur.tolist()) == set(range(250, 450))  # the oldest 250 were overwritten
    idx = m.sample(np.random.default_rng(0), 16)
    assert len(set(idx.tolist())) == 16


def test_training_loop_follows_the_schedule(tmp_path):
    """Random actions for 200 steps, gradient steps from step 100, target copy every 400 steps,
    a checkpoint every 25 steps, reward per step in the CSV."""
    from scenepolicy.training.paper.dqn import DQNConfig, Validator, make_paths, train_seed

    data = _data()
    paths = make_paths(data.homes, 60, 0, 4, 12)
    val = _data(1, seed=7)
    vpaths = make_paths(val.homes, 20, 5, 4, 12)
    cfg = DQNConfig(epochs=3)
    ckpts = []
    res = train_seed(cfg, 5, data, paths, Validator(val, vpaths, cfg.rule(), "policy"), csv_path=tmp_path / "r.csv",
                     progress=False, max_steps=850, on_checkpoint=lambda s, net, m: ckpts.append(s))
    rows = list(csv.DictReader(open(tmp_path / "r.csv")))
    assert len(rows) == len(res.rewards) == 850
    assert all(r["random"] == "1" for r in rows[:200])
    later = np.mean([r["random"] == "1" for r in rows[200:]])
    assert 0.04 < later < 0.18
    assert all(math.isnan(float(r["loss"])) for r in rows[:100]) and all(np.isfinite(float(r["loss"])) for r in rows[100:])
    assert res.target_copies == [400, 800]
    assert ckpts == list(range(25, 851, 25)) and len(res.selection) == len(ckpts)
    assert res.best_step in ckpts
    np.testing.assert_allclose([float(r["reward"]) for r in rows], res.rewards)
    assert set(np.unique(res.rewards)) <= {0.0, 1.0, 2.0}


def test_first_node_uses_classifier_on_current_image():
    """Algorithm 2: at a path's first node the previous label/score are f_s on the current image."""
    from scenepolicy.training.paper.dqn import DQNConfig, node_outcome
    from scenepolicy.training.paper.reward import reward_vector

    data = _data(1)
    cfg = DQNConfig()
    rule = cfg.rule()
    ref = (3, 4)
    out = node_outcome(data, cfg, rule, 0, ref, None)
    p = data.probs[data.row(0, ref)]
    truth = LABELS.index(data.homes[0].points[3].label)
    rot = [int(data.probs[data.row(0, (3, (4 + h) % 12))].argmax()) for h in (-2, -1, 0, 1, 2)]
    np.testing.assert_allclose(out.reward_vec, reward_vector(int(p.argmax()), float(p.max()), truth, rot))
    # later node: the previous belief decides, and inherit keeps it
    prev = np.array([0.05, 0.05, 0.05, 0.8, 0.05])
    out = node_outcome(data, cfg, rule, 0, ref, prev)
    np.testing.assert_allclose(out.beliefs[INHERIT], prev)
    np.testing.assert_allclose(out.reward_vec, reward_vector(3, 0.8, truth, rot))


def test_correct_reward_variant():
    from scenepolicy.training.paper.dqn import DQNConfig, node_outcome

    data = _data(1)
    cfg = DQNConfig(reward="correct", run_cost=0.25, labelling="bayes", stay_prob=0.9)
    prev = np.array([0.05, 0.05, 0.05, 0.8, 0.05])
    out = node_outcome(data, cfg, cfg.rule(), 0, (3, 4), prev)
    truth = LABELS.index(data.homes[0].points[3].label)
    want = (out.beliefs.argmax(axis=1) == truth).astype(float) - np.array([0.25] * 5 + [0.0])
    np.testing.assert_allclose(out.reward_vec, want)


COSTED = dict(head_parts=("prev", "cur", "absdiff", "prod", "prev_probs"), hidden=128, proj=128, targets="all",
              labelling="bayes", reward="correct", run_cost=0.25, select_max_re=0.40)


@pytest.mark.parametrize("variant, extra", [("faithful", {}), ("faithful", COSTED), ("vsm", {})])
def test_smoke_training_and_checkpoint_roundtrip(tmp_path, variant, extra):
    from scenepolicy.training.paper.dqn import Validator, make_paths, train_seed, variant_config
    from scenepolicy.training.paper.policy_model import head_q_fn, load_policy, save_policy

    data = _data()
    val = _data(1, seed=7)
    cfg = variant_config(variant, epochs=1, stay_prob=0.9, **extra)
    paths = make_paths(data.homes, 10, 0, 4, 12)
    vpaths = make_paths(val.homes, 10, 5, 4, 12)
    res = train_seed(cfg, 10, data, paths, Validator(val, vpaths, cfg.rule(), cfg.method), progress=False, max_steps=60)
    assert len(res.rewards) == 60 and res.best_metrics["nodes"] > 0
    res.net.load_state_dict(res.best_state)
    path = save_policy(tmp_path / "p.pt", res.net, variant=variant, config=cfg.to_dict(), labels=LABELS,
                       labelling=cfg.rule(), classifier="clf.pt", metrics=res.best_metrics)
    pol = load_policy(path)
    assert pol.policy_kind == "shared_backbone" and pol.variant == variant and pol.labels == LABELS
    assert pol.uses_prev_probs == ("prev_probs" in cfg.head_parts)
    assert pol.labelling == cfg.rule() and pol.config["targets"] == cfg.targets
    f = torch.from_numpy(data.features[:4])
    pp = torch.full((4, 5), 0.2)
    res.net.eval()
    torch.testing.assert_close(pol.head(f, f.flip(0), pp), res.net.head(f, f.flip(0), pp))
    q = head_q_fn(pol.head)(data.features[0], data.features[1], np.full(5, 0.2, np.float32))
    assert q.shape == (6,)
    if variant == "vsm":
        assert q[INHERIT] < -1e3  # VSM cannot inherit


def test_all_six_targets_learn_the_reward(tmp_path):
    """Regressing all six Q-values on the reward vector fits it: the greedy policy earns more
    reward on held-out paths than a random one (this test fails if training does nothing)."""
    from scenepolicy.training.paper.dqn import DQNConfig, make_paths, train_seed

    data = _data()
    paths = make_paths(data.homes, 150, 0, 4, 12)
    cfg = DQNConfig(epochs=2, targets="all", head_parts=("prev", "cur", "absdiff", "prev_probs"), hidden=64, lr=2e-3)
    res = train_seed(cfg, 15, data, paths, None, progress=False, max_steps=2500)
    r = res.rewards
    assert r[-500:].mean() > r[:200].mean() + 0.1  # greedy after learning beats the random phase


@pytest.mark.parametrize("targets", ["taken", "all"])
def test_discounted_variant_runs(targets):
    from scenepolicy.training.paper.dqn import DQNConfig, make_paths, train_seed

    data = _data(1)
    paths = make_paths(data.homes, 30, 0, 4, 12)
    cfg = DQNConfig(gamma=0.5, epochs=3, targets=targets, head_parts=("prev", "cur", "prev_probs"), hidden=16, reward="correct")
    res = train_seed(cfg, 20, data, paths, None, progress=False, max_steps=450)
    assert res.target_copies == [400] and np.isfinite(res.rewards).all()


def test_replay_waits_for_the_next_state():
    from scenepolicy.training.paper.dqn import ReplayMemory

    m = ReplayMemory(10, 5)
    for i in range(4):
        m.push(i, i, np.full(5, 0.2), 0, 0.0, np.zeros(6), -1, known=False)
        if i:
            m.set_next(i - 1, i, np.full(5, 0.2))
    assert set(m.sample(np.random.default_rng(0), 10).tolist()) == {0, 1, 2}
    m.set_terminal(3)
    assert set(m.sample(np.random.default_rng(0), 10).tolist()) == {0, 1, 2, 3}
    assert m.done[3] == 1.0 and m.done[0] == 0.0 and m.next_cur[0] == 1


def test_image_mode_two_input_policy(tmp_path):
    """Full fine-tuning on images (the paper's two-ResNet-18 network) on tiny JPEGs."""
    from PIL import Image

    from scenepolicy.preprocess import InputSpec
    from scenepolicy.training.paper.dqn import HomeSet, make_paths, train_seed, variant_config
    from scenepolicy.training.paper.policy_model import load_policy, save_policy

    home = synthetic_home("Home_950_1", rows=2, cols=4, rooms=(0, 0, 3, 3), root=tmp_path / "Home_950_1")
    (home.root / "jpg_rgb").mkdir(parents=True)
    rng = np.random.default_rng(0)
    for p in home.points:
        for name in p.views:
            Image.fromarray(rng.integers(0, 255, (40, 40, 3), dtype=np.uint8)).save(home.root / "jpg_rgb" / name)
    data = HomeSet([home], [synthetic_arrays(home)], LABELS)
    cfg = variant_config("paper", epochs=1, train_start=8, batch_size=4, random_steps=10)
    spec = InputSpec(height=32, width=32)
    res = train_seed(cfg, 5, data, make_paths([home], 6, 0, 4, 6), None, input_spec=spec, progress=False, max_steps=14)
    assert len(res.rewards) == 14
    path = save_policy(tmp_path / "paper.pt", res.net, variant="paper", config=cfg.to_dict(), labels=LABELS,
                       labelling=LabellingRule(), classifier=None)
    pol = load_policy(path)
    assert pol.policy_kind == "two_input"
    x = torch.randn(2, 3, 32, 32)
    res.net.eval()
    torch.testing.assert_close(pol(x, x.flip(0)), res.net(x, x.flip(0)))
    assert set(k.split(".")[1] for k in pol.state_dict() if k.startswith("extractor_cur.")) >= {"conv1", "bn1", "layer1", "layer4"}


def test_load_policy_errors(tmp_path):
    from scenepolicy.errors import UserError
    from scenepolicy.training.paper.policy_model import load_policy

    with pytest.raises(UserError, match="not found"):
        load_policy(tmp_path / "missing.pt")
    torch.save({"kind": "classifier"}, tmp_path / "c.pt")
    with pytest.raises(UserError, match="not a policy checkpoint"):
        load_policy(tmp_path / "c.pt")
    (tmp_path / "junk.pt").write_bytes(b"junk")
    with pytest.raises(UserError, match="cannot read policy checkpoint"):
        load_policy(tmp_path / "junk.pt")

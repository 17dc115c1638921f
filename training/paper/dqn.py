"""DQN training of the inherit-or-rotate policy: Algorithm 2 of the paper with Table I defaults.

Read top to bottom, with ``training.paper.paper_task`` (torch-free) for the typed config (``DQNConfig``,
Table I + the variants; its fields are the flags of ``scenepolicy train policy``), the per-home
training data and the outcome of all six actions at one node (Algorithm 1 through
``training.paper.reward``): the replay memory, the epsilon schedule,
the networks, checkpoint selection, and the training loop of one seed (``train_seed``: one loop
over the steps, the loss chosen once by ``targets``).

What the target network is for: with the default one-step episodes (every node is its own
episode, ``gamma = 0``) the regression target is the reward itself, ``y = r``, and the target
network is never read; it is still copied from the evaluation network every ``target_update``
steps (Table I) so that the schedule is the paper's. Only the discounted variant (``gamma > 0``,
next state = the next node of the path with the belief the action left) reads it:
``y = r + gamma * max_a' Q_target(s', a')`` (0 after the last node); with all-six targets each
action's own next state (its own belief) is used.

Two input modes: ``features`` (``--freeze-backbone``: the backbone is the classifier's frozen
one, features are cached per view, only the head trains: minutes) and ``images`` (full
fine-tuning of the backbone(s) on decoded images, as in the paper: hours on this CPU).
"""

from __future__ import annotations

import copy
import csv
import time
from dataclasses import dataclass, field
from itertools import islice
from pathlib import Path
from typing import Callable, Iterator, Sequence

import numpy as np
import torch
import torch.nn.functional as F

from scenepolicy.actions import INHERIT, N_ACTIONS
from scenepolicy.labelling import LabellingRule
from scenepolicy.data.homes import VIEWS_PER_POINT, ViewRef
from scenepolicy.training.paper.paper_task import (  # noqa: F401  (their home before; train_policy and the tests import them from here)
    ROT_HOPS, VARIANTS, DQNConfig, HomeSet, NodeOutcome, make_paths, node_outcome, variant_config)
from scenepolicy.training.paper.policy_model import HeadConfig, SiamesePolicy, TwoInputPolicy, head_q_fn
from scenepolicy.training.paper.walk import walk_batch

# --------------------------------------------------------------------------------------------
# 1. Config, 3. training data and 4. one node's outcome: training/paper/paper_task.py (torch-free, so the
#    Gymnasium env of the paper's task builds without torch).
# --------------------------------------------------------------------------------------------


# --------------------------------------------------------------------------------------------
# 2. Replay memory: a ring buffer of (prev row, cur row, prev_probs, a, r, reward vector,
#    rotated row, next state) -- rows index the per-view arrays, so images/features are looked
#    up when a batch is drawn.
# --------------------------------------------------------------------------------------------


class ReplayMemory:
    def __init__(self, size: int, n_labels: int):
        self.size = size
        self.prev = np.zeros(size, np.int64)
        self.cur = np.zeros(size, np.int64)
        self.prev_probs = np.zeros((size, n_labels), np.float32)
        self.action = np.zeros(size, np.int64)
        self.reward = np.zeros(size, np.float32)
        self.reward_vec = np.zeros((size, N_ACTIONS), np.float32)
        self.rotated = np.zeros(size, np.int64)  # i_rotated of the paper (-1 for inherit)
        self.next_cur = np.zeros(size, np.int64)
        self.next_prev_probs = np.zeros((size, n_labels), np.float32)
        self.beliefs = np.zeros((size, N_ACTIONS, n_labels), np.float32)  # the node's belief after each action
        self.done = np.ones(size, np.float32)
        self.known = np.zeros(size, bool)  # next state known (always, for one-step episodes)
        self.n = 0  # samples ever pushed

    def __len__(self) -> int:
        return min(self.n, self.size)

    def push(self, prev, cur, prev_probs, action, reward, reward_vec, rotated, next_cur=-1, next_prev_probs=None, done=True, beliefs=None, known=True):
        i = self.n % self.size
        self.known[i] = known
        if beliefs is not None:
            self.beliefs[i] = beliefs
        self.prev[i], self.cur[i], self.prev_probs[i] = prev, cur, prev_probs
        self.action[i], self.reward[i], self.reward_vec[i], self.rotated[i] = action, reward, reward_vec, rotated
        self.next_cur[i] = next_cur
        if next_prev_probs is not None:
            self.next_prev_probs[i] = next_prev_probs
        self.done[i] = float(done)
        self.n += 1

    def set_next(self, i_abs: int, next_cur: int, next_prev_probs: np.ndarray) -> None:
        """Fill in the next state of sample ``i_abs`` (for the discounted variant)."""
        if self.n - i_abs > self.size:
            return  # already overwritten
        i = i_abs % self.size
        self.next_cur[i], self.next_prev_probs[i], self.done[i], self.known[i] = next_cur, next_prev_probs, 0.0, True

    def set_terminal(self, i_abs: int) -> None:
        if self.n - i_abs <= self.size:
            self.known[i_abs % self.size] = True

    def sample(self, rng: np.random.Generator, batch: int) -> np.ndarray:
        """Uniform without replacement over stored samples whose next state is known (the newest
        sample of a discounted run waits for the next node)."""
        ok = np.nonzero(self.known[: len(self)])[0]
        return rng.choice(ok, size=min(batch, len(ok)), replace=False)


# --------------------------------------------------------------------------------------------
# 5. Epsilon schedule (Table I).
# --------------------------------------------------------------------------------------------


def is_random_step(step: int, cfg: DQNConfig, rng: np.random.Generator) -> bool:
    """Random for the first ``random_steps`` steps, then greedy with probability ``greedy_prob``."""
    if step < cfg.random_steps:
        return True
    return bool(rng.random() >= cfg.greedy_prob)


def should_train(step: int, cfg: DQNConfig) -> bool:
    return step >= cfg.train_start


def should_copy_target(step: int, cfg: DQNConfig) -> bool:
    return step > 0 and step % cfg.target_update == 0


def should_checkpoint(step: int, cfg: DQNConfig) -> bool:
    return step > 0 and step % cfg.checkpoint_every == 0


# --------------------------------------------------------------------------------------------
# 6. The networks and how a batch of rows becomes their input.
# --------------------------------------------------------------------------------------------


class FeatureInput:
    """Frozen backbone: rows -> cached features; the trained network is the head."""

    def __init__(self, data: HomeSet):
        self.data = data

    def __call__(self, rows: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(self.data.features[rows])


class ImageInput:
    """Fine-tuning: rows -> preprocessed images (decoded once, kept in memory)."""

    def __init__(self, data: HomeSet, spec):
        from scenepolicy.preprocess import read_array

        self.data, self.spec, self._read = data, spec, read_array
        self.cache: dict[int, np.ndarray] = {}

    def __call__(self, rows: np.ndarray) -> torch.Tensor:
        out = []
        for r in np.asarray(rows).reshape(-1):
            r = int(r)
            if r not in self.cache:
                self.cache[r] = self._read(self.data.image_path(r), self.spec)
            out.append(self.cache[r])
        return torch.from_numpy(np.stack(out))


def build_network(cfg: DQNConfig, feature_dim: int, n_labels: int, backbone: torch.nn.Module | None = None) -> torch.nn.Module:
    if cfg.model == "two_input":
        return TwoInputPolicy(n_labels, use_prev_probs="prev_probs" in cfg.head_parts)
    head_cfg = HeadConfig(
        feature_dim=feature_dim, n_labels=n_labels, parts=cfg.head_parts, hidden=cfg.hidden, proj=cfg.proj, dropout=cfg.dropout,
        n_outputs=INHERIT if cfg.method == "vsm" else N_ACTIONS,
    )
    return SiamesePolicy(head_cfg, None if cfg.freeze_backbone else copy.deepcopy(backbone))


def q_values(net: torch.nn.Module, cfg: DQNConfig, inp, prev_rows, cur_rows, prev_probs) -> torch.Tensor:
    pp = torch.as_tensor(prev_probs, dtype=torch.float32)
    if cfg.freeze_backbone:
        return net.head(inp(prev_rows), inp(cur_rows), pp)
    return net(inp(prev_rows), inp(cur_rows), pp)


# --------------------------------------------------------------------------------------------
# 7. Checkpoint selection on the validation homes.
# --------------------------------------------------------------------------------------------


def selection_key(m: dict, max_re: float | None) -> tuple:
    """Larger is better: acc first (rounded to 0.001), then lower re; with ``max_re``, checkpoints
    within the budget rank above all others."""
    within = 1 if (max_re is None or m["re"] <= max_re) else 0
    return (within, round(m["acc"], 3), -m["re"]) if within else (0, -m["re"], m["acc"])


class Validator:
    """Scores a head on fixed held-out paths of the validation homes (cached features)."""

    def __init__(self, data: HomeSet, paths: list[tuple[int, list[ViewRef]]], rule: LabellingRule, method: str):
        self.data, self.paths, self.rule, self.method = data, paths, rule, method

    @torch.no_grad()
    def __call__(self, head: torch.nn.Module) -> dict:
        was = head.training
        head.eval()
        try:
            fn = head_q_fn(head)
            if self.method == "vsm":
                return self._vsm(fn)
            return walk_batch(self.paths, self.data.homes, self.data.arrays, self.data.truths, fn, self.rule).metrics()
        finally:
            head.train(was)

    def _vsm(self, fn) -> dict:
        # proxy for selection: accuracy of the classifier on the selected view (the VSM reward)
        rows = np.array([self.data.row(h, ref) for h, p in self.paths for ref in p])
        f = self.data.features[rows]
        q = fn(f, f, np.full((len(rows), len(self.data.labels)), 1.0 / len(self.data.labels), np.float32))[:, :INHERIT]
        a = q.argmax(axis=1)
        sel = rows - (rows % VIEWS_PER_POINT) + (rows % VIEWS_PER_POINT + ROT_HOPS[a]) % VIEWS_PER_POINT
        acc = float((self.data.probs[sel].argmax(axis=1) == self.data.truth_row[rows]).mean())
        runs = 1.0 + float((a != 2).mean())
        return {"nodes": len(rows), "acc": acc, "re": runs / max(acc, 1e-9), "runs_per_node": runs, "inherit_rate": 0.0}


# --------------------------------------------------------------------------------------------
# 8. The training loop of one seed (Algorithm 2).
# --------------------------------------------------------------------------------------------


@dataclass
class PathNode:
    epoch: int
    home: int  # index into the HomeSet
    ref: ViewRef
    first: bool  # a path's first node
    last: bool  # a path's last node


@dataclass
class BestCheckpoint:
    key: tuple | None  # selection_key of its validation metrics (None: no validation)
    step: int
    metrics: dict
    state: dict


def state_copy(net: torch.nn.Module) -> dict:
    return {k: v.detach().clone() for k, v in net.state_dict().items()}


@dataclass
class SeedResult:
    seed: int
    best_state: dict
    best_step: int
    best_metrics: dict
    rewards: np.ndarray  # reward of the executed action, per step
    selection: list[dict]  # val metrics of every checkpoint
    seconds: float
    net: torch.nn.Module
    target_copies: list[int] = field(default_factory=list)  # steps at which the target network was copied


def path_nodes(cfg: DQNConfig, paths: list[tuple[int, list[ViewRef]]], rng: np.random.Generator) -> Iterator[PathNode]:
    """Algorithm 2's order: for each epoch, for each path (shuffled per epoch), for each node."""
    for epoch in range(cfg.epochs):
        for i in rng.permutation(len(paths)):
            home, path = paths[i]
            for t, ref in enumerate(path):
                yield PathNode(epoch, home, ref, first=t == 0, last=t == len(path) - 1)


def greedy_action(net: torch.nn.Module, cfg: DQNConfig, inp, prev_row: int, cur_row: int, probs: np.ndarray, n_act: int, first: bool) -> int:
    net.eval()  # act with running BatchNorm statistics / no dropout
    with torch.no_grad():
        q = q_values(net, cfg, inp, np.array([prev_row]), np.array([cur_row]), probs[None]).numpy()[0]
    net.train()
    q = q[:n_act].astype(np.float64)
    if first and n_act == N_ACTIONS:
        q[INHERIT] = -np.inf  # the walk never inherits at a path's first node
    return int(np.argmax(q))


def taken_action_loss(net, target, cfg: DQNConfig, inp, m: ReplayMemory, idx: np.ndarray, n_act: int) -> torch.Tensor:
    """``targets="taken"``: Q(s, a) of the executed action against ``y = r``, plus
    ``gamma * max_a' Q_target(s', a')`` when discounted (0 after a path's last node)."""
    q = q_values(net, cfg, inp, m.prev[idx], m.cur[idx], m.prev_probs[idx])
    y = torch.from_numpy(m.reward[idx])
    if cfg.gamma > 0:
        with torch.no_grad():
            nd = torch.from_numpy(1.0 - m.done[idx])
            nxt = np.where(m.done[idx] > 0, m.cur[idx], m.next_cur[idx])
            qn = q_values(target, cfg, inp, m.cur[idx], nxt, m.next_prev_probs[idx])[:, :n_act]
            y = y + cfg.gamma * nd * qn.max(dim=1).values
    qa = q.gather(1, torch.from_numpy(m.action[idx])[:, None])[:, 0]
    return F.mse_loss(qa, y)


def all_actions_loss(net, target, cfg: DQNConfig, inp, m: ReplayMemory, idx: np.ndarray, n_act: int) -> torch.Tensor:
    """``targets="all"``: every action's Q against its own reward, plus, when discounted,
    ``gamma * max Q_target`` of that action's own next state (this node, the next node, the
    belief that action left)."""
    q = q_values(net, cfg, inp, m.prev[idx], m.cur[idx], m.prev_probs[idx])
    y = torch.from_numpy(m.reward_vec[idx, :n_act])
    if cfg.gamma > 0:
        with torch.no_grad():
            B = len(idx)
            nd = torch.from_numpy(1.0 - m.done[idx])[:, None]
            nxt = np.where(m.done[idx] > 0, m.cur[idx], m.next_cur[idx])
            bel = m.beliefs[idx, :n_act].reshape(B * n_act, -1)
            qn = q_values(target, cfg, inp, np.repeat(m.cur[idx], n_act), np.repeat(nxt, n_act), bel)
            y = y + cfg.gamma * nd * qn[:, :n_act].max(dim=1).values.reshape(B, n_act)
    return F.mse_loss(q[:, :n_act], y)


LOSSES = {"taken": taken_action_loss, "all": all_actions_loss}


class StepLog:
    """``rewards.csv``: one row per step (no file when ``path`` is None)."""

    HEADER = ["step", "epoch", "home", "point", "view", "action", "random", "reward", "loss"]

    def __init__(self, path: Path | None):
        self.fh = self.writer = None
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            self.fh = open(path, "w", newline="")
            self.writer = csv.writer(self.fh)
            self.writer.writerow(self.HEADER)

    def write(self, step: int, node: PathNode, action: int, random: bool, reward: float, loss: float) -> None:
        if self.writer is not None:
            self.writer.writerow([step, node.epoch, node.home, node.ref[0], node.ref[1], action, int(random), reward, f"{loss:.5f}"])

    def __enter__(self) -> "StepLog":
        return self

    def __exit__(self, *exc) -> None:
        if self.fh is not None:
            self.fh.close()


def train_seed(
    cfg: DQNConfig,
    seed: int,
    train: HomeSet,
    train_paths: list[tuple[int, list[ViewRef]]],
    validator: Validator | None,
    backbone: torch.nn.Module | None = None,
    input_spec=None,
    csv_path: Path | None = None,
    progress: bool = True,
    max_steps: int | None = None,
    on_checkpoint: Callable[[int, torch.nn.Module, dict | None], None] | None = None,
) -> SeedResult:
    """Algorithm 2 for one seed: one step per node of the shuffled training paths (``epochs``
    passes, at most ``max_steps`` steps). ``on_checkpoint(step, net, val_metrics)`` is called
    every ``checkpoint_every`` steps."""
    from scenepolicy.progress import progress_bar

    t0 = time.time()
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    rule = cfg.rule()
    n_labels = len(train.labels)
    n_act = INHERIT if cfg.method == "vsm" else N_ACTIONS
    uniform = np.full(n_labels, 1.0 / n_labels)

    # evaluation network (trained) and target network (read only when gamma > 0, see top)
    net = build_network(cfg, train.features.shape[1], n_labels, backbone)
    if isinstance(net, SiamesePolicy):
        fin = np.isfinite(train.features).all(axis=1)
        f64 = train.features[fin].astype(np.float64)
        net.head.set_feature_stats(torch.from_numpy(f64.mean(0)), torch.from_numpy(f64.std(0)))
    target = copy.deepcopy(net)
    opt = torch.optim.Adam([p for p in net.parameters() if p.requires_grad], lr=cfg.lr, weight_decay=cfg.weight_decay, foreach=True)
    inp = FeatureInput(train) if cfg.freeze_backbone else ImageInput(train, input_spec)
    memory = ReplayMemory(cfg.replay_size, n_labels)
    loss_fn = LOSSES[cfg.targets]

    total = cfg.epochs * sum(len(p) for _, p in train_paths)
    if max_steps is not None:
        total = min(total, max_steps)
    rewards = np.zeros(total, np.float32)
    selection: list[dict] = []
    target_copies: list[int] = []
    best: BestCheckpoint | None = None
    bar = progress_bar(total=total, desc=f"{cfg.variant} seed {seed}", unit="steps", enabled=progress, mininterval=2.0)
    with StepLog(csv_path) as log, bar:
        for step, node in enumerate(islice(path_nodes(cfg, train_paths, rng), total)):
            # the state: previous image, current image, the belief the previous node left
            # (a path's first node: the current image twice, a uniform belief)
            cur = train.row(node.home, node.ref)
            if node.first:
                prev_row, prev_belief = cur, None
            probs = uniform if node.first else prev_belief
            out = node_outcome(train, cfg, rule, node.home, node.ref, prev_belief)
            if cfg.gamma > 0 and not node.first:
                memory.set_next(last_sample, cur, probs)  # the previous node's next state is this one

            # act: epsilon-greedy (Table I), then store the transition with every action's outcome
            explore = is_random_step(step, cfg, rng)
            a = int(rng.integers(n_act)) if explore else greedy_action(net, cfg, inp, prev_row, cur, probs, n_act, node.first)
            r = float(out.reward_vec[a])
            memory.push(prev_row, cur, probs, a, r, out.reward_vec, out.rotated_rows[a] if a < INHERIT else -1,
                        beliefs=out.beliefs, known=cfg.gamma == 0)
            last_sample = memory.n - 1
            rewards[step] = r

            # learn from a replay batch
            loss_value = float("nan")
            if should_train(step, cfg):
                loss = loss_fn(net, target, cfg, inp, memory, memory.sample(rng, cfg.batch_size), n_act)
                opt.zero_grad()
                loss.backward()
                opt.step()
                loss_value = float(loss.item())
            steps_done = step + 1
            if should_copy_target(steps_done, cfg):
                target.load_state_dict(net.state_dict())
                target_copies.append(steps_done)
            log.write(steps_done, node, a, explore, r, loss_value)

            # the action's belief is what the next node sees
            prev_row, prev_belief = cur, out.beliefs[a]
            if cfg.gamma > 0 and node.last:
                memory.set_terminal(last_sample)

            # score a checkpoint on the validation homes (frozen backbone: the head is the policy)
            if should_checkpoint(steps_done, cfg):
                metrics = None
                if validator is not None and cfg.freeze_backbone:
                    metrics = {**validator(net.head), "step": steps_done}
                    selection.append(metrics)
                    key = selection_key(metrics, cfg.select_max_re)
                    if best is None or key > best.key:
                        best = BestCheckpoint(key, steps_done, metrics, state_copy(net))
                if on_checkpoint is not None:
                    on_checkpoint(steps_done, net, metrics)
            bar.update(1)
    if best is None:  # no validation: keep the last network
        best = BestCheckpoint(None, total, {}, state_copy(net))
    return SeedResult(seed, best.state, best.step, best.metrics, rewards, selection, time.time() - t0, net, target_copies)


def reward_curve(rewards_per_seed: Sequence[np.ndarray], window: int = 100) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean reward per ``window`` steps: (window end steps, mean over seeds, std over seeds)."""
    n = min(len(r) for r in rewards_per_seed) // window
    if n == 0:
        raise ValueError(f"fewer than {window} steps: no reward curve")
    m = np.stack([np.asarray(r[: n * window]).reshape(n, window).mean(1) for r in rewards_per_seed])
    return (np.arange(1, n + 1) * window, m.mean(0), m.std(0))


def plot_reward_curve(rewards_per_seed: Sequence[np.ndarray], path: Path, title: str, window: int = 100) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x, mu, sd = reward_curve(rewards_per_seed, window)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(x, mu, color="C0", label=f"mean over {len(rewards_per_seed)} seeds")
    ax.fill_between(x, mu - sd, mu + sd, color="C0", alpha=0.25, label="+-1 std")
    ax.set_xlabel("training step")
    ax.set_ylabel(f"mean reward per {window} steps")
    ax.set_title(title)
    ax.legend(loc="lower right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path

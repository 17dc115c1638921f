"""The paper's task without torch: the typed config of its DQN (``DQNConfig``, Table I + the variants;
its fields are the flags of ``scenepolicy train policy``), the per-home training data (``HomeSet``,
``make_paths``) and the outcome of all six actions at one node (``node_outcome``: Algorithm 1
through ``training.paper.reward``). ``training.paper.dqn`` trains on them; the Gymnasium env of the paper's
task (``training.paper.gym_env``) steps with them, and builds without importing torch."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Literal, Sequence

import numpy as np

from scenepolicy.actions import INHERIT, view_hops
from scenepolicy.labelling import LabellingRule
from scenepolicy.data.homes import VIEWS_PER_POINT, Home, ViewRef
from scenepolicy.training.config_flags import option
from scenepolicy.training.paper.reward import reward_vectors
from scenepolicy.training.paper.walk import beliefs_next, truth_indices

# --------------------------------------------------------------------------------------------
# 1. Config: Table I of the paper, then what the variants change.
# --------------------------------------------------------------------------------------------


# Named variants the pipelines train: the paper (two ResNet-18 inputs, fine-tuned), its reference row on the
# frozen shared backbone, and the VSM baseline. The shipped policy is the gated one (training/gated/train_gated.py).
VARIANTS: dict[str, dict] = {
    # the paper: two ResNet-18 extractors fine-tuned on images, linear head, Algorithm 1
    "paper": dict(model="two_input", freeze_backbone=False),
    # the paper's state, reward and schedule on the frozen shared backbone (reference row): the defaults
    "faithful": dict(),
    # the view-selection baseline: 5 rotations, reward 2 if the new view is right
    "vsm": dict(method="vsm", head_parts=("cur",), hidden=128, proj=128, labelling="bayes", stay_prob=None),
}


@dataclass
class DQNConfig:
    """Every field is a flag of ``scenepolicy train policy`` (training/config_flags.py); a
    ``--variant`` sets some of them first (``VARIANTS``)."""

    # Table I
    random_steps: int = option(200, "random actions for the first N steps (Table I)")
    greedy_prob: float = option(0.9, "after them, the greedy action with this probability, else a random one (Table I)")
    replay_size: int = option(200, "replay memory size (Table I)")
    train_start: int = option(100, "gradient steps from this step on (Table I)")
    batch_size: int = option(16, "replay batch size (Table I)")
    lr: float = option(2.5e-4, "Adam learning rate (Table I)")
    target_update: int = option(400, "copy the evaluation network into the target network every N steps (Table I)")
    gamma: float = option(0.0, "discount to the next node (0: one-step episodes, target = reward)")
    checkpoint_every: int = option(25, "score a checkpoint on the validation homes every N steps")
    seeds: tuple[int, ...] = option((5, 10, 15, 20, 25), "training seeds, comma-separated: one policy each")
    # data: generated paths on the training homes (Algorithm 2: for each epoch, path, node)
    epochs: int = option(2, "passes over the training paths")
    paths_per_home: int = option(200, "training paths per training home")
    min_nodes: int = option(4, "nodes of the shortest path")
    max_nodes: int = option(12, "nodes of the longest path")
    path_seed: int = option(1000, "seed of the training paths (plus the home's index)")
    val_paths_per_home: int = option(100, "validation paths per validation home")
    val_path_seed: int = option(2000, "seed of the validation paths")
    # the variant
    variant: str = option("faithful", "named configuration: sets the fields it lists before the flags given", choices=tuple(VARIANTS))
    method: Literal["policy", "vsm"] = option("policy", "policy: 6 actions (Algorithm 1); vsm: 5 rotations, reward 2 if the new view is right")
    model: Literal["siamese", "two_input"] = option("siamese", "siamese: one shared backbone; two_input: two ResNet-18 (the paper)")
    freeze_backbone: bool = option(True, "train only the head on cached features; off: fine-tune the backbone on images (hours on a CPU)")
    head_parts: tuple[str, ...] = option(("prev", "cur"), "policy head inputs, comma-separated from prev,cur,absdiff,prod,prev_probs")
    hidden: int = option(0, "hidden units of the policy head (0: one linear layer, the paper's head)")
    proj: int = option(0, "> 0: a shared projection of each image's features to this size before combining them")
    dropout: float = option(0.0, "dropout in the policy head")
    weight_decay: float = option(0.0, "Adam weight decay")
    labelling: Literal["overwrite", "bayes"] = option("overwrite", "node label rule (scenepolicy.labelling)")
    stay_prob: float | None = option(0.9, "Bayes transition stay probability; none: tuned on the training homes (SRM-Bayes accuracy)")
    targets: Literal["taken", "all"] = option("taken", "taken: regress Q(s, a) of the executed action; all: all six Q on the reward vector")
    run_cost: float = option(0.0, "subtracted from the reward of every classifier run (0: the paper)")
    reward: Literal["algorithm1", "correct"] = option("algorithm1", "algorithm1: the paper's; correct: 1 if the node's label is right, else 0")
    select_max_re: float | None = option(None, "checkpoint selection: the best validation accuracy among checkpoints with re <= this")

    def __post_init__(self) -> None:
        self.seeds = tuple(int(s) for s in self.seeds)
        self.head_parts = tuple(self.head_parts)
        if self.method not in ("policy", "vsm"):
            raise ValueError(f"method must be 'policy' or 'vsm', got {self.method!r}")
        if self.targets not in ("taken", "all"):
            raise ValueError(f"targets must be 'taken' or 'all', got {self.targets!r}")
        if self.reward not in ("algorithm1", "correct"):
            raise ValueError(f"reward must be 'algorithm1' or 'correct', got {self.reward!r}")
        if self.model not in ("siamese", "two_input"):
            raise ValueError(f"model must be 'siamese' or 'two_input', got {self.model!r}")
        if self.model == "two_input" and self.freeze_backbone:
            raise ValueError("the two-input ResNet-18 policy trains its own backbones: use freeze_backbone=False")
        if self.train_start > self.replay_size:
            raise ValueError("train_start must not exceed replay_size")
        LabellingRule(self.labelling, 0.9 if self.stay_prob is None else self.stay_prob)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["seeds"] = list(self.seeds)
        d["head_parts"] = list(self.head_parts)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "DQNConfig":
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})

    def rule(self) -> LabellingRule:
        return LabellingRule(self.labelling, 0.9 if self.stay_prob is None else float(self.stay_prob))


def variant_config(name: str, **overrides) -> DQNConfig:
    """The config of a named variant, then ``overrides`` (field values)."""
    if name not in VARIANTS:
        raise ValueError(f"unknown variant {name!r}: choose from {', '.join(VARIANTS)}")
    return DQNConfig(**{**VARIANTS[name], "variant": name, **overrides})


# --------------------------------------------------------------------------------------------
# 3. Training data: per-view arrays of all homes concatenated (global rows), truth per row.
# --------------------------------------------------------------------------------------------


@dataclass
class HomeSet:
    homes: list[Home]
    arrays: list  # HomeArrays (features, probs)
    labels: tuple[str, ...]
    offsets: np.ndarray = field(init=False)
    features: np.ndarray = field(init=False)
    probs: np.ndarray = field(init=False)
    truth_row: np.ndarray = field(init=False)  # ground truth of the row's scan point
    truths: list[np.ndarray] = field(init=False)

    def __post_init__(self) -> None:
        if not self.homes:
            raise ValueError("no homes")
        self.truths = [truth_indices(h, self.labels) for h in self.homes]
        self.offsets = np.cumsum([0] + [a.features.shape[0] for a in self.arrays])
        self.features = np.concatenate([np.asarray(a.features, np.float32) for a in self.arrays])
        self.probs = np.concatenate([np.asarray(a.probs, np.float32) for a in self.arrays])
        self.truth_row = np.concatenate([np.repeat(t, VIEWS_PER_POINT) for t in self.truths])
        for h, a in zip(self.homes, self.arrays):
            if a.probs.shape[1] != len(self.labels):
                raise ValueError(f"{h.name}: probs have {a.probs.shape[1]} columns, labels {len(self.labels)}")

    def row(self, h: int, ref: ViewRef) -> int:
        return int(self.offsets[h] + ref[0] * VIEWS_PER_POINT + ref[1])

    def image_path(self, row: int) -> Path:
        h = int(np.searchsorted(self.offsets, row, side="right") - 1)
        local = row - self.offsets[h]
        return self.homes[h].image_path((int(local // VIEWS_PER_POINT), int(local % VIEWS_PER_POINT)))


def make_paths(homes: Sequence[Home], per_home: int, seed: int, min_nodes: int, max_nodes: int) -> list[tuple[int, list[ViewRef]]]:
    from scenepolicy.data.paths import generate_paths

    out = []
    for h, home in enumerate(homes):
        for p in generate_paths(home, per_home, seed + h, min_nodes=min_nodes, max_nodes=max_nodes):
            out.append((h, [(int(a), int(b)) for a, b in p]))
    return out


# --------------------------------------------------------------------------------------------
# 4. One node: the outcome of every action (Algorithm 1) given the previous belief.
# --------------------------------------------------------------------------------------------

ROT_HOPS = np.array([view_hops(a) for a in range(INHERIT)])


@dataclass
class NodeOutcome:
    rotated_rows: np.ndarray  # (5,) row of each rotation's view
    beliefs: np.ndarray  # (6, C) the node's belief after each action
    reward_vec: np.ndarray  # (6,)


def node_outcome(data: HomeSet, cfg: DQNConfig, rule: LabellingRule, h: int, ref: ViewRef, prev_belief: np.ndarray | None) -> NodeOutcome:
    base = data.offsets[h] + ref[0] * VIEWS_PER_POINT
    rot_rows = base + (ref[1] + ROT_HOPS) % VIEWS_PER_POINT
    cur = base + ref[1]
    truth = data.truth_row[cur]
    rot_probs = data.probs[rot_rows]
    if cfg.method == "vsm":
        # VSM reward: 2 if the classifier is right on the new view, else 0 (inherit impossible)
        right = rot_probs.argmax(axis=1) == truth
        rv = np.concatenate([np.where(right, 2.0, 0.0), [0.0]]).astype(np.float32)
        bel = np.concatenate([rot_probs, rot_probs[:1]]).astype(np.float64)
        return NodeOutcome(rot_rows, bel, rv)
    if prev_belief is None:
        # Algorithm 2: at the first node the previous label/score are f_s on the current image
        ref_belief = data.probs[cur].astype(np.float64)
        b_rot = beliefs_next(rule, None, rot_probs)
        b_inh = beliefs_next(rule, None, data.probs[cur][None])[0]
    else:
        ref_belief = prev_belief
        b_rot = beliefs_next(rule, np.repeat(prev_belief[None], INHERIT, 0), rot_probs)
        b_inh = beliefs_next(rule, prev_belief[None], None)[0]
    beliefs = np.concatenate([b_rot, b_inh[None]])
    if cfg.reward == "correct":
        rv = (beliefs.argmax(axis=1) == truth).astype(np.float32)
        rv[:INHERIT] -= cfg.run_cost
        return NodeOutcome(rot_rows, beliefs, rv)
    prev_label, prev_score = int(ref_belief.argmax()), float(ref_belief.max())
    # the inherited node keeps the previous label/score (with the Bayes rule, the transitioned belief's)
    rv = reward_vectors(
        np.array([prev_label]), np.array([prev_score]), np.array([truth]), b_rot.argmax(axis=1)[None], cfg.run_cost
    )[0]
    return NodeOutcome(rot_rows, beliefs, rv)

"""The walk along one path, exactly as docs/ARCHITECTURE.md "The walk" says, plus its metrics.

At node t the memory holds the previous node's *initial-view* features and its belief:

1. first node: ``f_prev = f_cur``, ``prev_belief = None``, policy input ``prev_probs`` uniform;
   inherit is masked (``labelling.masked_argmax(q, first_node=True)``);
2. greedy action; inherit -> ``belief = next_belief(rule, prev_belief, None)``; a rotation
   classifies the rotated view -> ``belief = next_belief(rule, prev_belief, probs)``;
3. memory for the next node = this node's initial-view features and this belief.

``policy_fn(f_prev, f_cur, prev_probs) -> q`` (1-D arrays in, 6 Q-values out), so the same walk
runs torch checkpoints and ONNX graphs. The walk reads per-view arrays (``features``, ``probs``,
rows ``Home.flat_index``), never images. ``walk_batch`` is a vectorised twin used for checkpoint
selection (many paths in lockstep); a test pins that it gives the same records.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from scenepolicy.actions import ACTIONS, INHERIT, N_ACTIONS, view_hops
from scenepolicy.labelling import LabellingRule, label_and_score, masked_argmax, next_belief, uniform
from scenepolicy.data.homes import Home, ViewRef
from scenepolicy.training.baselines import truth_indices

PolicyFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


@dataclass
class NodeRecord:
    point: int
    view: int  # initial (arrival) view index
    action: int
    classified_views: tuple[ViewRef, ...]
    label: int
    score: float
    belief: np.ndarray = field(repr=False)
    truth: int
    correct: bool
    inherited: bool
    n_classifier_runs: int
    q: np.ndarray | None = field(default=None, repr=False)

    @property
    def action_name(self) -> str:
        return ACTIONS[self.action]


def _labels_for(home: Home, arrays, labels: Sequence[str] | None) -> Sequence[str]:
    if labels is not None:
        return labels
    return getattr(arrays, "labels", None) or home.labels


def rotated_ref(ref: ViewRef, action: int) -> ViewRef:
    return Home.rotated(ref, view_hops(action))


def walk_path(
    home: Home,
    path: Sequence[ViewRef],
    arrays,
    policy_fn: PolicyFn,
    rule: LabellingRule,
    labels: Sequence[str] | None = None,
    keep_q: bool = False,
) -> list[NodeRecord]:
    """Walk one path with a 6-action policy; one NodeRecord per node."""
    truth = truth_indices(home, _labels_for(home, arrays, labels))
    feats, probs = arrays.features, arrays.probs
    n_labels = probs.shape[1]
    records: list[NodeRecord] = []
    f_prev = None
    prev_belief = None
    for t, ref in enumerate(path):
        ref = (int(ref[0]), int(ref[1]))
        f_cur = feats[home.flat_index(ref)]
        first = t == 0
        if first:
            f_prev = f_cur
        prev_probs = uniform(n_labels) if prev_belief is None else prev_belief
        q = np.asarray(policy_fn(f_prev, f_cur, prev_probs.astype(np.float32)), dtype=np.float64).reshape(-1)
        if q.shape[0] != N_ACTIONS:
            raise ValueError(f"policy returned {q.shape[0]} Q-values, expected {N_ACTIONS}")
        action = masked_argmax(q, first_node=first)
        if action == INHERIT:
            belief = next_belief(rule, prev_belief, None)
            views: tuple[ViewRef, ...] = ()
        else:
            v = rotated_ref(ref, action)
            belief = next_belief(rule, prev_belief, probs[home.flat_index(v)])
            views = (v,)
        label, score = label_and_score(belief)
        tr = int(truth[ref[0]])
        records.append(
            NodeRecord(
                point=ref[0], view=ref[1], action=action, classified_views=views, label=label, score=score,
                belief=belief, truth=tr, correct=label == tr, inherited=action == INHERIT,
                n_classifier_runs=len(views), q=q if keep_q else None,
            )
        )
        f_prev, prev_belief = f_cur, belief
    return records


VSM_ACTIONS = (0, 1, 2, 3, 4)  # the 6-action indices of {-60, -30, 0, +30, +60}


def walk_vsm(
    home: Home,
    path: Sequence[ViewRef],
    arrays,
    policy_fn: PolicyFn,
    rule: LabellingRule,
    labels: Sequence[str] | None = None,
) -> list[NodeRecord]:
    """The VSM baseline: classify the initial view, pick a rotation (never inherit), classify the
    new view, fuse both into the belief with ``rule`` (the Bayes filter). ``rotate_0``
    re-classifies the initial view, which adds no information, so it is counted as one run."""
    truth = truth_indices(home, _labels_for(home, arrays, labels))
    feats, probs = arrays.features, arrays.probs
    n_labels = probs.shape[1]
    records = []
    f_prev, prev_belief = None, None
    for t, ref in enumerate(path):
        ref = (int(ref[0]), int(ref[1]))
        f_cur = feats[home.flat_index(ref)]
        if t == 0:
            f_prev = f_cur
        prev_probs = uniform(n_labels) if prev_belief is None else prev_belief
        q = np.asarray(policy_fn(f_prev, f_cur, prev_probs.astype(np.float32)), dtype=np.float64).reshape(-1)
        action = masked_argmax(q, first_node=True)  # inherit never allowed
        belief = next_belief(rule, prev_belief, probs[home.flat_index(ref)])
        views = [ref]
        if action != 2:
            v = rotated_ref(ref, action)
            views.append(v)
            belief = next_belief(LabellingRule("bayes", 1.0), belief, probs[home.flat_index(v)])
        label, score = label_and_score(belief)
        tr = int(truth[ref[0]])
        records.append(NodeRecord(ref[0], ref[1], action, tuple(views), label, score, belief, tr, label == tr, False, len(views)))
        f_prev, prev_belief = f_cur, belief
    return records


def metrics(records: Sequence[NodeRecord] | Sequence[Sequence[NodeRecord]]) -> dict:
    """acc, re (classifier runs / correct nodes), runs per node, inherit rate and precision."""
    flat = [r for item in records for r in (item if isinstance(item, (list, tuple)) else [item])]
    n = len(flat)
    if n == 0:
        raise ValueError("no nodes to score")
    correct = sum(r.correct for r in flat)
    runs = sum(r.n_classifier_runs for r in flat)
    inh = [r for r in flat if r.inherited]
    return {
        "nodes": n,
        "acc": correct / n,
        "re": runs / correct if correct else float("inf"),
        "runs_per_node": runs / n,
        "inherit_rate": len(inh) / n,
        "inherit_precision": (sum(r.correct for r in inh) / len(inh)) if inh else float("nan"),
        "rotations_per_node": sum(r.action not in (INHERIT, 2) for r in flat) / n,
    }


# --- vectorised walk (checkpoint selection, tuning) -------------------------------------------

def beliefs_next(rule: LabellingRule, prev: np.ndarray | None, probs: np.ndarray | None) -> np.ndarray:
    """``labelling.next_belief`` on a batch of rows (same arithmetic)."""
    if rule.kind == "overwrite":
        return np.asarray(probs if probs is not None else prev, dtype=np.float64)
    if prev is None:
        n = probs.shape[1]
        prior = np.full_like(probs, 1.0 / n, dtype=np.float64)
    else:
        prev = np.asarray(prev, np.float64)
        n = prev.shape[1]
        prior = rule.stay_prob * prev + (1.0 - rule.stay_prob) / n
        prior = prior / prior.sum(axis=1, keepdims=True)
    if probs is None:
        return prior
    post = prior * np.clip(np.asarray(probs, np.float64), 1e-9, None)
    return post / post.sum(axis=1, keepdims=True)


@dataclass
class BatchWalk:
    """Per-node outcome arrays of a lockstep walk, concatenated over paths (path-major order)."""
    path_id: np.ndarray
    action: np.ndarray
    label: np.ndarray
    truth: np.ndarray
    runs: np.ndarray

    def metrics(self) -> dict:
        n = len(self.action)
        correct = int((self.label == self.truth).sum())
        runs = int(self.runs.sum())
        inh = self.action == INHERIT
        return {
            "nodes": n,
            "acc": correct / n,
            "re": runs / correct if correct else float("inf"),
            "runs_per_node": runs / n,
            "inherit_rate": float(inh.mean()),
            "inherit_precision": float((self.label[inh] == self.truth[inh]).mean()) if inh.any() else float("nan"),
        }


def walk_batch(
    items: Sequence[tuple[int, Sequence[ViewRef]]],
    homes: Sequence[Home],
    arrays: Sequence,
    truths: Sequence[np.ndarray],
    batch_policy_fn: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray],
    rule: LabellingRule,
) -> BatchWalk:
    """Walk many paths at once: ``items`` = (home index, path); ``batch_policy_fn`` maps
    (N, D), (N, D), (N, C) arrays to (N, 6) Q-values. Same semantics as ``walk_path``."""
    P = len(items)
    lengths = np.array([len(p) for _, p in items])
    T = int(lengths.max())
    n_labels = arrays[0].probs.shape[1]
    # global row tables: concatenate per-home arrays once
    offsets = np.cumsum([0] + [a.features.shape[0] for a in arrays])
    feats = np.concatenate([a.features for a in arrays]) if len(arrays) > 1 else arrays[0].features
    probs = np.concatenate([a.probs for a in arrays]) if len(arrays) > 1 else arrays[0].probs
    pts = np.full((P, T), -1, np.int64)
    vws = np.zeros((P, T), np.int64)
    hid = np.array([h for h, _ in items], np.int64)
    for i, (_, path) in enumerate(items):
        for t, (p, k) in enumerate(path):
            pts[i, t], vws[i, t] = p, k
    truth_of = [np.asarray(t) for t in truths]
    out_a = np.zeros((P, T), np.int64)
    out_l = np.zeros((P, T), np.int64)
    out_t = np.zeros((P, T), np.int64)
    out_r = np.zeros((P, T), np.int64)
    prev_rows = None
    prev_bel = np.zeros((P, n_labels))
    hops = np.array([view_hops(a) for a in range(INHERIT)] + [0])
    for t in range(T):
        act = np.nonzero(lengths > t)[0]
        rows = offsets[hid[act]] + pts[act, t] * 12 + vws[act, t]
        f_cur = feats[rows]
        f_prev = f_cur if t == 0 else feats[prev_rows[act]]
        pp = np.full((len(act), n_labels), 1.0 / n_labels) if t == 0 else prev_bel[act]
        q = np.asarray(batch_policy_fn(f_prev, f_cur, pp.astype(np.float32)), np.float64).copy()
        if t == 0:
            q[:, INHERIT] = -np.inf
        a = q.argmax(axis=1)
        rot_rows = offsets[hid[act]] + pts[act, t] * 12 + (vws[act, t] + hops[a]) % 12
        is_inh = a == INHERIT
        if t == 0:
            bel = beliefs_next(rule, None, probs[rot_rows])
        else:
            bel_c = beliefs_next(rule, prev_bel[act], probs[rot_rows])
            bel_i = beliefs_next(rule, prev_bel[act], None)
            bel = np.where(is_inh[:, None], bel_i, bel_c)
        out_a[act, t] = a
        out_l[act, t] = bel.argmax(axis=1)
        out_t[act, t] = [truth_of[hid[i]][pts[i, t]] for i in act]
        out_r[act, t] = (~is_inh).astype(np.int64)
        nb = np.zeros((P, n_labels))
        nb[act] = bel
        prev_bel = nb
        pr = np.zeros(P, np.int64)
        pr[act] = rows
        prev_rows = pr
    mask = np.arange(T)[None, :] < lengths[:, None]
    return BatchWalk(
        path_id=np.repeat(np.arange(P), lengths), action=out_a[mask], label=out_l[mask], truth=out_t[mask], runs=out_r[mask]
    )

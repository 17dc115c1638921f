"""How a node's label and score follow from the previous node and the classifier.

Shared verbatim by the evaluation harness and the service, so that both give the same labels
for the same models. Two rules:

- ``overwrite`` (the paper): a classified node takes the classifier's argmax and max softmax;
  an inherited node copies the previous label and score.
- ``bayes``: a belief over labels is carried from node to node through a transition model
  that keeps the room with probability ``stay_prob``; a classified view multiplies it by the
  classifier's probabilities. Inheriting keeps the (transitioned) belief. Label = argmax,
  score = max of the belief.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scenepolicy.actions import INHERIT


@dataclass(frozen=True)
class LabellingRule:
    kind: str = "overwrite"  # "overwrite" | "bayes"
    stay_prob: float = 0.9

    def __post_init__(self) -> None:
        if self.kind not in ("overwrite", "bayes"):
            raise ValueError(f"unknown labelling kind {self.kind!r}: use 'overwrite' or 'bayes'")
        if not 0.0 <= self.stay_prob <= 1.0:
            raise ValueError(f"stay_prob must be in [0, 1], got {self.stay_prob}")

    @classmethod
    def from_dict(cls, d: dict | None) -> "LabellingRule":
        d = d or {}
        return cls(kind=d.get("kind", "overwrite"), stay_prob=float(d.get("stay_prob", 0.9)))

    def to_dict(self) -> dict:
        return {"kind": self.kind, "stay_prob": self.stay_prob}


def uniform(n_labels: int) -> np.ndarray:
    return np.full(n_labels, 1.0 / n_labels, dtype=np.float64)


def transition(belief: np.ndarray, stay_prob: float) -> np.ndarray:
    """Prior for the next node: stay in the same room with ``stay_prob``, else any label."""
    n = belief.shape[-1]
    prior = stay_prob * belief + (1.0 - stay_prob) / n
    return prior / prior.sum(axis=-1, keepdims=True)


def fuse(belief: np.ndarray, probs: np.ndarray) -> np.ndarray:
    """Bayes update of a belief (or a batch, last axis) by a classified view's probabilities."""
    post = np.asarray(belief, dtype=np.float64) * np.clip(np.asarray(probs, dtype=np.float64), 1e-9, None)
    return post / post.sum(axis=-1, keepdims=True)


def next_belief(rule: LabellingRule, prev_belief: np.ndarray | None, probs: np.ndarray | None) -> np.ndarray:
    """The node's label distribution.

    ``prev_belief`` is the previous node's distribution (None at the first node of a path);
    ``probs`` the classifier's softmax on the view it ran on, or None when the node inherited.
    """
    if probs is None and prev_belief is None:
        raise ValueError("the first node of a path must be classified")
    if rule.kind == "overwrite":
        if probs is not None:
            return np.asarray(probs, dtype=np.float64)
        return np.asarray(prev_belief, dtype=np.float64)
    prior = uniform(len(probs)) if prev_belief is None else transition(np.asarray(prev_belief, np.float64), rule.stay_prob)
    if probs is None:
        return prior
    return fuse(prior, probs)


def label_and_score(belief: np.ndarray) -> tuple[int, float]:
    k = int(np.argmax(belief))
    return k, float(belief[k])


def masked_argmax(q: np.ndarray, first_node: bool) -> int:
    """Greedy action; the first node of a path has no previous label, so it cannot inherit."""
    q = np.asarray(q, dtype=np.float64).copy()
    if first_node:
        q[INHERIT] = -np.inf
    return int(np.argmax(q))

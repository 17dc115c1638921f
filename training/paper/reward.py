"""Algorithm 1 of the paper: the reward of one action at one node.

Inputs: the previous node's label ``prev_label`` and score ``prev_score`` (what the node would
keep by inheriting), the node's ground truth ``truth``, the action, and for a rotation the label
the node gets from the classifier f_s on the rotated view (``rotated_label``).

Branch table (``A`` = the previous label is right *and* confident, ``prev_score >= 0.5``):

| case | action   | outcome                  | reward |
|------|----------|--------------------------|--------|
| A    | inherit  |                          | 2      |
| A    | rotation | rotated view right       | 1      |
| A    | rotation | rotated view wrong       | 0      |
| not A| inherit  | prev_label == truth      | 1      |
| not A| inherit  | prev_label != truth      | 0      |
| not A| rotation | rotated view right       | 2      |
| not A| rotation | rotated view wrong       | 0      |

(``not A`` covers both "previous label wrong" and "previous label right with score < 0.5"; the
eighth branch of the paper's listing is the split of ``not A`` into those two, which only
matters for ``inherit``.) An optional ``run_cost`` is subtracted from every rotation (each
rotation runs the classifier once); 0 gives the paper's reward.

After a rotation the node takes the classifier's label/score on the rotated view (overwrite
rule; with the Bayes rule, the fused belief's); after ``inherit`` it keeps ``prev_label`` /
``prev_score``. That pair is what the next node sees as "previous" (done by the caller).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from scenepolicy.actions import INHERIT, N_ACTIONS

CONFIDENT = 0.5  # the paper's score threshold for "the previous label can be trusted"


def reward(
    action: int,
    prev_label: int,
    prev_score: float,
    truth: int,
    rotated_label: int | None = None,
    run_cost: float = 0.0,
) -> float:
    """Algorithm 1. ``rotated_label`` is required for a rotation and ignored for ``inherit``."""
    if not 0 <= action < N_ACTIONS:
        raise ValueError(f"action must be in 0..{N_ACTIONS - 1}, got {action}")
    confident_right = prev_label == truth and prev_score >= CONFIDENT
    if action == INHERIT:
        if confident_right:
            return 2.0
        return 1.0 if prev_label == truth else 0.0
    if rotated_label is None:
        raise ValueError("a rotation's reward needs the classifier's label on the rotated view")
    right = rotated_label == truth
    if confident_right:
        r = 1.0 if right else 0.0
    else:
        r = 2.0 if right else 0.0
    return r - run_cost


def reward_vector(
    prev_label: int,
    prev_score: float,
    truth: int,
    rotated_labels: Sequence[int],
    run_cost: float = 0.0,
) -> np.ndarray:
    """Rewards of all six actions of one sample, in action order.

    ``rotated_labels``: the label the node gets after each of the five rotations (every view of a
    scan point is known in simulation and AVD, so all of them can be scored).
    """
    if len(rotated_labels) != INHERIT:
        raise ValueError(f"need {INHERIT} rotated labels (one per rotation), got {len(rotated_labels)}")
    out = np.empty(N_ACTIONS, dtype=np.float32)
    for a in range(INHERIT):
        out[a] = reward(a, prev_label, prev_score, truth, int(rotated_labels[a]), run_cost)
    out[INHERIT] = reward(INHERIT, prev_label, prev_score, truth, None, run_cost)
    return out


def reward_vectors(
    prev_label: np.ndarray,
    prev_score: np.ndarray,
    truth: np.ndarray,
    rotated_labels: np.ndarray,
    run_cost: float = 0.0,
) -> np.ndarray:
    """Vectorised ``reward_vector`` for a batch: shapes (N,), (N,), (N,), (N, 5) -> (N, 6)."""
    prev_label = np.asarray(prev_label)
    truth = np.asarray(truth)
    conf = (prev_label == truth) & (np.asarray(prev_score) >= CONFIDENT)
    right = np.asarray(rotated_labels) == truth[:, None]
    rot = np.where(conf[:, None], right * 1.0, right * 2.0) - run_cost
    inh = np.where(conf, 2.0, np.where(prev_label == truth, 1.0, 0.0))
    return np.concatenate([rot, inh[:, None]], axis=1).astype(np.float32)

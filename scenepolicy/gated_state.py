"""The gated policy's state, action mask and costs: one definition for training, evaluation and
the service (numpy only, batched over the first axis).

At each node the robot arrives facing some heading. The gate (a small encoder) has scored the
arrival frame; the policy then decides, possibly several times at the same node:

- ``inherit`` (action 5) before any view is classified: keep the belief carried from the
  previous node (no classifier run);
- a rotation (actions 0-4: -60, -30, 0, +30, +60 degrees from the *arrival* heading): turn,
  classify that view with the scene classifier, fuse it into the belief (Bayes), decide again;
- ``accept`` (action 5 again, once a view was classified): label the node with the belief's
  argmax and move on.

At most ``MAX_VIEWS`` views per node; an angle already classified at the node is masked; the
first node of a path cannot inherit. The state (``state_vector``) is low-dimensional on
purpose: beliefs and gate scene scores, the similarity of the arrival frame's gate embedding to
the previous node's and to the last classified node's (how far the view drifted since the belief
last saw evidence), what was done at the node so far, the pose change when the robot sends one
(a learned "absent" value otherwise: the present flag carries its own weight), and the price of
a classifier run and of a 30-degree turn, so that one model spans the accuracy/effort frontier.
"""

from __future__ import annotations

import math

import numpy as np

from scenepolicy.actions import INHERIT, N_ACTIONS

MAX_VIEWS = 3
ANGLE_HOPS = np.array([-2, -1, 0, 1, 2])  # 30-degree steps of actions 0..4, from the arrival heading
ACCEPT = INHERIT  # the same output: "inherit" before a view, "accept" after one
POSE_PARTS = ("present", "step_m", "turn", "since_run_m", "since_run_turn")
STEP_SCALE_M, SINCE_RUN_SCALE_M = 2.0, 5.0
SINCE_RUN_NODES = 10.0
DEFAULT_PRICE = (0.25, 0.02)  # (per classifier run, per 30 degrees turned): the bundle records its own


# The state's parts in order. A bundle's manifest lists the parts its policy was trained on
# (``policy.state_layout``); every layout below stays servable, so older bundles keep working.
LAYOUT_PARTS = ("prior", "belief", "belief_max_entropy", "gate_cur", "gate_prev", "gate_similarity", "run_similarity",
                "views_taken", "angles_taken", "first_node", "nodes_since_run", "pose", "price")
# The label-free layout: no part depends on how many labels there are or how they are ordered
# (sorted top-k probabilities, agreement between the gate and the belief, entropies, changes), so
# one policy serves any label set. Ties count as a set: "the belief's top label" is every label
# within TIE_EPS of the maximum (a uniform belief has all of them), so relabelling permutes nothing.
LABEL_FREE_PARTS = ("belief_top", "belief_max_entropy", "prior_summary", "gate_top", "gate_agreement", "gate_similarity",
                    "run_similarity", "views_taken", "angles_taken", "first_node", "nodes_since_run", "pose", "price")
KNOWN_LAYOUTS = (LAYOUT_PARTS, tuple(p for p in LAYOUT_PARTS if p != "run_similarity"), LABEL_FREE_PARTS)
TOP_K = 3  # sorted top-k probabilities; padded with zeros below k labels
TIE_EPS = 1e-6
_LABEL_WIDE = ("prior", "belief", "gate_cur", "gate_prev")  # one value per label
_WIDTHS = {"belief_max_entropy": 2, "gate_similarity": 1, "run_similarity": 1, "views_taken": MAX_VIEWS,
           "angles_taken": len(ANGLE_HOPS), "first_node": 1, "nodes_since_run": 1, "pose": len(POSE_PARTS), "price": 2,
           "belief_top": TOP_K, "gate_top": TOP_K, "prior_summary": 4, "gate_agreement": 7}


def label_free(parts) -> bool:
    """True when no part of ``parts`` has one value per label (the policy serves any label set)."""
    return not any(name in _LABEL_WIDE for name in parts)


def state_layout(n_labels: int, parts=LAYOUT_PARTS) -> list[tuple[str, int]]:
    """Names and widths of the state's parts, in order (recorded in the bundle manifest)."""
    return [(name, n_labels if name in _LABEL_WIDE else _WIDTHS[name]) for name in parts]


def state_dim(n_labels: int, parts=LAYOUT_PARTS) -> int:
    return sum(w for _, w in state_layout(n_labels, parts))


def known_layout(layout, n_labels: int) -> tuple[str, ...] | None:
    """The part names of ``layout`` (name, width pairs) if this build can assemble it, else None."""
    names = tuple(str(name) for name, _ in layout)
    ok = names in KNOWN_LAYOUTS and [tuple(x) for x in layout] == state_layout(n_labels, names)
    return names if ok else None


def _rows(x, n: int | None = None) -> np.ndarray:
    a = np.asarray(x, np.float32)
    if a.ndim == 1:
        a = a[:, None] if n is None else a.reshape(-1, n)
    return a


def pose_features(step_m, turn_deg, since_run_m, since_run_turn_deg, present) -> np.ndarray:
    """``[B, 5]`` pose part: zeros where ``present`` is false (robots without odometry)."""
    present = np.asarray(present, np.float32).reshape(-1)
    out = np.stack([
        present,
        np.clip(np.asarray(step_m, np.float32).reshape(-1) / STEP_SCALE_M, 0, 1),
        np.clip(np.abs(np.asarray(turn_deg, np.float32).reshape(-1)) / 180.0, 0, 1),
        np.clip(np.asarray(since_run_m, np.float32).reshape(-1) / SINCE_RUN_SCALE_M, 0, 1),
        np.clip(np.abs(np.asarray(since_run_turn_deg, np.float32).reshape(-1)) / 180.0, 0, 1),
    ], axis=1)
    return out * present[:, None]


def _top_k(p: np.ndarray) -> np.ndarray:
    top = -np.sort(-p, axis=1)[:, :TOP_K]
    return np.pad(top, ((0, 0), (0, TOP_K - top.shape[1]))) if top.shape[1] < TOP_K else top


def _top_set(p: np.ndarray) -> np.ndarray:
    """``[B, C]`` bool: the labels within ``TIE_EPS`` of each row's maximum."""
    return p >= p.max(axis=1, keepdims=True) - TIE_EPS


def _norm_entropy(p: np.ndarray) -> np.ndarray:
    return -(p * np.log(np.clip(p, 1e-12, None))).sum(1) / np.log(max(p.shape[1], 2))


def _mean_on(values: np.ndarray, where: np.ndarray) -> np.ndarray:
    return (values * where).sum(1) / where.sum(1)


def _label_free_parts(prior, b, gate_cur, gate_prev) -> dict[str, np.ndarray]:
    """The label-free parts from the label-wide inputs (see ``LABEL_FREE_PARTS``)."""
    prior = np.asarray(prior, np.float64)
    prior = prior / prior.sum(axis=1, keepdims=True)
    g, gp = np.asarray(gate_cur, np.float64), np.asarray(gate_prev, np.float64)
    b_top, g_top, gp_top, p_top = _top_set(b), _top_set(g), _top_set(gp), _top_set(prior)
    overlap = lambda a, c: (a & c).any(1).astype(np.float64)  # noqa: E731 - the top labels share one
    return {
        "belief_top": _top_k(b),
        "prior_summary": np.stack([prior.max(1), _mean_on(prior, b_top), overlap(p_top, b_top),
                                   0.5 * np.abs(prior - b).sum(1)], 1),
        "gate_top": _top_k(g),
        "gate_agreement": np.stack([_mean_on(g, b_top), _mean_on(gp, b_top), _mean_on(b, g_top), overlap(g_top, b_top),
                                    overlap(g_top, gp_top), 0.5 * np.abs(g - gp).sum(1), _norm_entropy(g)], 1),
    }


def state_vector(prior, belief, gate_cur, gate_prev, gate_similarity, n_views, taken, first, since_run, pose, price,
                 run_similarity=None, parts=LAYOUT_PARTS) -> np.ndarray:
    """The policy's input, ``[B, state_dim(C, parts)]`` float32 (see the module docstring).

    ``run_similarity``: cosine of this arrival frame's gate features with those of the last node
    that ran the classifier (how far the view drifted since the belief last saw evidence);
    ``gate_similarity`` stands in where it is not given. ``parts``: the bundle's layout."""
    belief = np.asarray(belief, np.float64)
    b = belief / belief.sum(axis=1, keepdims=True)
    ent = -(b * np.log(np.clip(b, 1e-12, None))).sum(1) / np.log(b.shape[1])
    n_views = np.asarray(n_views).reshape(-1).astype(np.int64)
    onehot = np.zeros((len(n_views), MAX_VIEWS), np.float32)
    onehot[np.arange(len(n_views)), np.clip(n_views, 0, MAX_VIEWS - 1)] = 1.0
    values = {  # every part is a few numbers: building the unused one costs less than deciding not to
        "prior": _rows(prior), "belief": b.astype(np.float32), "belief_max_entropy": np.stack([b.max(1), ent], 1),
        "gate_cur": _rows(gate_cur), "gate_prev": _rows(gate_prev), "gate_similarity": _rows(gate_similarity),
        "run_similarity": _rows(gate_similarity if run_similarity is None else run_similarity),
        "views_taken": onehot, "angles_taken": _rows(taken), "first_node": _rows(first),
        "nodes_since_run": np.clip(_rows(since_run) / SINCE_RUN_NODES, 0, 1), "pose": _rows(pose), "price": _rows(price, 2),
    }
    if label_free(parts):
        values.update(_label_free_parts(_rows(prior, b.shape[1]), b, _rows(gate_cur, b.shape[1]), _rows(gate_prev, b.shape[1])))
    return np.concatenate([values[name] for name in parts], axis=1).astype(np.float32)


def state_row(prior, belief, gate_cur, gate_prev, gate_similarity: float, n_views: int, taken, first: bool, since_run: int,
              pose, price, run_similarity: float | None = None, parts=LAYOUT_PARTS) -> np.ndarray:
    """``state_vector`` for one robot (``[1, state_dim]``, the same numbers: a test holds them equal),
    in plain Python. The service decides for one robot at a time, where numpy's per-call overhead
    is most of the cost of a 41-number state, and more so when a classifier run has just left
    the CPU's caches cold."""
    b = [float(v) for v in belief]
    total = sum(b)
    b = [v / total for v in b]
    ent = -sum(v * math.log(max(v, 1e-12)) for v in b) / math.log(len(b))
    onehot = [0.0] * MAX_VIEWS
    onehot[min(max(int(n_views), 0), MAX_VIEWS - 1)] = 1.0
    sim = float(gate_similarity)
    values = {
        "prior": prior, "belief": b, "belief_max_entropy": (max(b), ent), "gate_cur": gate_cur, "gate_prev": gate_prev,
        "gate_similarity": (sim,), "run_similarity": (sim if run_similarity is None else float(run_similarity),),
        "views_taken": onehot, "angles_taken": [float(t) for t in taken], "first_node": (float(first),),
        "nodes_since_run": (min(max(float(since_run) / SINCE_RUN_NODES, 0.0), 1.0),), "pose": pose, "price": price,
    }
    if label_free(parts):
        values.update(_label_free_row(prior, b, gate_cur, gate_prev))
    row: list[float] = []
    for name in parts:
        row.extend(values[name])
    return np.array([row], np.float32)


def _row_top_k(p: list[float]) -> list[float]:
    top = sorted(p, reverse=True)[:TOP_K]
    return top + [0.0] * (TOP_K - len(top))


def _row_top_set(p: list[float]) -> list[bool]:
    m = max(p) - TIE_EPS
    return [v >= m for v in p]


def _row_mean_on(values: list[float], where: list[bool]) -> float:
    picked = [v for v, w in zip(values, where) if w]
    return sum(picked) / len(picked)


def _label_free_row(prior, b: list[float], gate_cur, gate_prev) -> dict[str, list[float]]:
    """``_label_free_parts`` for one robot in plain Python (the same numbers)."""
    pr = [float(v) for v in prior]
    total = sum(pr)
    pr = [v / total for v in pr]
    g, gp = [float(v) for v in gate_cur], [float(v) for v in gate_prev]
    b_top, g_top, gp_top, p_top = _row_top_set(b), _row_top_set(g), _row_top_set(gp), _row_top_set(pr)
    overlap = lambda x, y: float(any(u and v for u, v in zip(x, y)))  # noqa: E731
    ent = -sum(v * math.log(max(v, 1e-12)) for v in g) / math.log(max(len(g), 2))
    return {
        "belief_top": _row_top_k(b),
        "prior_summary": [max(pr), _row_mean_on(pr, b_top), overlap(p_top, b_top), 0.5 * sum(abs(x - y) for x, y in zip(pr, b))],
        "gate_top": _row_top_k(g),
        "gate_agreement": [_row_mean_on(g, b_top), _row_mean_on(gp, b_top), _row_mean_on(b, g_top), overlap(g_top, b_top),
                           overlap(g_top, gp_top), 0.5 * sum(abs(x - y) for x, y in zip(g, gp)), ent],
    }


def greedy_one(q, n_views: int, taken, first: bool) -> int:
    """``masked_greedy(q, action_mask(...))`` for one robot: the allowed action of highest q (the
    first of equals, as ``argmax``)."""
    open_angles = n_views < MAX_VIEWS
    best, best_q = -1, -math.inf
    for a in range(N_ACTIONS):
        allowed = (not (first and n_views == 0)) if a == ACCEPT else (open_angles and not taken[a])
        if allowed and (best < 0 or float(q[a]) > best_q):
            best, best_q = a, float(q[a])
    return best


def action_mask(n_views, taken, first) -> np.ndarray:
    """``[B, 6]`` bool: which actions are allowed."""
    n_views = np.asarray(n_views).reshape(-1)
    taken = np.asarray(taken, bool).reshape(len(n_views), len(ANGLE_HOPS))
    first = np.asarray(first, bool).reshape(-1)
    mask = np.ones((len(n_views), N_ACTIONS), bool)
    mask[:, : len(ANGLE_HOPS)] = ~taken & (n_views < MAX_VIEWS)[:, None]
    mask[:, ACCEPT] = ~(first & (n_views == 0))
    return mask


def masked_greedy(q, mask) -> np.ndarray:
    q = np.where(np.asarray(mask, bool), np.asarray(q, np.float64), -np.inf)
    return q.argmax(axis=1)


def turn_hops(action, offset) -> np.ndarray:
    """30-degree steps turned from the current offset (hops from the arrival heading) to ``action``'s view."""
    action = np.asarray(action).reshape(-1)
    target = ANGLE_HOPS[np.clip(action, 0, len(ANGLE_HOPS) - 1)]
    return np.where(action == ACCEPT, 0, np.abs(target - np.asarray(offset).reshape(-1)))


def wrap_deg(deg):
    """Angle difference in degrees, wrapped to [-180, 180)."""
    return (np.asarray(deg) + 180.0) % 360.0 - 180.0


def placeholder_state(gate_probs, price=DEFAULT_PRICE, parts=LAYOUT_PARTS) -> np.ndarray:
    """A first-node state with a uniform belief, built as the service builds one (``state_row``):
    the same work as a real one (warm-up, timed replay)."""
    c = len(gate_probs)
    u = [1.0 / c] * c
    return state_row(u, u, gate_probs, gate_probs, 1.0, 0, [False] * len(ANGLE_HOPS), True, 0,
                     [0.0] * len(POSE_PARTS), price, 1.0, parts)


def cosine(a, b) -> np.ndarray:
    a, b = np.asarray(a, np.float32), np.asarray(b, np.float32)
    na = np.linalg.norm(a, axis=-1) + 1e-8
    nb = np.linalg.norm(b, axis=-1) + 1e-8
    return (a * b).sum(-1) / (na * nb)

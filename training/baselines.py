"""Baselines and oracles of the evaluation (the paper's Tables II and III and cheap extras).

Every method walks the same paths (lists of ``(point, arrival view)``) of a home and returns, per
path, a list of ``scenepolicy.data.metrics.NodeResult``. They all read the cached per-view class
probabilities ``probs[Home.flat_index(view)]`` (float ``[n_points * 12, C]``, columns in the
classifier's label order), so accuracy figures are cheap; compute time is measured separately
by replaying sampled nodes on the real graphs (``training.onnx_models``).

Methods (labels are argmax of the node's belief; see ``scenepolicy.labelling``):

- ``srm``: classify the initial view of every node (overwrite rule).
- ``srm_bayes``: the same views fused by the recursive Bayes filter of ``labelling`` (stay-in-room
  transition ``stay_prob``); with ``every=k`` only nodes 0, k, 2k, ... of a path are classified
  and the others inherit (the transitioned belief).
- ``threshold``: classify the first node; afterwards inherit while the previous node's score is
  at least ``tau``, else classify the initial view.
- ``fixed_action`` (``rotate_0`` = the "No action + SRM" ablation, identical to SRM by
  construction) and ``random_action`` (uniform over the six actions, inherit masked on the first
  node; a rotation classifies the rotated view).
- VSM and Ours are policy walks (``training.paper.walk.walk_vsm`` / ``walk_path``), run by
  ``training.evaluate``. VSM: the classifier runs on the initial and on the selected view, fused
  with the Bayes filter (stay probability tuned as for SRM-Bayes); AVD-layout homes only have
  30-degree steps, so its action set is {-60, -30, 0, +30, +60}, not the paper's {-30, -15, 0, +15, +30}.
- Oracles: ``oracle_confident`` (the classifier's most confident of the point's 12 views: 12 runs),
  ``oracle_best_actions`` (inherit when the inherited label is right, else the nearest rotation
  whose view is classified right, else ``rotate_0``: the best any policy over these six actions
  can do with this classifier), ``oracle_any_view`` (right when any of the 12 views is classified
  right: INFLATED, near-random guessing passes it with 5 classes).

``tune_stay_prob`` and ``tune_threshold`` pick parameters on training / validation homes only.
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from scenepolicy.actions import INHERIT, N_ACTIONS, ROTATE_0, view_hops
from scenepolicy.labelling import LabellingRule, label_and_score, next_belief
from scenepolicy.data.homes import VIEWS_PER_POINT, Home, ViewRef
from scenepolicy.data.metrics import NodeResult, count
from scenepolicy.errors import UserError

Path = Sequence[ViewRef]


def truth_indices(home: Home, labels: Sequence[str]) -> np.ndarray:
    """Ground-truth label index (in the classifier's label order) of every scan point."""
    index = {name: i for i, name in enumerate(labels)}
    missing = sorted({p.label for p in home.points} - set(index))
    if missing:
        raise UserError(
            f"{home.root}: scene labels {missing} are not among the classifier's labels {list(labels)}; "
            "relabel the home (scene_labels.json) or use a classifier trained on these labels"
        )
    return np.array([index[p.label] for p in home.points], dtype=np.int64)


OVERWRITE = LabellingRule("overwrite")
STAY_GRID = (0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.93, 0.95, 0.97, 0.98, 0.99, 0.995, 1.0)
TAU_GRID = tuple(round(x, 2) for x in np.arange(0.20, 1.0001, 0.05))


def rotated(view: ViewRef, action: int) -> ViewRef:
    return Home.rotated(view, view_hops(action))


# --- methods that decide with a simple rule --------------------------------------------------


def rule_walk(
    path: Path,
    probs: np.ndarray,
    truth: np.ndarray,
    choose: Callable[[int, ViewRef, float | None], int],
    rule: LabellingRule,
) -> list[NodeResult]:
    """Walk one path; ``choose(t, initial_view, prev_score)`` returns an action index."""
    out: list[NodeResult] = []
    belief = None
    prev_score = None
    for t, view in enumerate(path):
        view = (int(view[0]), int(view[1]))
        action = choose(t, view, prev_score)
        if t == 0 and action == INHERIT:
            raise ValueError("the first node of a path cannot inherit")
        if action == INHERIT:
            belief = next_belief(rule, belief, None)
            classified: tuple[ViewRef, ...] = ()
        else:
            v = rotated(view, action)
            belief = next_belief(rule, belief, probs[v[0] * VIEWS_PER_POINT + v[1]])
            classified = (v,)
        label, score = label_and_score(belief)
        out.append(
            NodeResult(view[0], view, action, classified, label, score, label == truth[view[0]], action == INHERIT)
        )
        prev_score = score
    return out


def srm(paths: Sequence[Path], probs: np.ndarray, truth: np.ndarray) -> list[list[NodeResult]]:
    return [rule_walk(p, probs, truth, lambda t, v, s: ROTATE_0, OVERWRITE) for p in paths]


def srm_bayes(
    paths: Sequence[Path], probs: np.ndarray, truth: np.ndarray, stay_prob: float, every: int = 1
) -> list[list[NodeResult]]:
    if every < 1:
        raise ValueError("every must be >= 1")
    rule = LabellingRule("bayes", stay_prob)
    return [rule_walk(p, probs, truth, lambda t, v, s: ROTATE_0 if t % every == 0 else INHERIT, rule) for p in paths]


def threshold(
    paths: Sequence[Path], probs: np.ndarray, truth: np.ndarray, tau: float, rule: LabellingRule = OVERWRITE
) -> list[list[NodeResult]]:
    def choose(t: int, v: ViewRef, prev_score: float | None) -> int:
        return INHERIT if t > 0 and prev_score is not None and prev_score >= tau else ROTATE_0

    return [rule_walk(p, probs, truth, choose, rule) for p in paths]


def fixed_action(
    paths: Sequence[Path], probs: np.ndarray, truth: np.ndarray, action: int = ROTATE_0, rule: LabellingRule = OVERWRITE
) -> list[list[NodeResult]]:
    def choose(t: int, v: ViewRef, s: float | None) -> int:
        return ROTATE_0 if (t == 0 and action == INHERIT) else action

    return [rule_walk(p, probs, truth, choose, rule) for p in paths]


def random_action(
    paths: Sequence[Path], probs: np.ndarray, truth: np.ndarray, seed: int, rule: LabellingRule = OVERWRITE
) -> list[list[NodeResult]]:
    rng = np.random.default_rng(seed)

    def choose(t: int, v: ViewRef, s: float | None) -> int:
        return int(rng.integers(0, N_ACTIONS - 1)) if t == 0 else int(rng.integers(0, N_ACTIONS))

    return [rule_walk(p, probs, truth, choose, rule) for p in paths]


# --- oracles ---------------------------------------------------------------------------------


def _point_probs(probs: np.ndarray, point: int) -> np.ndarray:
    return probs[point * VIEWS_PER_POINT : (point + 1) * VIEWS_PER_POINT]


def oracle_confident(paths: Sequence[Path], probs: np.ndarray, truth: np.ndarray) -> list[list[NodeResult]]:
    results = []
    for path in paths:
        out = []
        for view in path:
            p = int(view[0])
            pp = _point_probs(probs, p)
            k = int(np.argmax(pp.max(axis=1)))
            label, score = label_and_score(pp[k])
            views = tuple((p, j) for j in range(VIEWS_PER_POINT))
            out.append(NodeResult(p, (p, int(view[1])), None, views, label, score, label == truth[p], False))
        results.append(out)
    return results


# rotation actions from the cheapest turn outwards: 0, -30, +30, -60, +60
_ROTATIONS_BY_COST = (2, 1, 3, 0, 4)


def oracle_best_actions(paths: Sequence[Path], probs: np.ndarray, truth: np.ndarray) -> list[list[NodeResult]]:
    """Per node: inherit if the previous label is right here, else the cheapest rotation whose
    view the classifier gets right, else ``rotate_0``. Greedy is optimal for accuracy here: after
    a correct node the carried label is the true label whichever way it was obtained."""
    results = []
    for path in paths:
        out = []
        prev_label = None
        prev_score = 0.0
        for t, view in enumerate(path):
            view = (int(view[0]), int(view[1]))
            y = truth[view[0]]
            if t > 0 and prev_label == y:
                out.append(NodeResult(view[0], view, INHERIT, (), prev_label, prev_score, True, True))
                continue
            choice = ROTATE_0
            for a in _ROTATIONS_BY_COST:
                v = rotated(view, a)
                if int(np.argmax(probs[v[0] * VIEWS_PER_POINT + v[1]])) == y:
                    choice = a
                    break
            v = rotated(view, choice)
            label, score = label_and_score(probs[v[0] * VIEWS_PER_POINT + v[1]])
            out.append(NodeResult(view[0], view, choice, (v,), label, score, label == y, False))
            prev_label, prev_score = label, score
        results.append(out)
    return results


def oracle_any_view(paths: Sequence[Path], probs: np.ndarray, truth: np.ndarray) -> list[list[NodeResult]]:
    """INFLATED: a node counts as right when any of its 12 views is classified right."""
    results = []
    for path in paths:
        out = []
        for view in path:
            p = int(view[0])
            pred = np.argmax(_point_probs(probs, p), axis=1)
            hit = bool((pred == truth[p]).any())
            label = int(truth[p]) if hit else int(pred[int(view[1])])
            views = tuple((p, j) for j in range(VIEWS_PER_POINT))
            out.append(NodeResult(p, (p, int(view[1])), None, views, label, 1.0, hit, False))
        results.append(out)
    return results


# --- tuning on training / validation homes ---------------------------------------------------

TuneSet = Sequence[tuple[Sequence[Path], np.ndarray, np.ndarray]]  # (paths, probs, truth) per home


def _mean_acc_runs(per_home_results: list[list[list[NodeResult]]]) -> tuple[float, float]:
    figs = [count(r).figures() for r in per_home_results]
    return float(np.mean([f["acc"] for f in figs])), float(np.mean([f["runs_per_node"] for f in figs]))


def tune_stay_prob(tune: TuneSet, grid: Sequence[float] = STAY_GRID) -> dict:
    """The stay probability with the best mean accuracy of SRM-Bayes over the tuning homes
    (ties: the smaller value)."""
    if not tune:
        raise ValueError("no tuning homes")
    table = []
    for s in grid:
        acc, _ = _mean_acc_runs([srm_bayes(p, pr, tr, s) for p, pr, tr in tune])
        table.append({"stay_prob": float(s), "acc": acc})
    best = max(table, key=lambda r: (round(r["acc"], 12), -r["stay_prob"]))
    return {"stay_prob": best["stay_prob"], "acc": best["acc"], "grid": table}


def tune_threshold(
    tune: TuneSet, budget: float, rules: Sequence[LabellingRule] = (OVERWRITE,), grid: Sequence[float] = TAU_GRID
) -> dict:
    """The (rule, tau) with the best mean accuracy over the tuning homes among those that run the
    classifier on at most ``budget`` of the nodes (else the cheapest setting)."""
    if not tune:
        raise ValueError("no tuning homes")
    table = []
    for rule in rules:
        for tau in grid:
            acc, runs = _mean_acc_runs([threshold(p, pr, tr, float(tau), rule) for p, pr, tr in tune])
            table.append({"tau": float(tau), "rule": rule.to_dict(), "acc": acc, "runs_per_node": runs})
    ok = [r for r in table if r["runs_per_node"] <= budget + 1e-12]
    best = max(ok, key=lambda r: r["acc"]) if ok else min(table, key=lambda r: r["runs_per_node"])
    return {
        "tau": best["tau"],
        "rule": best["rule"],
        "acc": best["acc"],
        "runs_per_node": best["runs_per_node"],
        "budget_runs_per_node": budget,
        "within_budget": bool(ok),
        "grid": table,
    }

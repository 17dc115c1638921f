"""Baselines and oracles on tiny synthetic homes where the right answer is known."""

from pathlib import Path

import numpy as np
import pytest

from scenepolicy.actions import INHERIT, ROTATE_0
from scenepolicy.labelling import LabellingRule
from scenepolicy.training import baselines as B
from scenepolicy.data.homes import Home, ScanPoint
from scenepolicy.data.metrics import home_metrics

LABELS = ("bathroom", "bedroom", "kitchen")


def make_home(point_labels):
    pts = [
        ScanPoint(i, f"c{i}", tuple(f"{i:03d}{k:02d}.jpg" for k in range(12)), (float(i), 0.0), lab)
        for i, lab in enumerate(point_labels)
    ]
    return Home("Home_T", Path("/nonexistent"), pts, {}, labels=LABELS)


def probs_for(truth, correct_views, conf=0.8):
    """probs[p*12+k]: the right label with ``conf`` on views in correct_views[p], else the next label."""
    n = len(truth)
    pr = np.full((n * 12, 3), (1 - conf) / 2, np.float32)
    for p in range(n):
        for k in range(12):
            lab = truth[p] if k in correct_views[p] else (truth[p] + 1) % 3
            pr[p * 12 + k, lab] = conf
    return pr


def test_srm_and_none_classify_the_initial_view():
    home = make_home(["bathroom"] * 4)
    truth = B.truth_indices(home, LABELS)
    pr = probs_for(truth, [{0}, {1}, {0}, {0}])
    paths = [[(0, 0), (1, 0), (2, 0), (3, 5)]]
    m = home_metrics(B.srm(paths, pr, truth))
    assert m["acc"] == pytest.approx(2 / 4) and m["runs_per_node"] == 1.0 and m["re"] == pytest.approx(2.0)
    none = B.fixed_action(paths, pr, truth, ROTATE_0)
    assert [r.correct for r in none[0]] == [r.correct for r in B.srm(paths, pr, truth)[0]]


def test_bayes_stay_zero_is_srm_and_stay_one_accumulates_evidence():
    home = make_home(["bathroom"] * 3)
    truth = B.truth_indices(home, LABELS)
    pr = np.array([[0.9, 0.05, 0.05]] * 12 + [[0.3, 0.4, 0.3]] * 12 + [[0.3, 0.4, 0.3]] * 12, np.float32)
    paths = [[(0, 0), (1, 0), (2, 0)]]
    srm = B.srm(paths, pr, truth)[0]
    b0 = B.srm_bayes(paths, pr, truth, stay_prob=0.0)[0]
    b1 = B.srm_bayes(paths, pr, truth, stay_prob=1.0)[0]
    assert [r.label for r in b0] == [r.label for r in srm] == [0, 1, 1]
    # stay 1: posterior = product: 0.9*.3*.3 = .081 > .05*.4*.4 = .008
    assert [r.label for r in b1] == [0, 0, 0]
    assert all(r.correct for r in b1)


def test_bayes_every_k_runs_one_in_k():
    home = make_home(["kitchen"] * 6)
    truth = B.truth_indices(home, LABELS)
    pr = probs_for(truth, [set(range(12))] * 6)
    paths = [[(p, 0) for p in range(6)]] * 3
    for k in (1, 2, 3):
        res = B.srm_bayes(paths, pr, truth, 0.9, every=k)
        m = home_metrics(res)
        assert m["runs_per_node"] == pytest.approx(1 / k)
        assert m["acc"] == 1.0
        assert [r.inherited for r in res[0]] == [t % k != 0 for t in range(6)]


def test_threshold_extremes():
    home = make_home(["bedroom"] * 5)
    truth = B.truth_indices(home, LABELS)
    pr = probs_for(truth, [{0}] * 5)
    paths = [[(p, 0) for p in range(5)]]
    never = home_metrics(B.threshold(paths, pr, truth, tau=1.01))
    assert never["runs_per_node"] == 1.0 and never["inherit_rate"] == 0.0
    always = B.threshold(paths, pr, truth, tau=0.0)
    assert [r.inherited for r in always[0]] == [False, True, True, True, True]
    assert home_metrics(always)["inherit_precision"] == 1.0


def test_random_action_never_inherits_first_and_classifies_rotated_views():
    home = make_home(["bathroom"] * 10)
    truth = B.truth_indices(home, LABELS)
    pr = probs_for(truth, [set(range(12))] * 10)
    paths = [[(p, 3) for p in range(10)] for _ in range(200)]
    res = B.random_action(paths, pr, truth, seed=1)
    assert all(path[0].action != INHERIT for path in res)
    m = home_metrics(res)
    assert 0.78 < m["runs_per_node"] < 0.9  # 5/6 after the first node
    for path in res:
        for r in path:
            if r.action != INHERIT:
                assert r.classified == (B.rotated(r.initial, r.action),)
    again = B.random_action(paths, pr, truth, seed=1)
    assert [r.action for r in again[5]] == [r.action for r in res[5]]


def test_oracles_never_worse_than_srm():
    rng = np.random.default_rng(0)
    home = make_home([LABELS[i] for i in rng.integers(0, 3, 30)])
    truth = B.truth_indices(home, LABELS)
    pr = rng.dirichlet(np.ones(3), size=30 * 12).astype(np.float32)
    paths = [[(int(p), int(rng.integers(0, 12))) for p in rng.integers(0, 30, 8)] for _ in range(50)]
    srm = home_metrics(B.srm(paths, pr, truth))["acc"]
    best = B.oracle_best_actions(paths, pr, truth)
    anyv = home_metrics(B.oracle_any_view(paths, pr, truth))["acc"]
    bm = home_metrics(best)
    assert bm["acc"] >= srm and anyv >= bm["acc"]
    assert bm["runs_per_node"] <= 1.0
    assert home_metrics(B.oracle_confident(paths, pr, truth))["runs_per_node"] == 12.0
    # best actions: every inherit is right, every wrong node had no right view among the 5 rotations
    for path in best:
        for r in path:
            if r.inherited:
                assert r.correct
            elif not r.correct:
                for a in range(5):
                    v = B.rotated(r.initial, a)
                    assert int(np.argmax(pr[v[0] * 12 + v[1]])) != truth[r.point]


def test_oracle_confident_picks_the_sharpest_view():
    home = make_home(["kitchen"])
    truth = B.truth_indices(home, LABELS)
    pr = np.tile(np.array([[0.5, 0.3, 0.2]], np.float32), (12, 1))
    pr[7] = [0.05, 0.05, 0.9]
    r = B.oracle_confident([[(0, 0)]], pr, truth)[0][0]
    assert r.label == 2 and r.correct and r.score == pytest.approx(0.9)


def test_tuning_follows_the_homes():
    # long stays in one room with noisy views: a high stay probability wins
    home = make_home(["bathroom"] * 6 + ["kitchen"] * 6)
    truth = B.truth_indices(home, LABELS)
    rng = np.random.default_rng(3)
    correct = [set(rng.choice(12, 7, replace=False).tolist()) for _ in range(12)]
    pr = probs_for(truth, correct, conf=0.6)
    paths = [[(p, int(rng.integers(0, 12))) for p in range(6)] for _ in range(40)]
    sticky = B.tune_stay_prob([(paths, pr, truth)])
    # a room change at every node: staying is wrong, a low stay probability wins
    home2 = make_home(["bathroom", "kitchen"] * 6)
    truth2 = B.truth_indices(home2, LABELS)
    pr2 = probs_for(truth2, correct, conf=0.6)
    paths2 = [[(p, int(rng.integers(0, 12))) for p in range(12)] for _ in range(40)]
    jumpy = B.tune_stay_prob([(paths2, pr2, truth2)])
    assert sticky["stay_prob"] >= 0.9 and jumpy["stay_prob"] <= 0.6
    thr = B.tune_threshold([(paths, pr, truth)], budget=0.5, rules=(B.OVERWRITE, LabellingRule("bayes", 0.9)))
    assert thr["within_budget"] and thr["runs_per_node"] <= 0.5
    assert len(thr["grid"]) == 2 * len(B.TAU_GRID)


def test_unknown_label_is_a_user_error():
    from scenepolicy.errors import UserError

    home = make_home(["garage"])
    with pytest.raises(UserError, match="garage"):
        B.truth_indices(home, LABELS)

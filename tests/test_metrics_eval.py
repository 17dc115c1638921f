"""Metrics of the evaluation on hand-computed examples."""

import math

import pytest

from scenepolicy.actions import INHERIT, ROTATE_0
from scenepolicy.data.metrics import NodeResult, as_result, average, decision_of, home_metrics, mean_std


def node(correct, inherited, action, runs):
    views = tuple((0, k) for k in range(runs))
    return NodeResult(0, (0, 0), action, views, 0, 0.9, correct, inherited)


def test_home_metrics_hand_computed():
    path1 = [node(True, False, ROTATE_0, 1), node(True, True, INHERIT, 0)]
    path2 = [node(True, False, 2, 1), node(False, True, INHERIT, 0)]
    path2[0].action, path2[0].classified = 4, ((0, 2),)  # rotate_+60: two 30-degree steps
    m = home_metrics([path1, path2])
    assert m["nodes"] == 4
    assert m["acc"] == pytest.approx(3 / 4)
    assert m["re"] == pytest.approx(2 / 3)
    assert m["runs_per_node"] == pytest.approx(0.5)
    assert m["inherit_rate"] == pytest.approx(0.5)
    assert m["inherit_precision"] == pytest.approx(0.5)
    assert m["rotations_per_node"] == pytest.approx(0.25)
    assert m["views_per_node"] == pytest.approx(0.5)
    assert m["turn_deg_per_node"] == pytest.approx(60 / 4)


def test_turns_are_counted_from_the_views_when_the_record_has_no_action():
    """The look-around walk decides several times at a node and records no single action: its
    turns come from the arrival view and the classified views, in order."""
    looked = NodeResult(3, (3, 11), None, ((3, 11), (3, 1), (3, 10)), 0, 0.9, True, False)  # 0, +60, back -90
    turned = NodeResult(3, (3, 0), None, ((3, 10),), 0, 0.9, True, False)  # -60 across view 0
    kept = NodeResult(3, (3, 5), None, ((3, 5),), 0, 0.9, True, False)
    m = home_metrics([[looked, turned, kept, node(True, True, None, 0)]])
    assert m["rotations_per_node"] == pytest.approx(2 / 4)
    assert m["views_per_node"] == pytest.approx(5 / 4)
    assert m["turn_deg_per_node"] == pytest.approx((60 + 90 + 60) / 4)
    assert [decision_of(r) for r in (looked, turned, kept)] == ["rotate", "rotate", "recognize"]


def test_re_infinite_when_nothing_right_and_precision_none_without_inherit():
    m = home_metrics([[node(False, False, ROTATE_0, 1), node(False, False, ROTATE_0, 3)]])
    assert math.isinf(m["re"])
    assert m["inherit_precision"] is None
    assert m["runs_per_node"] == pytest.approx(2.0)


def test_average_over_homes_is_mean_of_home_figures():
    a = home_metrics([[node(True, False, ROTATE_0, 1)] * 3])  # acc 1, re 1
    b = home_metrics([[node(False, False, ROTATE_0, 1), node(True, True, INHERIT, 0)]])  # acc .5, re 1
    avg = average({"a": a, "b": b})
    assert avg["acc"] == pytest.approx(0.75)
    assert avg["re"] == pytest.approx(1.0)
    assert avg["inherit_precision"] == pytest.approx(1.0)  # only home b inherits


def test_mean_std():
    r = mean_std([0.5, 0.7, None])
    assert r["mean"] == pytest.approx(0.6) and r["std"] == pytest.approx(math.sqrt(0.02)) and r["n"] == 2
    assert mean_std([0.4])["std"] == 0.0


def test_as_result_from_walk_like_record():
    import numpy as np

    from scenepolicy.training.paper.walk import NodeRecord

    rec = NodeRecord(3, 5, ROTATE_0, ((3, 5),), 1, 0.8, np.ones(5) / 5, 1, True, False, 1)
    r = as_result(rec)
    assert r.n_classifier_runs == 1 and r.classified == ((3, 5),) and r.correct and r.initial == (3, 5)
    rec.n_classifier_runs = 2
    with pytest.raises(ValueError):
        as_result(rec)

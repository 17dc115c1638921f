"""Walk semantics (docs/ARCHITECTURE.md "The walk") on tiny synthetic homes and arrays
(tests/synthetic_homes.py)."""

from __future__ import annotations

import numpy as np
import pytest

from scenepolicy.actions import INHERIT, ROTATE_0
from scenepolicy.labelling import LabellingRule, next_belief, uniform
from synthetic_homes import LABELS, synthetic_arrays, synthetic_home


def fixed_policy(action: int, second: int | None = None):
    def fn(f_prev, f_cur, prev_probs):
        q = np.zeros(6)
        if second is not None:
            q[second] = 0.5
        q[action] = 1.0
        return q

    return fn


@pytest.fixture()
def world():
    home = synthetic_home()
    return home, synthetic_arrays(home)


def _path(home):
    from scenepolicy.data.paths import generate_paths

    return generate_paths(home, 1, seed=3, min_nodes=6, max_nodes=6)[0]


def test_first_node_never_inherits_and_inherit_keeps_belief(world):
    from scenepolicy.training.paper.walk import walk_path

    home, arr = world
    path = _path(home)
    for rule in (LabellingRule("overwrite"), LabellingRule("bayes", 0.9)):
        recs = walk_path(home, path, arr, fixed_policy(INHERIT, second=ROTATE_0), rule, labels=LABELS)
        assert recs[0].action == ROTATE_0  # inherit masked at the first node: the next best action
        assert not recs[0].inherited and recs[0].n_classifier_runs == 1
        first_probs = arr.probs[home.flat_index(path[0])]
        np.testing.assert_allclose(recs[0].belief, next_belief(rule, None, first_probs))
        b = recs[0].belief
        for r in recs[1:]:
            assert r.inherited and r.n_classifier_runs == 0 and r.classified_views == ()
            b = next_belief(rule, b, None)
            np.testing.assert_allclose(r.belief, b)
        if rule.kind == "overwrite":
            assert all(r.label == recs[0].label for r in recs)


def test_policy_inputs_follow_the_walk(world):
    """f_prev = f_cur and uniform prev_probs at the first node; later the previous initial view
    and the previous belief."""
    from scenepolicy.training.paper.walk import walk_path

    home, arr = world
    path = _path(home)
    seen = []

    def spy(f_prev, f_cur, prev_probs):
        seen.append((f_prev.copy(), f_cur.copy(), prev_probs.copy()))
        q = np.zeros(6)
        q[1] = 1.0  # rotate -30
        return q

    recs = walk_path(home, path, arr, spy, LabellingRule("bayes", 0.8), labels=LABELS)
    np.testing.assert_array_equal(seen[0][0], seen[0][1])
    np.testing.assert_allclose(seen[0][2], uniform(5))
    for t in range(1, len(path)):
        np.testing.assert_array_equal(seen[t][0], arr.features[home.flat_index(path[t - 1])])
        np.testing.assert_array_equal(seen[t][1], arr.features[home.flat_index(path[t])])
        np.testing.assert_allclose(seen[t][2], recs[t - 1].belief, rtol=1e-6)
    for r, ref in zip(recs, path):
        assert r.classified_views == ((ref[0], (ref[1] - 1) % 12),)
        assert r.correct == (r.label == LABELS.index(home.points[ref[0]].label))


def test_metrics(world):
    from scenepolicy.training.paper.walk import metrics, walk_path

    home, arr = world
    path = _path(home)
    recs = walk_path(home, path, arr, fixed_policy(INHERIT), LabellingRule("overwrite"), labels=LABELS)
    m = metrics([recs])
    n_correct = sum(r.correct for r in recs)
    assert m["nodes"] == len(path) and m["runs_per_node"] == pytest.approx(1 / len(path))
    assert m["acc"] == pytest.approx(n_correct / len(path))
    assert m["inherit_rate"] == pytest.approx((len(path) - 1) / len(path))
    if n_correct:
        assert m["re"] == pytest.approx(1 / n_correct)


def test_batch_walk_equals_walk_path(world):
    """The vectorised walk used for checkpoint selection gives the same actions and labels."""
    from scenepolicy.data.paths import generate_paths
    from scenepolicy.training.paper.walk import truth_indices, walk_batch, walk_path

    home, arr = world
    home2 = synthetic_home("Home_901_1", rooms=(4, 4, 2, 2, 0, 0))
    arr2 = synthetic_arrays(home2, seed=1)
    rng = np.random.default_rng(0)
    w = rng.normal(size=(16 * 2 + 5, 6))

    def batch_fn(a, b, c):
        return np.concatenate([a, b, 3 * c], axis=1) @ w

    def one_fn(a, b, c):
        return batch_fn(a[None], b[None], c[None])[0]

    items = [(0, p) for p in generate_paths(home, 15, 1)] + [(1, p) for p in generate_paths(home2, 15, 2)]
    for rule in (LabellingRule("overwrite"), LabellingRule("bayes", 0.9)):
        bw = walk_batch(items, [home, home2], [arr, arr2], [truth_indices(home, LABELS), truth_indices(home2, LABELS)], batch_fn, rule)
        recs = [r for h, p in items for r in walk_path([home, home2][h], p, [arr, arr2][h], one_fn, rule, labels=LABELS)]
        np.testing.assert_array_equal(bw.action, [r.action for r in recs])
        np.testing.assert_array_equal(bw.label, [r.label for r in recs])
        assert (bw.action == INHERIT).any() and (bw.action != INHERIT).any()
        from scenepolicy.training.paper.walk import metrics

        for k, v in metrics(recs).items():
            if k in bw.metrics() and not (isinstance(v, float) and np.isnan(v)):
                assert bw.metrics()[k] == pytest.approx(v)


def test_vsm_walk_classifies_initial_and_new_view(world):
    from scenepolicy.training.paper.walk import walk_vsm

    home, arr = world
    path = _path(home)
    recs = walk_vsm(home, path, arr, fixed_policy(INHERIT), LabellingRule("bayes", 0.9), labels=LABELS)
    # inherit is never taken; all-equal rotations -> rotate_-60 (first index)
    for r, ref in zip(recs, path):
        assert not r.inherited and r.action == 0 and r.n_classifier_runs == 2
        assert r.classified_views == (ref, (ref[0], (ref[1] - 2) % 12))
    recs = walk_vsm(home, path, arr, fixed_policy(INHERIT, second=ROTATE_0), LabellingRule("bayes", 0.9), labels=LABELS)
    assert all(r.action == ROTATE_0 and r.n_classifier_runs == 1 for r in recs)  # rotate_0: one run


def test_unknown_label_is_a_user_error(world):
    from scenepolicy.errors import UserError
    from scenepolicy.training.paper.walk import walk_path

    home, arr = world
    with pytest.raises(UserError, match="not among the classifier's labels"):
        walk_path(home, _path(home), arr, fixed_policy(0), LabellingRule(), labels=("a", "b"))

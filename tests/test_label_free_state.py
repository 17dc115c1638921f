"""The label-free policy state: its width does not depend on the label count, relabelling (any
permutation of the labels) leaves it unchanged, and the batched and one-robot builders agree."""

from __future__ import annotations

import numpy as np
import pytest

from scenepolicy import gated_state as G

P = G.LABEL_FREE_PARTS
TAKEN = [True, False, False, False, False]
POSE = [1.0, 0.2, 0.3, 0.4, 0.5]


def _row(prior, belief, g, gp, parts=P):
    return G.state_row(prior, belief, g, gp, 0.7, 1, TAKEN, False, 2, POSE, (0.3, 0.02), 0.5, parts)


def _vector(prior, belief, g, gp, parts=P):
    return G.state_vector(prior[None], belief[None], g[None], gp[None], [0.7], [1], [TAKEN], [False], [2], [POSE],
                          [(0.3, 0.02)], [0.5], parts)


@pytest.mark.parametrize("n_labels", [2, 3, 5, 40, 365])
def test_width_is_the_same_for_every_label_count(n_labels):
    assert G.state_dim(n_labels, P) == G.state_dim(5, P) == 38
    assert G.known_layout(G.state_layout(n_labels, P), n_labels) == P
    assert G.label_free(P) and not G.label_free(G.LAYOUT_PARTS)
    assert G.state_dim(n_labels) != G.state_dim(n_labels + 1)  # the label-aware layout grows with the labels


@pytest.mark.parametrize("n_labels", [2, 3, 5, 365])
def test_relabelling_leaves_the_state_unchanged_and_builders_agree(n_labels):
    rng = np.random.default_rng(n_labels)
    for _ in range(20):
        prior, belief, g, gp = (rng.dirichlet(np.ones(n_labels) * 0.5) for _ in range(4))
        row = _row(prior, belief, g, gp)
        assert row.shape == (1, 38)
        np.testing.assert_allclose(row, _vector(prior, belief, g, gp), atol=1e-6)
        perm = rng.permutation(n_labels)
        np.testing.assert_array_equal(row, _row(prior[perm], belief[perm], g[perm], gp[perm]))


def test_ties_count_as_a_set_so_a_uniform_belief_has_no_order():
    """With a uniform belief (a first node) every label is the belief's top label: the gate's mass on
    "the belief's top label" is then the mean over all of them, whatever the order."""
    g = np.array([0.7, 0.2, 0.1])
    u = np.ones(3) / 3
    a, b = _row(u, u, g, g), _row(u, u, g[::-1].copy(), g[::-1].copy())
    np.testing.assert_array_equal(a, b)
    layout = dict(G.state_layout(3, P))
    start = sum(w for name, w in G.state_layout(3, P)[: list(dict(G.state_layout(3, P))).index("gate_agreement")])
    agreement = a[0, start:start + layout["gate_agreement"]]
    assert agreement[0] == pytest.approx(1 / 3) and agreement[3] == 1.0


def test_the_label_aware_state_is_not_relabelling_invariant():
    """The check above can fail: the label-aware layout changes under a permutation."""
    rng = np.random.default_rng(0)
    prior, belief, g, gp = (rng.dirichlet(np.ones(5)) for _ in range(4))
    perm = np.array([1, 0, 2, 3, 4])
    parts = G.LAYOUT_PARTS
    assert not np.array_equal(_row(prior, belief, g, gp, parts), _row(prior[perm], belief[perm], g[perm], gp[perm], parts))


def test_fewer_labels_than_k_pad_with_zeros():
    row = _row(np.array([0.5, 0.5]), np.array([0.9, 0.1]), np.array([0.6, 0.4]), np.array([0.5, 0.5]))
    names = [n for n, _ in G.state_layout(2, P)]
    top = row[0, :G.TOP_K]
    assert names[0] == "belief_top" and top.tolist() == pytest.approx([0.9, 0.1, 0.0])

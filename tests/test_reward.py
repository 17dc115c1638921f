"""Algorithm 1, case by case: every branch of the reward table, the 0.5 boundary, run cost."""

import numpy as np
import pytest

from scenepolicy.actions import ACTIONS, INHERIT
from scenepolicy.training.paper.reward import reward, reward_vector, reward_vectors

TRUTH = 3
OTHER = 1
ROTATIONS = [a for a in range(len(ACTIONS)) if a != INHERIT]

# (prev_label, prev_score, action kind, rotated label, expected)
CASES = [
    # 1. previous label right and confident: inherit -> 2
    (TRUTH, 0.9, "inherit", None, 2.0),
    # 2. right and confident, rotation classified right -> 1
    (TRUTH, 0.9, "rotate", TRUTH, 1.0),
    # 3. right and confident, rotation classified wrong -> 0
    (TRUTH, 0.9, "rotate", OTHER, 0.0),
    # 4. previous label right but not confident: inherit -> 1
    (TRUTH, 0.4, "inherit", None, 1.0),
    # 5. previous label wrong: inherit -> 0 (confident or not)
    (OTHER, 0.9, "inherit", None, 0.0),
    (OTHER, 0.3, "inherit", None, 0.0),
    # 6. otherwise, rotation classified right -> 2
    (TRUTH, 0.4, "rotate", TRUTH, 2.0),
    (OTHER, 0.9, "rotate", TRUTH, 2.0),
    (OTHER, 0.2, "rotate", TRUTH, 2.0),
    # 7. otherwise, rotation classified wrong -> 0
    (TRUTH, 0.4, "rotate", OTHER, 0.0),
    (OTHER, 0.9, "rotate", OTHER, 0.0),
    # 8. the threshold: score exactly 0.5 counts as confident
    (TRUTH, 0.5, "inherit", None, 2.0),
    (TRUTH, 0.5, "rotate", TRUTH, 1.0),
    (TRUTH, 0.4999, "inherit", None, 1.0),
    (TRUTH, 0.4999, "rotate", TRUTH, 2.0),
]


@pytest.mark.parametrize("prev_label,prev_score,kind,rot,expected", CASES)
def test_reward_table(prev_label, prev_score, kind, rot, expected):
    actions = [INHERIT] if kind == "inherit" else ROTATIONS
    for a in actions:
        assert reward(a, prev_label, prev_score, TRUTH, rot) == expected, (ACTIONS[a], prev_label, prev_score, rot)


def test_inherit_ignores_rotated_label_and_rotation_requires_it():
    assert reward(INHERIT, TRUTH, 0.9, TRUTH, OTHER) == 2.0
    with pytest.raises(ValueError):
        reward(0, TRUTH, 0.9, TRUTH, None)
    with pytest.raises(ValueError):
        reward(6, TRUTH, 0.9, TRUTH, TRUTH)


def test_run_cost_only_on_rotations():
    assert reward(2, OTHER, 0.9, TRUTH, TRUTH, run_cost=0.3) == pytest.approx(1.7)
    assert reward(2, OTHER, 0.9, TRUTH, OTHER, run_cost=0.3) == pytest.approx(-0.3)
    assert reward(INHERIT, TRUTH, 0.9, TRUTH, run_cost=0.3) == 2.0


def test_reward_vector_and_batch_agree_with_scalar():
    rng = np.random.default_rng(0)
    n = 500
    prev = rng.integers(0, 5, n)
    score = rng.choice([0.2, 0.5, 0.49, 0.8], n)
    truth = rng.integers(0, 5, n)
    rot = rng.integers(0, 5, (n, 5))
    batch = reward_vectors(prev, score, truth, rot, run_cost=0.25)
    for i in range(n):
        v = reward_vector(int(prev[i]), float(score[i]), int(truth[i]), rot[i], run_cost=0.25)
        want = [reward(a, int(prev[i]), float(score[i]), int(truth[i]), int(rot[i, a]) if a < 5 else None, 0.25) for a in range(6)]
        np.testing.assert_allclose(v, want)
        np.testing.assert_allclose(batch[i], want)
    # every branch value occurs
    assert set(np.unique(batch[:, INHERIT])) == {0.0, 1.0, 2.0}
    assert set(np.unique(batch[:, :5] + 0.25)) == {0.0, 1.0, 2.0}
    with pytest.raises(ValueError):
        reward_vector(TRUTH, 0.9, TRUTH, [TRUTH] * 4)

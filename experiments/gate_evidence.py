"""Is the gate's scene guess worth fusing into the belief? On the validation homes' cached arrays
(the seeded validation paths of `train gated`), a Bayes filter over the nodes (stay 0.95) fed the
gate's probabilities raised to a weight alpha, with and without the classifier's probabilities of
the arrival view at every node. Prints accuracy per (alpha, classifier or not).

Usage: .venv/bin/python experiments/gate_evidence.py   (after scripts/make_gated.sh steps g1-g3)"""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from scenepolicy.training.gated.train_gated import GatedConfig, load_home_arrays, path_set  # noqa: E402

cfg = GatedConfig()
V = path_set(load_home_arrays(["data/gated/val"], "models/default", "runs/gate", "runs/arrays"), 150, 2000, cfg)


def accuracy(alpha: float, classifier: bool, stay: float = 0.95) -> float:
    correct = n = 0
    for j in range(len(V.length)):
        b = np.full(V.n_labels, 1.0 / V.n_labels)
        for t in range(V.length[j]):
            b = stay * b + (1 - stay) / V.n_labels
            b = b * np.clip(V.gate_p[j, t], 1e-6, None) ** alpha
            if classifier:
                b = b * np.clip(V.probs[V.base[j, t] + V.view[j, t]], 1e-9, None)
            b = b / b.sum()
            correct += int(b.argmax() == V.truth[j, t])
            n += 1
    return correct / n


for classifier in (True, False):
    for alpha in ((0.0, 0.3, 0.5, 1.0) if classifier else (0.3, 0.5, 1.0)):
        print(f"gate weight {alpha:.1f}, {'classifier on every node' if classifier else 'gate alone'}: "
              f"acc {accuracy(alpha, classifier):.3f}")

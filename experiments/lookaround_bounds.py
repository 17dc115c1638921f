"""Fixed look-around schedules on the validation homes' cached arrays (classifier probabilities of
every view): Bayes fusion (stay 0.95) of the views at offsets VIEWS (30-degree steps from the
arrival heading), taken every k-th node or, with oracle room-change detection, at each path's
first node and at every node where the room changes. A bound on what a policy gains from looking
around with this classifier. Prints (accuracy, runs per node) per schedule.

Usage: .venv/bin/python experiments/lookaround_bounds.py   (after scripts/make_gated.sh steps g1-g3)"""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from scenepolicy.training.gated.train_gated import GatedConfig, load_home_arrays, path_set  # noqa: E402

cfg = GatedConfig()
V = path_set(load_home_arrays(["data/gated/val"], "models/default", "runs/gate", "runs/arrays"), 150, 2000, cfg)


def run(views, when, stay=0.95):
    correct = n = runs = 0
    for j in range(len(V.length)):
        b = np.full(V.n_labels, 1.0 / V.n_labels)
        for t in range(V.length[j]):
            b = stay * b + (1 - stay) / V.n_labels
            if when(j, t):
                for h in views:
                    b = b * np.clip(V.probs[V.base[j, t] + (V.view[j, t] + h) % 12], 1e-9, None)
                    runs += 1
            b /= b.sum()
            correct += b.argmax() == V.truth[j, t]
            n += 1
    return round(float(correct / n), 3), round(float(runs / n), 3)


def change(j, t):
    return t == 0 or V.truth[j, t] != V.truth[j, t - 1]


for views in ([0], [0, 2], [-2, 0, 2], [-1, 0, 1]):
    print(views, "every 2nd", run(views, lambda j, t: t % 2 == 0), "every 3rd", run(views, lambda j, t: t % 3 == 0),
          "oracle room change", run(views, change), flush=True)

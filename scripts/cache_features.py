"""Fill the per-view feature cache (runs/cache/features) of every home under the given folders for
a classifier's backbone, with ONNX Runtime: the slow part of policy training and evaluation,
done once. Usage: python scripts/cache_features.py CLASSIFIER_CKPT DIR [DIR ...]"""

import sys
import time

import torch

from scenepolicy.data.avd import load_homes
from scenepolicy.training.classifier import load_classifier
from scenepolicy.training.features import home_features

torch.set_num_threads(1)
clf = load_classifier(sys.argv[1])
for d in sys.argv[2:]:
    for home in load_homes(d):
        t = time.time()
        home_features(home, clf.backbone, clf.input_spec, "runs/cache/features", progress=False)
        print(f"{home.name}: {len(home.points) * 12} views in {time.time() - t:.0f} s", flush=True)

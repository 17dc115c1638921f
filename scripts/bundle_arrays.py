"""Fill the per-view array cache (classifier features and probabilities of every view) of every
home under the given folders with a bundle's own ONNX graphs: the slow part of training and
evaluating the gated policy, done once. `scenepolicy eval --cache DIR` reuses the same files.

Usage: python scripts/bundle_arrays.py BUNDLE CACHE_DIR HOMES_DIR [HOMES_DIR ...]"""

import sys
import time

from scenepolicy.bundle import load_bundle
from scenepolicy.data.avd import load_homes
from scenepolicy.training.onnx_models import OrtClassifier, home_arrays_for

bundle = load_bundle(sys.argv[1])
clf = OrtClassifier(bundle, threads=2)
for d in sys.argv[3:]:
    for home in load_homes(d):
        t = time.time()
        home_arrays_for(home, clf, None, sys.argv[2])
        print(f"{d}/{home.name}: {len(home.points) * 12} views in {time.time() - t:.0f} s", flush=True)

"""Fill the per-view array cache (classifier features and probabilities of every view) of every
home under the given folders with a bundle's own ONNX graphs: the slow part of training and
evaluating the gated policy, done once. `scenepolicy eval --cache DIR` reuses the same files.
With `--gate DIR` (a folder written by `scenepolicy train gate` or `train distilled-gate`), the
gate's features of every view are cached too, under the name `train gated` and `eval` look for.

Usage: python scripts/bundle_arrays.py BUNDLE CACHE_DIR HOMES_DIR [HOMES_DIR ...] [--gate GATE_DIR]"""

import argparse
import time

from scenepolicy.bundle import load_bundle
from scenepolicy.data.avd import load_homes
from scenepolicy.training.onnx_models import OrtClassifier, home_arrays_for

p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
p.add_argument("bundle")
p.add_argument("cache")
p.add_argument("homes", nargs="+")
p.add_argument("--gate", help="gate folder whose features to cache as well")
args = p.parse_args()
clf = OrtClassifier(load_bundle(args.bundle), threads=2)
gate = None
if args.gate:
    from scenepolicy.training.gated.gate import home_gate_features, load_gate

    gate = load_gate(args.gate, threads=2)
for d in args.homes:
    for home in load_homes(d):
        t = time.time()
        home_arrays_for(home, clf, None, args.cache)
        if gate is not None:
            home_gate_features(home, gate, args.cache)
        print(f"{d}/{home.name}: {len(home.points) * 12} views in {time.time() - t:.0f} s", flush=True)

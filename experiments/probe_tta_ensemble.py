"""How far test-time tricks take trained classifiers on places5/val: each checkpoint alone, with
a horizontal-flip average, and all of them averaged. Exploratory: read the figures as
what a bundle running 2 to 6 backbone passes per frame would gain, not as a shipped result.

Usage: python experiments/probe_tta_ensemble.py [--places DIR] CKPT[@SIZE] [CKPT[@SIZE] ...]
(SIZE: the input side in pixels, default the checkpoint's own)."""

import argparse
import dataclasses
import time

import numpy as np
import torch

from scenepolicy.training.classifier import load_classifier
from scenepolicy.training.features import ort_backbone, run_batched
from scenepolicy.data.places import places_root
from scenepolicy.data.imagefolder import scan_image_folder

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("models", nargs="+", help="classifier checkpoint, optionally @SIZE")
ap.add_argument("--places", default=str(places_root()))
ap.add_argument("--cache", default="runs/probe_tta")
args = ap.parse_args()
torch.set_num_threads(1)


def val_probs(clf, size: int | None, paths) -> tuple[np.ndarray, np.ndarray]:
    """Softmax on the photos as they are and mirrored left-right."""
    spec = clf.input_spec if size is None else dataclasses.replace(clf.input_spec, height=size, width=size)
    fn = ort_backbone(clf.backbone, spec, args.cache)
    out = []
    for flip in (False, True):
        feats = run_batched((lambda x: fn(x.flip(-1))) if flip else fn, paths, spec, 50, "flipped" if flip else "plain", False)
        with torch.no_grad():
            out.append(torch.softmax(clf.head(torch.from_numpy(feats)), 1).numpy())
    return out[0], out[1]


runs = []
for spec_arg in args.models:
    ckpt, _, size = spec_arg.partition("@")
    clf = load_classifier(ckpt)
    if not runs:
        photos = scan_image_folder(f"{args.places}/val", clf.labels)
        y = np.array([c for _, c in photos])
    t = time.time()
    plain, flipped = val_probs(clf, int(size) if size else None, [p for p, _ in photos])
    runs.append((plain, flipped))
    print(f"{spec_arg}: plain {np.mean(plain.argmax(1) == y):.3f}, flip average {np.mean((plain + flipped).argmax(1) == y):.3f} "
          f"({time.time() - t:.0f} s)", flush=True)
if len(runs) > 1:
    plain_all = sum(p for p, _ in runs)
    both_all = sum(p + f for p, f in runs)
    print(f"average of all {len(runs)}: plain {np.mean(plain_all.argmax(1) == y):.3f}, with flips {np.mean(both_all.argmax(1) == y):.3f}")

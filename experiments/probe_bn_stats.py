"""Why `train classifier --mode full` keeps BatchNorm's running statistics (`--bn-stats frozen`)
when it starts from pretrained weights: a classifier's accuracy on training photos with every
BatchNorm layer normalising by its running statistics (eval) against the statistics of each
batch of 32 (what train mode does). Exploratory; nothing is trained.

Usage: python experiments/probe_bn_stats.py CKPT [--photos DIR] [--n 64] [--batch 32]"""

import argparse

import numpy as np
import torch

from scenepolicy.preprocess import read_array
from scenepolicy.training.classifier import load_classifier
from scenepolicy.training.features import read_augmented
from scenepolicy.data.places import places_root
from scenepolicy.data.imagefolder import scan_image_folder

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("checkpoint")
ap.add_argument("--photos", default=str(places_root() / "train"))
ap.add_argument("--n", type=int, default=64, help="photos drawn at random (seed 0)")
ap.add_argument("--batch", type=int, default=32)
args = ap.parse_args()
torch.set_num_threads(1)

model = load_classifier(args.checkpoint)
items = scan_image_folder(args.photos, model.labels)
rng = np.random.default_rng(0)
drawn = [items[i] for i in rng.choice(len(items), args.n, replace=False)]
y = torch.tensor([c for _, c in drawn])
inputs = {
    "plain": np.stack([read_array(p, model.input_spec) for p, _ in drawn]),
    "augmented": np.stack([read_augmented(p, model.input_spec, rng) for p, _ in drawn]),
}
start = {k: v.clone() for k, v in model.state_dict().items()}


def accuracy(x: torch.Tensor, batch_stats: bool) -> float:
    model.train(batch_stats)  # train mode: BatchNorm normalises by the batch (and updates its buffers)
    hits = 0
    with torch.no_grad():
        for a in range(0, len(x), args.batch):
            hits += int((model.head(model.backbone(x[a : a + args.batch])).argmax(1) == y[a : a + args.batch]).sum())
    model.load_state_dict(start)  # so each measurement starts from the checkpoint's running statistics
    return hits / len(x)


for name, arr in inputs.items():
    x = torch.from_numpy(arr)
    print(f"{name} photos (n {args.n}): running statistics {accuracy(x, False):.3f}, batch statistics {accuracy(x, True):.3f}", flush=True)

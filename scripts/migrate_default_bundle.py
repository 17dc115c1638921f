"""models/default 2.0.0 from manifest format 1 to format 2, in place: manifest.json (the contract),
provenance.json and the NOTICE are rewritten, the five graph files stay byte for byte the same
(``scenepolicy export migrate-manifest``, with the two export steps below that format 1 did not
record as command lines). Run once from the repository root:

    .venv/bin/python scripts/migrate_default_bundle.py

What the steps rest on:
- the classifier graphs (backbone.int8.onnx, classifier_head.onnx) are those of models/default
  1.0.0 (same sha256 in `git show 3e78231:models/default/manifest.json`), whose manifest recorded
  the commit ae2ee6d, a tree with uncommitted changes, the checkpoints
  runs/policy/bayes_correct_cost/best.pt and runs/classifier/final.pt, the parity frames
  data/homes/test + places5/val and the calibration frames data/homes/train + places5/train:
  the export line of scripts/make_models.sh at 3e78231 (VARIANT=bayes_correct_cost);
- the gate and look-around graphs come from `scenepolicy export gated` on that bundle, at the
  commit the 2.0.0 manifest recorded (fdf61db), with the options of scripts/make_gated.sh step
  g6 at that commit: --max-runs-per-node 0.37 is the one that picks the recorded default run
  price 0.5 from the recorded validation frontier (0.35 would pick 0.6).
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

STEPS = [
    {
        "command": "scenepolicy export --policy runs/policy/bayes_correct_cost/best.pt --classifier runs/classifier/final.pt "
                   "--out models/default --name default --version 1.0.0 --int8 --calib data/homes/train "
                   "../shared/data/places5/train --parity data/homes/test ../shared/data/places5/val",
        "git_commit": "ae2ee6d3023f2f8f4c0a780061be7734d267c846",
        "git_dirty": True,
        "at": "2026-12-15T02:39:55+00:00",
        "note": "made the classifier graphs (and a policy head 2.0.0 no longer has); the commit, dirty tree, "
                "checkpoints and frames are what the 1.0.0 manifest recorded, the command line that of "
                "scripts/make_models.sh at 3e78231",
    },
    {
        "command": "scenepolicy export gated --classifier-bundle models/default --gate runs/gate --policy runs/gated/best.pt "
                   "--out models/default --version 2.0.0 --max-runs-per-node 0.37",
        "git_commit": "fdf61db4a80ec6fd085b64d5ea339b1b6ab9c916",
        "at": "2026-12-15T21:45:40+00:00",
        "note": "the commit as the 2.0.0 manifest recorded it (that writer did not record whether the tree had "
                "uncommitted changes); the command line is scripts/make_gated.sh step g6 at that commit",
    },
]


# The checkout models/default was built in: its format-1 manifest's one absolute path (the photos,
# beside it in ../shared) is made relative to it, so the migration gives the same files wherever it runs.
BUILD_CHECKOUT = "/work/main"


def main() -> int:
    sys.path.insert(0, str(ROOT))
    from scenepolicy.errors import UserError
    from scenepolicy.export.migrate import migrate

    try:
        migrate(ROOT / "models" / "default", STEPS, command="python scripts/migrate_default_bundle.py", paths_from=BUILD_CHECKOUT)
    except UserError as e:
        print(f"migrate_default_bundle: {e}", file=sys.stderr)
        return 2
    print("models/default: manifest format 1 -> 2; wrote manifest.json, provenance.json, NOTICE; graphs unchanged")
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env bash
# `make models`: rebuild models/default from nothing on this CPU: the classifier (steps 1-4), then the
# gated policy on top of it (step 5: scripts/make_gated.sh). RESULTS.md lists the time of each step
# that was run, which this script prints. Every step's output lands in runs/ (git-ignored) except the
# bundle (models/default) and the figures/tables (docs/).
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/pipeline_env.sh

step "1/6 simulated homes"
# 1. the default simulated split (5 train, 2 val, 5 test homes, and 10 homes for the classifier's
#    head only; a photo panel on every wall face of 1 m or more: places5/train photos in the training and
#    classifier homes, places5/val photos in the val and test homes)
[ -d "$DATA/classifier" ] || $SP sim generate --split default --photos "$PLACES" --out "$DATA"

step "2/6 classifier fine-tune"
# 2. classifier: the last block + head fine-tuned on places5 train + 2 renders per training point,
#    with `train classifier`'s defaults: EfficientNet-Lite2 at 260 px, 20 of its 21 blocks frozen,
#    4 epochs, lr 1e-4 (head 1e-3). BACKBONE=efficientnet_lite0 gives the previous, cheaper
#    classifier (224 px, 15 of its 16 blocks frozen); FREEZE_BLOCKS=N freezes N blocks
# the training mix, selection and report of 2 and 2b (report.json is written last: a run that
# stopped part-way is redone)
MIX=(--data "$PLACES/train" --sim-homes "$DATA/train" --sim-val-homes "$DATA/val" --report-dir "$PLACES/val" --threads 2 --no-progress)
[ -f runs/classifier_sim/report.json ] || $SP train classifier "${MIX[@]}" --out runs/classifier_sim \
  ${BACKBONE:+--backbone "$BACKBONE"} ${FREEZE_BLOCKS:+--freeze-blocks "$FREEZE_BLOCKS"}
# 2b. FULL_EPOCHS=N (default 0: off, as models/default was built): then the whole backbone is
#     fine-tuned from 2's checkpoint on the same mix, with augmentation and BatchNorm's running
#     statistics kept (about 25 min per epoch here for Lite2; docs/experiments.md)
FULL_EPOCHS=${FULL_EPOCHS:-0}
FINE_TUNED=runs/classifier_sim/best.pt
if [ "$FULL_EPOCHS" -gt 0 ]; then
  FINE_TUNED=runs/classifier_ft/best.pt
  [ -f runs/classifier_ft/report.json ] || $SP train classifier "${MIX[@]}" --out runs/classifier_ft --init runs/classifier_sim/best.pt \
    --mode full --epochs "$FULL_EPOCHS" --lr 3e-5 --head-lr 1e-4 --lr-schedule cosine
fi

step "3/6 features and head refit"
# 3. features of every view of every home (ONNX Runtime), then the head refit on photos + all
#    views of the training and classifier homes (photo hold-out: the one the fine-tune held out),
#    with out-of-fold probabilities for the policy's training homes
$PY scripts/cache_features.py "$FINE_TUNED" "$DATA/train" "$DATA/val" "$DATA/test" "$DATA/classifier"
$SP train head --classifier "$FINE_TUNED" --photos "$PLACES/train" \
  --sim-homes "$DATA/train" --extra-homes "$DATA/classifier" --val-homes "$DATA/val" --out runs/classifier/final.pt

step "4/6 classifier bundle"
# 4. the classifier's int8 bundle (backbone calibrated on real frames, parity on test frames and
#    photos). `scenepolicy export` packs a policy with it: the paper-faithful one on these homes
#    (`train policy`'s default variant)
$SP train policy --data "$DATA/train" --val "$DATA/val" --classifier runs/classifier/final.pt \
  --seeds "$SEEDS" --out runs/policy_classifier_bundle --no-progress
$SP export --policy runs/policy_classifier_bundle/best.pt --classifier runs/classifier/final.pt \
  --out runs/bundles/classifier --name default --version "$BUNDLE_VERSION" --int8 --calib "$DATA/train" "$PLACES/train" --parity "$DATA/test" "$PLACES/val"

step "5/6 gated policy, bundle and evaluation"
# 5. the gate, the look-around policy, the reference policies, models/default and the evaluation
#    at three photo-panel densities (scripts/make_gated.sh, its own steps timed)
CLASSIFIER_BUNDLE=runs/bundles/classifier bash scripts/make_gated.sh

step "6/6 classifier evaluation"
# 6. the classifier on places5/val and on the test homes
$SP eval classifier --images "$PLACES/val" --bundle "$BUNDLE" --json \
  --confusion-png "$RESULTS/classifier_confusion_places5_val.png" > "$RESULTS/classifier_places5_val.json"
$SP eval classifier --homes "$DATA/test" --bundle "$BUNDLE" --json > "$RESULTS/classifier_test_homes.json"
step "done"

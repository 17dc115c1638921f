#!/usr/bin/env bash
# The figures RESULTS.md quotes beyond `make models` (run it first, same DATA/PLACES): the fp32
# bundle and its evaluation (the int8 change), the run-cost-0.4 variant, the classifier on the
# val homes, the backbone benchmark of both bundles, and the pictures copied into docs/.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/pipeline_env.sh

step "1/5 fp32 bundle and its evaluation"
$SP export --policy "$POLICIES/$VARIANT/best.pt" --classifier runs/classifier/final.pt \
  --out runs/bundles/fp32 --name default-fp32 --version 1.0.0 --parity "$DATA/test" "$PLACES/val"
$SP eval --data "$DATA/test" --tune-on "$DATA/val" --bundle runs/bundles/fp32 \
  --seeds-policies "$(seeds "$VARIANT")" --methods srm,srm-bayes,ours --out runs/eval_fp32 --cache runs/eval_cache/fp32
$SP eval classifier --images "$PLACES/val" --bundle runs/bundles/fp32 --json > "$RESULTS/classifier_places5_val_fp32.json"

step "2/5 the default variant with run cost 0.4"
$SP train policy --data "$DATA/train" --val "$DATA/val" --classifier runs/classifier/final.pt \
  --variant "$VARIANT" --run-cost 0.4 --seeds "$SEEDS" --out "$POLICIES/${VARIANT}_cost04" --no-progress
$SP eval --data "$DATA/test" --tune-on "$DATA/val" --bundle "$BUNDLE" \
  --seeds-policies "$(seeds "${VARIANT}_cost04")" --methods ours --out runs/eval_cost04 --cache runs/eval_cache/int8

step "3/5 the classifier on the val homes"
$SP eval classifier --homes "$DATA/val" --bundle "$BUNDLE" --json > "$RESULTS/classifier_val_homes.json"

step "4/5 backbone benchmark, fp32 then int8 bundle"
$PY -m export.bench --bundle runs/bundles/fp32 --threads 1 | tee docs/bench/fp32.txt
$PY -m export.bench --bundle "$BUNDLE" --threads 1 | tee docs/bench/int8.txt

step "5/5 pictures for README and RESULTS"
$SP sim contact-sheet "$DATA/test/Home_008_1" --showcase --out docs/contact_sheet.png
$SP sim paths --data "$DATA/train" --out docs/paths_train.png
cp runs/classifier_sim/curves.png docs/classifier_curves.png
cp runs/classifier_sim/confusion_report.png docs/classifier_confusion_places5_val_stage1.png
cp "$POLICIES/faithful/reward_curve.png" docs/reward_curve_faithful.png
cp "$POLICIES/$VARIANT/reward_curve.png" docs/reward_curve_default.png
step "done"

#!/usr/bin/env bash
# The proof that the look-around policy does not depend on the label set: for each left-out class,
# homes and photos of the other four classes only, a label-free policy trained on them, then
# `scenepolicy retarget` to all five classes, evaluated on the five-class test homes against SRM,
# SRM-Bayes and a label-free policy trained on all five from scratch (same number of homes). Each
# step prints its wall time; every output lands in data/loco and runs/loco (git-ignored), the
# tables in docs/results/loco/.
#   CLASSES   the classes left out, comma-separated (default bathroom,dining_room)
#   HOMES     training homes per policy (default 4), VAL_HOMES validation homes (default 2)
#   LOCO_SEEDS  look-around policy seeds (default 1)
#   TEST      five-class test homes (default data/gated/test_d10, make_gated.sh's)
set -euo pipefail
cd "$(dirname "$0")/.."
export BUNDLE_VERSION=${BUNDLE_VERSION:-unused}  # pipeline_env.sh asks for it; no bundle is versioned here
source scripts/pipeline_env.sh
CLASSES=${CLASSES:-bathroom,dining_room}
HOMES=${HOMES:-4}
VAL_HOMES=${VAL_HOMES:-2}
LOCO_SEEDS=${LOCO_SEEDS:-1}
TEST=${TEST:-data/gated/test_d10}
ALL=(bathroom bedroom dining_room kitchen living_room)
LOCO=data/loco
RUNS=runs/loco
ARRAYS=runs/arrays
OUT=docs/results/loco
mkdir -p "$RUNS" "$OUT"

step "l1 five-class homes and the from-scratch policy"
[ -d data/photos/holdout ] || $SP sim photo-pool --photos "$PLACES/train" --out data/photos/holdout
[ -d data/gated/train ] || $SP sim generate --homes "$HOMES" --seed 20265 --first-scene 30 --photos data/photos/holdout --photo-panels 0.2-1.0 --out data/gated/train
[ -d data/gated/val ] || $SP sim generate --homes "$VAL_HOMES" --seed 20266 --first-scene 36 --photos "$PLACES/val" --photo-panels 0.2-1.0 --out data/gated/val
[ -d "$TEST" ] || $SP sim generate --homes 5 --seed 20263 --first-scene 8 --photos "$PLACES/val" --photo-panels 1.0 --out "$TEST"
$PY scripts/bundle_arrays.py "$BUNDLE" "$ARRAYS" data/gated/train data/gated/val "$TEST" --gate "$BUNDLE"
[ -f "$RUNS/scratch/summary.json" ] || $SP train gated --data data/gated/train --val data/gated/val --bundle "$BUNDLE" --gate "$BUNDLE" \
  --cache "$ARRAYS" --seeds "$LOCO_SEEDS" --state label_free --out "$RUNS/scratch"

step "l2 the five-class retarget (the heads every row shares), and the from-scratch policy on them"
[ -d "$RUNS/five" ] || $SP retarget --photos "$PLACES/train" --from "$BUNDLE" --policy "$RUNS/scratch/best.pt" --out "$RUNS/five" \
  --report-dir "$RUNS/five_report" --no-progress
# like for like with the left-out policies below: trained on the photo-fitted heads, not the bundle's own
$PY scripts/bundle_arrays.py "$RUNS/five" "$ARRAYS" data/gated/train data/gated/val --gate "$RUNS/five"
[ -f "$RUNS/scratch_photo_heads/summary.json" ] || $SP train gated --data data/gated/train --val data/gated/val --bundle "$RUNS/five" \
  --gate "$RUNS/five" --cache "$ARRAYS" --seeds "$LOCO_SEEDS" --state label_free --out "$RUNS/scratch_photo_heads"
[ -d "$RUNS/five_scratch_photo_heads" ] || $SP export gated --classifier-bundle "$RUNS/five" --gate "$RUNS/five" \
  --policy "$RUNS/scratch_photo_heads/best.pt" --out "$RUNS/five_scratch_photo_heads" --version 1.0.0

IFS=, read -ra LEFT <<< "$CLASSES"
for X in "${LEFT[@]}"; do
  step "l3 without $X: homes, photos, four-class heads, policy, retarget to five"
  D=$LOCO/no_$X
  MAP=$(printf '%s\n' "${ALL[@]}" | grep -vx "$X" | sed 's/.*/&=&/' | paste -sd, -)
  mkdir -p "$D/photos"
  for c in "${ALL[@]}"; do [ "$c" = "$X" ] || ln -sfn "$(realpath "$PLACES/train/$c")" "$D/photos/$c"; done
  [ -d "$D/train" ] || $SP sim generate --homes "$HOMES" --seed 20265 --first-scene 30 --photos data/photos/holdout --photo-panels 0.2-1.0 --label-map "$MAP" --out "$D/train"
  [ -d "$D/val" ] || $SP sim generate --homes "$VAL_HOMES" --seed 20266 --first-scene 36 --photos "$PLACES/val" --photo-panels 0.2-1.0 --label-map "$MAP" --out "$D/val"
  # the four-class heads, from four-class photos (retarget keeps a policy; train gated reads only the heads)
  [ -d "$RUNS/no_$X/heads4" ] || $SP retarget --photos "$D/photos" --from "$BUNDLE" --policy "$RUNS/scratch/best.pt" \
    --out "$RUNS/no_$X/heads4" --report-dir "$RUNS/no_$X/heads4_report" --no-progress
  $PY scripts/bundle_arrays.py "$RUNS/no_$X/heads4" "$ARRAYS" "$D/train" "$D/val" --gate "$RUNS/no_$X/heads4"
  [ -f "$RUNS/no_$X/policy/summary.json" ] || $SP train gated --data "$D/train" --val "$D/val" --bundle "$RUNS/no_$X/heads4" \
    --gate "$RUNS/no_$X/heads4" --cache "$ARRAYS" --seeds "$LOCO_SEEDS" --state label_free --out "$RUNS/no_$X/policy"
  [ -d "$RUNS/no_$X/bundle4" ] || $SP export gated --classifier-bundle "$RUNS/no_$X/heads4" --gate "$RUNS/no_$X/heads4" \
    --policy "$RUNS/no_$X/policy/best.pt" --out "$RUNS/no_$X/bundle4" --name "no-$X" --version 1.0.0
  # the proof's step: the four-class bundle, policy and all, retargeted to the five classes
  [ -d "$RUNS/no_$X/bundle5" ] || $SP retarget --photos "$PLACES/train" --from "$RUNS/no_$X/bundle4" --out "$RUNS/no_$X/bundle5" \
    --report-dir "$RUNS/no_$X/bundle5_report" --no-progress
done

step "l4 evaluation on the five-class test homes"
EVAL=(--data "$TEST" --tune-on data/gated/val --cache "$ARRAYS" --methods srm,srm-bayes,srm-bayes-k2,ours --quiet)
$SP eval "${EVAL[@]}" --bundle "$RUNS/five" --out "$RUNS/eval_scratch"
$SP eval "${EVAL[@]}" --bundle "$RUNS/five_scratch_photo_heads" --out "$RUNS/eval_scratch_photo_heads"
for X in "${LEFT[@]}"; do
  $SP eval "${EVAL[@]}" --bundle "$RUNS/no_$X/bundle5" --out "$RUNS/eval_no_$X"
done
$PY scripts/loco_table.py "$RUNS" --classes "$CLASSES" --out "$OUT"

step "l5 the label-free policy on the bundle's own heads, beside its label-aware one"
[ -d "$RUNS/default_label_free" ] || $SP export gated --classifier-bundle "$BUNDLE" --gate "$BUNDLE" --policy "$RUNS/scratch/best.pt" \
  --out "$RUNS/default_label_free" --name default-label-free --version 2.4.0
$SP eval "${EVAL[@]}" --bundle "$RUNS/default_label_free" --out "$RUNS/eval_default_label_free"
$SP eval "${EVAL[@]}" --bundle "$BUNDLE" --out "$RUNS/eval_default"
step "done"

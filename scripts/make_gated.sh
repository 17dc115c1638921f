#!/usr/bin/env bash
# The gated policy on top of a classifier bundle (default: models/default itself): the homes it
# trains and is tested on, the gate, the look-around policy (5 seeds), the paper-faithful and
# VSM reference policies on the same features, the gated bundle, and the evaluation on the test
# homes at three photo-panel densities. `make models` runs it after the classifier steps;
# `bash scripts/make_gated.sh` runs it alone. Each step prints its wall time.
#   CLASSIFIER_BUNDLE  bundle whose classifier graphs label the views (default models/default)
#   GATED_SEEDS        seeds of the look-around policy (default 1,2,3,4,5)
#   BUNDLE_VERSION     the version of the bundle it writes (required, e.g. 2.1.0; scripts/pipeline_env.sh)
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/pipeline_env.sh
CLASSIFIER_BUNDLE=${CLASSIFIER_BUNDLE:-$BUNDLE}
GATED=${GATED:-data/gated}
ARRAYS=${ARRAYS:-runs/arrays}
GATED_SEEDS=${GATED_SEEDS:-1,2,3,4,5}
OUT=runs/gated
DENSITIES=(0.3 0.6 1.0)

step "g1 homes"
# policy homes: 18 new layouts (seeds 20265 and 20267), a panel density drawn per home in 0.2-1.0, panels from
# the photos the classifier held out of its training; validation homes likewise with places5/val
# photos; test homes: the default split's test layouts at three densities, places5/val photos
[ -d data/photos/holdout ] || $SP sim photo-pool --photos "$PLACES/train" --out data/photos/holdout
[ -d "$GATED/train" ] || $SP sim generate --homes 6 --seed 20265 --first-scene 30 --photos data/photos/holdout --photo-panels 0.2-1.0 --out "$GATED/train"
[ -d "$GATED/train_more" ] || $SP sim generate --homes 12 --seed 20267 --first-scene 42 --photos data/photos/holdout --photo-panels 0.2-1.0 --out "$GATED/train_more"
[ -d "$GATED/val" ] || $SP sim generate --homes 2 --seed 20266 --first-scene 36 --photos "$PLACES/val" --photo-panels 0.2-1.0 --out "$GATED/val"
[ -d "$DATA/train" ] || $SP sim generate --split default --photos "$PLACES" --out "$DATA"
for d in 0.3 0.6; do
  [ -d "$GATED/test_d${d/./}" ] || $SP sim generate --homes 5 --seed 20263 --first-scene 8 --photos "$PLACES/val" --photo-panels "$d" --out "$GATED/test_d${d/./}"
done
# density 1.0: the default split's test homes are exactly these homes (same seed, scenes and photos)
[ -e "$GATED/test_d10" ] || ln -s "$(realpath "$DATA/test")" "$GATED/test_d10"

step "g2 classifier arrays"
POLICY_HOMES=("$GATED/train" "$GATED/train_more")
$PY scripts/bundle_arrays.py "$CLASSIFIER_BUNDLE" "$ARRAYS" "${POLICY_HOMES[@]}" "$GATED/val" "${DENSITIES[@]/#/$GATED/test_d}"

step "g3 gate"
# EfficientNet-Lite0 (package ImageNet weights) at 80 px, its later blocks and head convolution distilled from
# the classifier (features and scene probabilities) on photos the classifier trained on (its hold-out excluded) and the
# default training homes' views, homes the policy never walks
GATE=runs/distilled_gate
[ -f "$GATE/gate.json" ] || $SP train distilled-gate --teacher "$CLASSIFIER_BUNDLE" --photos "$PLACES/train" --sim-homes "$DATA/train" \
  --val-homes "$GATED/val" --out "$GATE" --cache "$ARRAYS"

step "g4 look-around policy"
[ -f "$OUT/summary.json" ] || $SP train gated --data "${POLICY_HOMES[@]}" --val "$GATED/val" --bundle "$CLASSIFIER_BUNDLE" --gate "$GATE" \
  --cache "$ARRAYS" --seeds "$GATED_SEEDS" --out "$OUT"

step "g5 reference policies"
# the paper-faithful policy (Table I, Algorithm 1 and 2) and VSM, on the classifier's features of the first 6
# policy homes (Table I's schedule walks every path: on all 18 homes it takes three times as long)
for v in faithful vsm; do
  [ -f "$POLICIES/$v/summary.json" ] || $SP train policy --data "$GATED/train" --val "$GATED/val" --bundle "$CLASSIFIER_BUNDLE" \
    --cache "$ARRAYS" --variant "$v" --seeds "$SEEDS" --out "$POLICIES/$v" --no-progress
done

step "g6 gated bundle"
# the default run price is the one training picked (train gated --max-runs-per-node: the most accurate on
# the validation homes with at most 0.44 classifier runs per node; the gate, timed right after a classifier
# call as at a node after a run, and the policy head cost 0.14-0.17 of a classifier run (bench/node_cost.py,
# the eval's replay), so 0.44 runs keep a node near 0.6 of SRM's compute)
$SP export gated --classifier-bundle "$CLASSIFIER_BUNDLE" --gate "$GATE" --policy "$OUT/best.pt" --out "$BUNDLE" \
  --version "$BUNDLE_VERSION"

step "g7 evaluation"
for d in "${DENSITIES[@]}"; do
  $SP eval --data "$GATED/test_d${d/./}" --tune-on "$GATED/val" --bundle "$BUNDLE" --cache "$ARRAYS" \
    --seeds-policies "$(ls $OUT/seed_*/best.pt | paste -sd, -)" --faithful "$(seeds faithful)" --vsm "$(seeds vsm)" \
    --out "$RESULTS/density_${d/./}"
done
$PY scripts/plot_frontier.py "$RESULTS"/density_* --out "$RESULTS/frontier.png"
step "done"

#!/usr/bin/env bash
# Does the policy gain from more training homes? (run after `make models`, same DATA/PLACES)
# The default variant trained on the 5 training homes plus the 10 classifier homes, each with
# out-of-fold probabilities (a head fitted without that home; the final head is the same as
# make models' runs/classifier/final.pt), then its seeds on the test paths into $EXP/eval.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/pipeline_env.sh
EXP=${EXP:-runs/exp_policy15}

step "1/3 head refit with out-of-fold probabilities of the classifier homes too"
$SP train head --classifier runs/classifier_sim/best.pt --photos "$PLACES/train" \
  --sim-homes "$DATA/train" --extra-homes "$DATA/classifier" --extra-out-of-fold --val-homes "$DATA/val" --out "$EXP/final.pt"

step "2/3 policies on 15 homes"
$SP train policy --data "$DATA/train" "$DATA/classifier" --val "$DATA/val" --classifier "$EXP/final.pt" \
  --variant "$VARIANT" --seeds "$SEEDS" --out "$EXP/policy" --no-progress

step "3/3 evaluation on the test paths"
$SP eval --data "$DATA/test" --tune-on "$DATA/val" --bundle "$BUNDLE" \
  --seeds-policies "$(POLICIES=$EXP seeds policy)" --methods ours --out "$EXP/eval" --cache runs/eval_cache/int8
step "done"

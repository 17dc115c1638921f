#!/usr/bin/env bash
# Where the learned policy sits on the accuracy / re plane against the rules (run after
# `make models` and scripts/extra_results.sh, same DATA/PLACES): the default variant with a lower
# cost per classifier run (COST, default 0.1) and the discounted variant (gamma 0.5: a run's value
# for the next nodes' beliefs), 5 seeds each, evaluated on the same test paths; then
# docs/results/frontier.png and its table (stdout) from those runs, make models' and the cost-0.4 run.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/pipeline_env.sh
COST=${COST:-0.1}
LOW="${VARIANT}_cost${COST/./}"
DISCOUNTED=${DISCOUNTED:-bayes_correct_cost_g}   # a variant of training/dqn.py's VARIANTS with gamma > 0

# train_and_eval NAME ARGS...: `train policy` with ARGS into $POLICIES/NAME, then its seeds on the test paths into runs/eval_NAME
train_and_eval() {
  local name=$1; shift
  $SP train policy --data "$DATA/train" --val "$DATA/val" --classifier runs/classifier/final.pt \
    "$@" --seeds "$SEEDS" --out "$POLICIES/$name" --no-progress
  $SP eval --data "$DATA/test" --tune-on "$DATA/val" --bundle "$BUNDLE" \
    --seeds-policies "$(seeds "$name")" --methods ours --out "runs/eval_$name" --cache runs/eval_cache/int8
}

step "1/3 the default variant with run cost $COST"
train_and_eval "$LOW" --variant "$VARIANT" --run-cost "$COST"

step "2/3 the discounted variant"
train_and_eval "$DISCOUNTED" --variant "$DISCOUNTED"

step "3/3 the plot"
$PY scripts/plot_frontier.py --out "$RESULTS/frontier.png" "$RESULTS/results.json" runs/eval_cost04/results.json \
  "runs/eval_$LOW/results.json" "runs/eval_$DISCOUNTED/results.json"
step "done"

# Sourced by scripts/make_models.sh and scripts/make_gated.sh: the settings both pipelines
# share (each may be overridden from the environment) and `step NAME`, which prints the wall time
# of the step before it, so a full run says where its time went.
SP=.venv/bin/scenepolicy
PY=.venv/bin/python
PLACES=${PLACES:-../shared/data/places5}
DATA=${DATA:-data/homes}
SEEDS=${SEEDS:-5,10,15,20,25}
BUNDLE=${BUNDLE:-models/default}      # where the bundle goes
RESULTS=${RESULTS:-docs/results}      # where the evaluation tables and figures go
POLICIES=${POLICIES:-runs/policy}     # where the policy runs go
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
[ -d "$PLACES/train" ] || { echo "${0##*/}: $PLACES/train not found (set PLACES=/path/to/places5)" >&2; exit 2; }

seeds() { ls "$POLICIES/$1"/seed_*/best.pt | paste -sd, -; }  # a variant's seed checkpoints, comma-separated

T0=$(date +%s); TS=$T0
step() {
  local now; now=$(date +%s)
  echo "== ${0##*/}: ${1} ($(( now - TS )) s for the previous step, $(( now - T0 )) s in all)"; TS=$now
}

# Sourced by scripts/make_models.sh and scripts/make_gated.sh: the settings both pipelines
# share (each may be overridden from the environment) and `step NAME`, which prints the wall time
# of the step before it, so a full run says where its time went.
SP=.venv/bin/scenepolicy
PY=.venv/bin/python
# the photos: PLACES, else the folder scenepolicy.data.places names ($PLACES5, ../shared/data/places5, data/places5)
PLACES=${PLACES:-$($PY -c 'from scenepolicy.data.places import places_root; print(places_root())')}
DATA=${DATA:-data/homes}
SEEDS=${SEEDS:-5,10,15,20,25}
BUNDLE=${BUNDLE:-models/default}      # where the bundle goes
RESULTS=${RESULTS:-docs/results}      # where the evaluation tables and figures go
POLICIES=${POLICIES:-runs/policy}     # where the policy runs go
# the version of the bundle this run makes (Semantic Versioning; the service reports it): every
# rebuild gets its own, e.g. `make models BUNDLE_VERSION=2.1.0`
BUNDLE_VERSION=${BUNDLE_VERSION:-}
[ -n "$BUNDLE_VERSION" ] || { echo "${0##*/}: set BUNDLE_VERSION to the version of the bundle this run makes, e.g. make models BUNDLE_VERSION=2.1.0 (models/default/manifest.json has the current one)" >&2; exit 2; }
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
[ -d "$PLACES/train" ] || { echo "${0##*/}: no places5 photos at $PLACES/train: $($PY -c 'from scenepolicy.data.places import HOW_TO_GET; print(HOW_TO_GET)')" >&2; exit 2; }

seeds() { ls "$POLICIES/$1"/seed_*/best.pt | paste -sd, -; }  # a variant's seed checkpoints, comma-separated

T0=$(date +%s); TS=$T0
step() {
  local now; now=$(date +%s)
  echo "== ${0##*/}: ${1} ($(( now - TS )) s for the previous step, $(( now - T0 )) s in all)"; TS=$now
}

# Sourced by the scripts/ pipelines: `step NAME` prints the wall time of the step before it, so a
# full run says where its time went.
T0=$(date +%s); TS=$T0
step() {
  local now; now=$(date +%s)
  echo "== ${0##*/}: ${1} ($(( now - TS )) s for the previous step, $(( now - T0 )) s in all)"; TS=$now
}

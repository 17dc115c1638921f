#!/usr/bin/env bash
# The fleet of deploy/compose.yaml, run for real (`make fleet-test`):
#
#   bash scripts/fleet_test.sh [--replicas 3] [--robots 16] [--paths 3]
#
# 1. images: the service image with `make image` on the base of scripts/image_base.sh (or $BASE),
#    HAProxy and Redis from Debian's packages on the same base (deploy/haproxy, deploy/redis).
# 2. frames: one generated home (scenepolicy sim generate, cached in runs/cache/fleet/homes).
# 3. the stack (project scenepolicy-fleet-test-PID, balancer on a free loopback port, a random
#    API key in a mounted keys file) with 1 replica: scripts/fleet_load.py replays the robots'
#    paths through the balancer -> throughput with 1 replica.
# 4. scaled to N replicas: the same replay -> throughput with N replicas.
# 5. the same replay with faults: `docker kill` of one replica at 20% of the nodes, `docker start`
#    of it at 40%, `docker restart` of Redis at 65%. Checks: every node of every robot's walk in
#    its map once and in order (0 lost, 0 duplicated), no server error but the documented 503s
#    (store_unavailable, not_ready, robot_busy, session_limit from a replica; no_replica_ready from
#    the balancer), no session reported lost, all N replicas serving again after the faults.
# 6. Redis recreated without persistence (appendonly no, no snapshots) and restarted at 50% of the
#    same replay: the maps must show the loss (nodes lost > 0): what the append-only file buys,
#    and proof that the map check sees a loss.
# 7. Redis stopped: the replicas stay alive but turn not ready, and the balancer must answer 503
#    no_replica_ready (it routes nothing to them); Redis started: it must route again.
# Prints the figures, tears the stack down (volumes included). Exits non-zero on any failure.
set -euo pipefail
cd "$(dirname "$0")/.."
REPLICAS=3
ROBOTS=16
PATHS=3
while [ $# -gt 0 ]; do
  case "$1" in
    --replicas) REPLICAS=$2; shift 2;;
    --robots) ROBOTS=$2; shift 2;;
    --paths) PATHS=$2; shift 2;;
    *) echo "fleet_test.sh: unknown argument '$1' (use --replicas N, --robots N, --paths N)" >&2; exit 2;;
  esac
done
[ "$REPLICAS" -ge 2 ] || { echo "fleet_test.sh: --replicas must be at least 2 (one is killed)" >&2; exit 2; }
PY=${PY:-.venv/bin/python}
IMAGE=${FLEET_IMAGE:-scenepolicy-fleet:local}
HOMES=${FLEET_HOMES:-runs/cache/fleet/homes}
PROJECT=scenepolicy-fleet-test-$$
t_start=$(date +%s)
fail() { echo "fleet_test.sh: FAIL: $*" >&2; exit 1; }
step() { echo "== $*"; }
secs() { echo $(( $(date +%s) - $1 )); }

command -v docker >/dev/null || fail "docker not found: apt-get install -y docker.io, then start dockerd"
docker info >/dev/null 2>&1 || fail "the docker daemon does not answer: start it (dockerd as root)"
if docker compose version >/dev/null 2>&1; then COMPOSE=(docker compose)
elif command -v docker-compose >/dev/null; then COMPOSE=(docker-compose)
else fail "neither 'docker compose' nor docker-compose found: apt-get install -y docker-compose"; fi
[ -x "$PY" ] || fail "$PY not found: run make venv"
[ -f models/default/manifest.json ] || fail "models/default/manifest.json missing: the fleet serves models/default (make models)"

WORK=$(mktemp -d /tmp/scenepolicy-fleet.XXXXXX)
chmod 0755 "$WORK"
"$PY" -c "import secrets; print(secrets.token_hex(24), end='')" >"$WORK/key"
"$PY" -c "import json, sys; print(json.dumps({open(sys.argv[1]).read(): '*'}))" "$WORK/key" >"$WORK/keys.json"
chmod 0444 "$WORK/keys.json"   # the replicas run as uid 10001
PORT=$("$PY" -c "import socket; s = socket.socket(); s.bind(('127.0.0.1', 0)); print(s.getsockname()[1])")
URL=http://127.0.0.1:$PORT
export SCENEPOLICY_IMAGE=$IMAGE SCENEPOLICY_KEYS_FILE_HOST=$WORK/keys.json SCENEPOLICY_FLEET_BIND=127.0.0.1 \
       SCENEPOLICY_FLEET_PORT=$PORT SCENEPOLICY_REDIS_APPENDONLY=yes SCENEPOLICY_REDIS_SAVE=
compose() { "${COMPOSE[@]}" -p "$PROJECT" -f deploy/compose.yaml "$@"; }
cleanup() {
  rc=$?
  if [ -n "${stats_pid:-}" ]; then kill "$stats_pid" 2>/dev/null || true; fi  # a failed replay leaves the sampler running otherwise
  if [ "$rc" -ne 0 ] && [ -n "${STACK_UP:-}" ]; then
    echo "--- last log lines of the stack (the run failed) ---" >&2
    compose logs --tail 15 >&2 2>/dev/null || true
  fi
  [ -n "${STACK_UP:-}" ] && { compose down -v --remove-orphans -t 5 >/dev/null 2>&1 || true; }
  rm -rf "$WORK"
}
trap cleanup EXIT

# --- 1. images ---------------------------------------------------------------------------------
t0=$(date +%s)
if [ -n "${BASE:-}" ]; then base=$BASE
else base=$(bash scripts/image_base.sh) || fail "no base image (scripts/image_base.sh said why above)"; fi
export SCENEPOLICY_BASE=$base
DOCKER_BUILDKIT=0 make -s image BASE="$base" IMAGE="$IMAGE" >"$WORK/build.log" 2>&1 \
  || { tail -n 30 "$WORK/build.log" >&2; fail "make image failed (output above)"; }
for part in haproxy:scenepolicy-fleet-lb:local redis:scenepolicy-fleet-redis:local; do
  DOCKER_BUILDKIT=0 docker build -q --build-arg BASE="$base" -t "${part#*:}" "deploy/${part%%:*}" >"$WORK/build.log" 2>&1 \
    || { tail -n 30 "$WORK/build.log" >&2; fail "docker build of deploy/${part%%:*} failed (output above)"; }
done
echo "images ready in $(secs "$t0") s: $IMAGE, scenepolicy-fleet-lb:local, scenepolicy-fleet-redis:local (base $base)"

# --- 2. frames ---------------------------------------------------------------------------------
if [ ! -f "$HOMES/annotations.json" ] && ! ls "$HOMES"/*/annotations.json >/dev/null 2>&1; then
  step "rendering one home into $HOMES (scenepolicy sim generate)"
  .venv/bin/scenepolicy sim generate --homes 1 --seed 7 --points 40-60 --out "$HOMES" >"$WORK/sim.log" 2>&1 \
    || { tail -n 5 "$WORK/sim.log" >&2; fail "scenepolicy sim generate failed (above)"; }
fi

load() {  # load NAME REPLICAS [--fault ...]: replay, report in $WORK/NAME.json
  local name=$1 want=$2; shift 2
  timeout 600 "$PY" scripts/fleet_load.py --server "$URL" --data "$HOMES" --robots "$ROBOTS" --paths "$PATHS" \
      --api-key-file "$WORK/key" --robot-prefix "fleet-$name" --wait-replicas "$want" --wait 180 \
      --json "$WORK/$name.json" "$@" >/dev/null || fail "the $name replay did not complete (above)"
}
fig() { "$PY" -c "import json, sys; r = json.load(open(sys.argv[1])); print(eval(sys.argv[2], r))" "$WORK/$1.json" "$2"; }
throughput() {
  fig "$1" "f\"{nodes_done} nodes ({robots} robots) in {wall_s} s: {nodes_per_s} nodes/s, {requests_per_s} requests/s, latency p50 {latency_ms['p50']} ms, p90 {latency_ms['p90']} ms\""
}

echo "machine: $(nproc) cores, load average $(cut -d' ' -f1-3 /proc/loadavg) (other jobs share the CPU: the figures are for this load)"

# --- 3. one replica ----------------------------------------------------------------------------
t0=$(date +%s)
STACK_UP=1
compose up -d --scale api=1 >"$WORK/up.log" 2>&1 || { cat "$WORK/up.log" >&2; fail "docker compose up failed (above)"; }
step "stack $PROJECT up with 1 replica, balancer on $URL ($(secs "$t0") s)"
# docker stats of the replica while it serves the replay: what one replica needs (CPU, memory)
sample_stats() { while :; do docker stats --no-stream --format '{{.CPUPerc}} {{.MemUsage}}' "$@" >>"$WORK/stats.txt" 2>/dev/null || true; done; }
docker stats --no-stream --format '{{.MemUsage}}' "$(compose ps -q api)" >"$WORK/idle.txt" 2>/dev/null || true
sample_stats "$(compose ps -q api)" &
stats_pid=$!
load one 1
kill "$stats_pid" 2>/dev/null || true
wait "$stats_pid" 2>/dev/null || true
echo "1 replica:  $(throughput one)"
echo "  that is $(fig one "round(nodes_per_s * 2)") robots at one node every 2 s each, at saturation (16 robots sending back to back)"
"$PY" - "$WORK/stats.txt" "$WORK/idle.txt" <<'PYEOF'
import re, sys
def mib(s):
    m = re.match(r"([\d.]+)\s*([KMG]i?B)", s.strip())
    if not m:
        return None
    return float(m.group(1)) * {"KiB": 1 / 1024, "KB": 1 / 1024, "MiB": 1, "MB": 1, "GiB": 1024, "GB": 1024}[m.group(2)]
cpu, mem = [], []
for line in open(sys.argv[1]):
    parts = line.split(None, 1)
    if len(parts) == 2 and parts[0].endswith("%"):
        cpu.append(float(parts[0][:-1]))
        mem.append(mib(parts[1].split("/")[0]) or 0.0)
idle = [mib(line.split("/")[0]) for line in open(sys.argv[2]) if "/" in line]
if not cpu:
    sys.exit("fleet_test.sh: no docker stats samples of the replica")
cpu_s = sorted(cpu)
print(f"  replica under load (docker stats, {len(cpu)} samples): CPU median {cpu_s[len(cpu_s) // 2]:.0f}%, max {max(cpu):.0f}% "
      f"(100% = one core); memory max {max(mem):.0f} MiB (idle after start {idle[0]:.0f} MiB)" if idle and idle[0] else "")
PYEOF

# --- 4. N replicas -----------------------------------------------------------------------------
compose up -d --no-recreate --scale api="$REPLICAS" >"$WORK/up.log" 2>&1 || { cat "$WORK/up.log" >&2; fail "scaling to $REPLICAS replicas failed (above)"; }
load many "$REPLICAS"
echo "$REPLICAS replicas: $(throughput many)"

# --- 5. faults ---------------------------------------------------------------------------------
mapfile -t api_ids < <(compose ps -q api)
[ "${#api_ids[@]}" -eq "$REPLICAS" ] || fail "expected $REPLICAS api containers, found ${#api_ids[@]}"
victim=${api_ids[1]}
redis_id=$(compose ps -q redis)
[ "$(docker exec "$redis_id" redis-cli CONFIG GET appendonly | tail -n 1)" = yes ] || fail "Redis runs without appendonly"
step "replay with faults: docker kill $(docker inspect -f '{{.Name}}' "$victim" | tr -d /) at 20%, docker start at 40%, docker restart redis at 65%"
load faults "$REPLICAS" --fault "0.2=docker kill $victim" --fault "0.4=docker start $victim" \
     --fault "0.65=docker restart -t 10 $redis_id"
fig faults "'\n'.join(f\"  fault at {f['nodes_done']}/{nodes} nodes: {f['command'].split()[1]} -> rc {f['rc']} ({f['seconds']} s)\" for f in faults)"
echo "with faults: $(throughput faults)"
echo "  answers: $(fig faults "', '.join(f'{k} x{v}' for k, v in statuses.items())"); connection errors: $(fig faults "sum(transport_errors.values())"); retries: $(fig faults retries); idempotent replays: $(fig faults idempotent_replays)"
echo "  maps: lost $(fig faults lost), duplicated $(fig faults duplicated), unexpected $(fig faults unexpected), order ok: $(fig faults order_ok) (over $(fig faults robots) robots)"
echo "  replicas serving after the faults: $(fig faults "len(served_after_faults)") ($(fig faults "', '.join(f'{k} x{v}' for k, v in served_after_faults.items())")); robots served by more than one replica: $(fig faults robots_on_several_replicas) of $ROBOTS"
# HAProxy's log (option httplog): the connection counts end in the retries, '+' when redispatched to
# another replica: the requests the killed replica held when it died, answered by another one.
compose logs --no-color lb >"$WORK/lb.log" 2>&1 || true
"$PY" - "$WORK/lb.log" <<'PYEOF'
import re, sys
n = total = 0
for line in open(sys.argv[1], errors="replace"):
    m = re.search(r" \d+/\d+/\d+/\d+/(\+?)(\d+) \d+/\d+ \"", line)
    if m:
        total += 1
        n += bool(m.group(1)) or int(m.group(2)) > 0
print(f"  balancer: {n} of {total} requests logged so far were retried on another replica (retry-on/redispatch)")
PYEOF
bad=$(fig faults "'; '.join([f'{f[\"command\"]} exited {f[\"rc\"]}' for f in faults if f.get('rc') != 0 or 'skipped' in f]
  + [f'nodes lost: {lost}'] * bool(lost) + [f'nodes duplicated: {duplicated}'] * bool(duplicated)
  + [f'unexpected nodes: {unexpected}'] * bool(unexpected) + ['map order differs from the walk'] * (not order_ok)
  + [f'server errors other than 503: {server_errors}'] * bool(server_errors)
  + [f'undocumented 503s: {k}' for k in statuses if k.startswith('503') and k[4:] not in ('store_unavailable', 'store_outcome_unknown', 'not_ready', 'robot_busy', 'session_limit', 'no_replica_ready')]
  + [f'4xx answers: {k} x{v}' for k, v in statuses.items() if k[0] == '4']
  + [f'sessions reported lost: {reported_lost}'] * bool(reported_lost)
  + [f'only {len(served_after_faults)} of $REPLICAS replicas served after the faults'] * (len(served_after_faults) < $REPLICAS)
  + ['no robot was served by more than one replica: the sessions did not move'] * (robots_on_several_replicas < 1))")
[ -z "$bad" ] || fail "with faults: $bad"
[ "$(docker inspect -f '{{.State.Health.Status}}' "$victim")" = healthy ] || fail "the restarted replica is not healthy"

# --- 6. no persistence -------------------------------------------------------------------------
SCENEPOLICY_REDIS_APPENDONLY=no compose up -d --no-deps redis >"$WORK/up.log" 2>&1 \
  || { cat "$WORK/up.log" >&2; fail "recreating Redis without persistence failed (above)"; }
redis_id=$(compose ps -q redis)
[ "$(docker exec "$redis_id" redis-cli CONFIG GET appendonly | tail -n 1)" = no ] || fail "Redis still runs with appendonly"
step "Redis without persistence (appendonly no, no snapshots), restarted at 50% of the replay"
load nopersist "$REPLICAS" --fault "0.5=docker restart -t 10 $redis_id"
echo "without persistence: maps lost $(fig nopersist lost) nodes in $(fig nopersist robots_with_loss) of $(fig nopersist robots) robots (duplicated $(fig nopersist duplicated)); answers: $(fig nopersist "', '.join(f'{k} x{v}' for k, v in statuses.items())"); reported lost: $(fig nopersist "reported_lost or 'none'")"
[ "$(fig nopersist lost)" -gt 0 ] || fail "without persistence a Redis restart lost no node: the map check saw nothing (or Redis kept its data)"
[ "$(fig nopersist "len(server_errors)")" = 0 ] || fail "without persistence: server errors other than 503: $(fig nopersist server_errors)"

# --- 7. readiness drives the balancer ---------------------------------------------------------
step "Redis stopped: the replicas stay alive (/healthz) but not ready (/readyz), so the balancer routes nothing to them"
t_stop=$(date +%s)
docker stop -t 5 "$redis_id" >/dev/null
"$PY" - "$URL" "$WORK/key" 503 <<'PYEOF' || fail "the balancer kept routing to replicas that were not ready (above)"
import httpx, sys, time
url, key, want = sys.argv[1], open(sys.argv[2]).read(), int(sys.argv[3])
t0, seen = time.monotonic(), []
while True:
    try:
        r = httpx.get(url + "/v1/labels", headers={"X-API-Key": key}, timeout=5)
        code = r.json().get("error") if r.status_code != 200 else None
        seen.append(r.status_code)
        if (want == 503 and r.status_code == 503 and code == "no_replica_ready") or (want == 200 and r.status_code == 200):
            break
    except (httpx.HTTPError, ValueError):
        pass
    if time.monotonic() - t0 > 30:
        sys.exit(f"fleet_test.sh: GET /v1/labels through the balancer did not answer {want} within 30 s (saw {sorted(set(seen))})")
    time.sleep(0.2)
what = "503 no_replica_ready" if want == 503 else "200 again"
print(f"  the balancer answered {what} {time.monotonic() - t0:.1f} s later")
PYEOF
for id in $(compose ps -q api); do
  docker exec "$id" python -c "import urllib.request as u; u.urlopen('http://127.0.0.1:8000/healthz', timeout=3)" \
    || fail "replica $id is not alive (/healthz) while Redis is down"
done
echo "  all $REPLICAS replicas alive meanwhile (/healthz 200 inside each)"
docker start "$redis_id" >/dev/null
echo "  Redis started again after $(secs "$t_stop") s:"
"$PY" - "$URL" "$WORK/key" 200 <<'PYEOF' || fail "the balancer did not route again once Redis was back (above)"
import httpx, sys, time
url, key = sys.argv[1], open(sys.argv[2]).read()
t0 = time.monotonic()
while True:
    try:
        if httpx.get(url + "/v1/labels", headers={"X-API-Key": key}, timeout=5).status_code == 200:
            break
    except httpx.HTTPError:
        pass
    if time.monotonic() - t0 > 60:
        sys.exit("fleet_test.sh: GET /v1/labels through the balancer not 200 within 60 s of Redis starting")
    time.sleep(0.2)
print(f"  the balancer answered 200 again {time.monotonic() - t0:.1f} s later")
PYEOF

echo "load average at the end: $(cut -d' ' -f1-3 /proc/loadavg)"
echo "fleet-test passed: $REPLICAS replicas, $ROBOTS robots: 0 nodes lost or duplicated across the replica kill and the Redis restart; total $(secs "$t_start") s"

# A scenepolicy fleet on one Docker host: N service replicas behind HAProxy, sessions in one Redis
# with append-only persistence on a named volume. `make fleet-test` (scripts/fleet_test.sh) runs it
# for real; README.md "Fleet" says when to use it.
#
#   make image IMAGE=scenepolicy-fleet:local     # the service image (BASE=... without a registry)
#   SCENEPOLICY_KEYS_FILE_HOST=/etc/scenepolicy/keys.json \
#     docker-compose -p scenepolicy-fleet -f deploy/compose.yaml up -d --scale api=3
#
# (`docker compose` v2 reads the same file; `deploy.replicas` below is what v2 and v1 with
# --compatibility start when no --scale is given.)
#
# Mounted, not baked in: the API keys (a keys file, `{"key": ["robot-*"], ...}`, see service/README.md;
# readable by uid 10001 in the container, e.g. mode 0444) and the bundle folder (the whole folder,
# read-only). The balancer publishes on 127.0.0.1:8080 by default; set SCENEPOLICY_FLEET_BIND=0.0.0.0
# to serve robots on the network.
#
# No session affinity: any replica answers any robot (all state is in Redis, updates are atomic
# under a per-robot lock). HAProxy routes only to replicas whose /readyz answers 200, so a replica
# that is starting, warming up or cut off from Redis gets no robot; with none ready the balancer
# answers 503 no_replica_ready (Retry-After: 1), which clients retry like the service's own 503s.
#
# Settings (environment of docker-compose, all optional):
#   SCENEPOLICY_IMAGE            service image (default scenepolicy-fleet:local)
#   SCENEPOLICY_BASE             base of the balancer and Redis images (default the local Debian base
#                                of scripts/image_base.sh)
#   SCENEPOLICY_KEYS_FILE_HOST   the keys file on the host (default deploy/keys.json, git-ignored)
#   SCENEPOLICY_BUNDLE_HOST      the bundle folder on the host (default models/default)
#   SCENEPOLICY_REPLICAS         replicas without --scale (default 3)
#   SCENEPOLICY_FLEET_BIND / SCENEPOLICY_FLEET_PORT   where the balancer listens (127.0.0.1:8080)
#   SCENEPOLICY_REDIS_MAXMEMORY  Redis's memory limit (default 768mb); at it, writes are refused
#   SCENEPOLICY_REDIS_APPENDONLY yes (default) | no (no persistence: a Redis restart loses every
#                                session); SCENEPOLICY_REDIS_SAVE RDB snapshot points besides the
#                                append-only file, e.g. "3600 1" (default none)

services:
  redis:
    image: scenepolicy-fleet-redis:local
    build:
      context: ./redis
      args:
        BASE: ${SCENEPOLICY_BASE:-scenepolicy-base:bookworm-amd64}
    # Append-only file, fsync once a second (a clean restart loses nothing; a host crash at most
    # about a second of updates), rewritten as it grows; in the redis-data volume. No RDB
    # snapshots unless SCENEPOLICY_REDIS_SAVE sets them. Full at maxmemory, Redis refuses writes
    # (noeviction: the service answers 503 store_unavailable) instead of evicting session keys;
    # the service refuses to start on an evicting policy.
    command:
      - --dir
      - /data
      - --bind
      - 0.0.0.0
      - --protected-mode
      - "no"
      - --appendonly
      - ${SCENEPOLICY_REDIS_APPENDONLY:-yes}
      - --appendfsync
      - everysec
      - --save
      - ${SCENEPOLICY_REDIS_SAVE:-}
      - --maxmemory
      - ${SCENEPOLICY_REDIS_MAXMEMORY:-768mb}
      - --maxmemory-policy
      - noeviction
    volumes:
      - redis-data:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 2s
      retries: 3
    restart: unless-stopped

  api:
    image: ${SCENEPOLICY_IMAGE:-scenepolicy-fleet:local}
    environment:
      SCENEPOLICY_STORE: redis://redis:6379/0
      SCENEPOLICY_BUNDLE: /models/default
      SCENEPOLICY_KEYS_FILE: /run/secrets/scenepolicy_keys
      SCENEPOLICY_HOST: 0.0.0.0
      SCENEPOLICY_PORT: "8000"
      # one ONNX Runtime thread per inference, cores // 1 inferences at once per replica
      SCENEPOLICY_THREADS: "1"
      OMP_NUM_THREADS: "1"
      # a replica killed while it holds a robot's lock frees it after 10 s (requests take < 1 s)
      SCENEPOLICY_LOCK_LEASE_S: "10"
    secrets:
      - scenepolicy_keys
    volumes:
      - ${SCENEPOLICY_BUNDLE_HOST:-../models/default}:/models/default:ro
    read_only: true
    tmpfs:
      - /tmp
    depends_on:
      - redis
    # the image's HEALTHCHECK asks /readyz (service/healthcheck.py); the balancer checks /readyz itself
    healthcheck:
      test: ["CMD", "python", "-m", "scenepolicy.service.healthcheck"]
      interval: 5s
      timeout: 4s
      retries: 3
      start_period: 120s
    stop_grace_period: 10s
    restart: unless-stopped
    deploy:
      replicas: ${SCENEPOLICY_REPLICAS:-3}

  lb:
    image: scenepolicy-fleet-lb:local
    build:
      context: ./haproxy
      args:
        BASE: ${SCENEPOLICY_BASE:-scenepolicy-base:bookworm-amd64}
    volumes:
      - ./haproxy/haproxy.cfg:/etc/haproxy/haproxy.cfg:ro
      - ./haproxy/errors-json:/etc/haproxy/errors-json:ro
    ports:
      - ${SCENEPOLICY_FLEET_BIND:-127.0.0.1}:${SCENEPOLICY_FLEET_PORT:-8080}:8080
    depends_on:
      - api
    healthcheck:
      test: ["CMD", "bash", "-c", "exec 3<>/dev/tcp/127.0.0.1/8080 && printf 'GET /lb-healthz HTTP/1.0\\r\\n\\r\\n' >&3 && grep -q 200 <&3"]
      interval: 5s
      timeout: 2s
      retries: 3
    restart: unless-stopped

  # The monitoring profile (optional; `--profile monitoring` or COMPOSE_PROFILES=monitoring): Prometheus
  # scrapes every api replica's /metrics, Grafana shows deploy/grafana/scenepolicy.json, both on
  # loopback (SCENEPOLICY_PROMETHEUS_PORT 9090, SCENEPOLICY_GRAFANA_PORT 3000; Grafana's admin password
  # SCENEPOLICY_GRAFANA_PASSWORD, default admin). Their images come from their projects' registry,
  # pinned below (SCENEPOLICY_PROMETHEUS_IMAGE / SCENEPOLICY_GRAFANA_IMAGE for a mirror).
  prometheus:
    image: ${SCENEPOLICY_PROMETHEUS_IMAGE:-prom/prometheus:v2.53.2}
    profiles: [monitoring]
    command:
      - --config.file=/etc/prometheus/prometheus.yml
      - --storage.tsdb.path=/prometheus
      - --storage.tsdb.retention.time=15d
    volumes:
      - ./prometheus/prometheus.yml:/etc/prometheus/prometheus.yml:ro
      - prometheus-data:/prometheus
    ports:
      - 127.0.0.1:${SCENEPOLICY_PROMETHEUS_PORT:-9090}:9090
    depends_on:
      - api
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:9090/-/ready"]
      interval: 10s
      timeout: 3s
      retries: 3
    restart: unless-stopped

  grafana:
    image: ${SCENEPOLICY_GRAFANA_IMAGE:-grafana/grafana:11.2.0}
    profiles: [monitoring]
    environment:
      GF_SECURITY_ADMIN_PASSWORD: ${SCENEPOLICY_GRAFANA_PASSWORD:-admin}
      GF_USERS_ALLOW_SIGN_UP: "false"
      GF_ANALYTICS_REPORTING_ENABLED: "false"
      GF_ANALYTICS_CHECK_FOR_UPDATES: "false"
      GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH: /etc/grafana/dashboards/scenepolicy.json
    volumes:
      - ./grafana/provisioning:/etc/grafana/provisioning:ro
      - ./grafana/scenepolicy.json:/etc/grafana/dashboards/scenepolicy.json:ro
      - grafana-data:/var/lib/grafana
    ports:
      - 127.0.0.1:${SCENEPOLICY_GRAFANA_PORT:-3000}:3000
    depends_on:
      - prometheus
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:3000/api/health"]
      interval: 10s
      timeout: 3s
      retries: 3
    restart: unless-stopped

secrets:
  scenepolicy_keys:
    file: ${SCENEPOLICY_KEYS_FILE_HOST:-./keys.json}

volumes:
  redis-data:
  prometheus-data:
  grafana-data:

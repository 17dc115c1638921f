"""Service settings, declared once here: each field is a ``SCENEPOLICY_*`` environment variable
(pydantic-settings) and a flag of ``scenepolicy serve`` (``service/cli.py`` generates the flags
from these fields: name, type, default, and the description as help), e.g.
``--max-body-bytes`` / ``SCENEPOLICY_MAX_BODY_BYTES``, ``--store redis://localhost:6379/0``,
``SCENEPOLICY_API_KEYS='["k1","k2"]'``. A new setting is one field here."""

from __future__ import annotations

import ipaddress
from pathlib import Path

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

MB = 1024 * 1024


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="SCENEPOLICY_", extra="ignore")

    bundle: Path = Field(Path("models/default"), description="bundle folder written by scenepolicy export")
    host: str = Field("127.0.0.1", description="listen address (0.0.0.0: every interface; then set API keys)")
    port: int = Field(8000, ge=0, le=65535, description="listen port")
    workers: int = Field(1, ge=1, description="uvicorn worker processes (more than one needs a redis store)")
    store: str = Field("memory", description="'memory' (one process), a redis:// / rediss:// / unix:// URL, or a Redis "
                                             "Cluster's rediscluster://HOST:PORT[,HOST:PORT...] (redisclusters:// with TLS)")
    store_prefix: str = Field("scenepolicy:", description="prefix of every Redis key")
    threads: int = Field(1, ge=1, le=256, description="ONNX Runtime intra-op threads per session (spinning off)")
    max_concurrent_inference: int = Field(0, ge=0, description="inference calls at once per process; 0 = cores // threads")
    max_concurrent_decode: int = Field(0, ge=0, description="image decodes at once per process; 0 = the CPUs of the cgroup's "
                                                            "quota, lowered to what its memory limit holds (service/limits.py)")
    max_frames_in_progress: int = Field(0, ge=0, description="frame requests running on threads at once per process; the "
                                                             "others wait on the event loop in a fair queue (by API key, "
                                                             "mid-turn first, robot); 0 = twice the decode and inference slots")
    max_jpeg_scans: int = Field(32, ge=1, le=1000, description="JPEG scans accepted (a camera's progressive JPEG has about 10); "
                                                              "more are refused before decoding (image_too_complex)")
    max_body_bytes_in_flight: int = Field(48 * MB, ge=1024, description="bytes of request bodies held at once by the "
                                                                        "requests in progress (read or being read); past it "
                                                                        "503 bodies_over_budget with Retry-After")
    providers: list[str] | None = Field(
        None, description="ONNX Runtime execution providers in order of preference; none: TensorRT, CUDA, CPU, keeping those the machine has"
    )
    trt_cache_dir: Path | None = Field(None, description="TensorRT engine cache folder; none: <bundle>/trt_cache")
    api_keys: list[str] = Field(default_factory=list, description="API keys allowed to use every robot id")
    keys_file: Path | None = Field(None, description="JSON file {key: [robot ids or fnmatch patterns] | '*'}")
    ttl_s: float = Field(3600.0, gt=0, description="idle session lifetime in seconds")
    tombstone_s: float = Field(7 * 24 * 3600.0, ge=0, description="how long an expired session answers session_expired")
    max_sessions: int = Field(10_000, ge=1, description="live sessions; past it a new robot gets 503 + Retry-After")
    retry_after_s: int = Field(30, ge=1, description="Retry-After of a 503 for a full store")
    max_body_bytes: int = Field(8 * MB, ge=1024, description="request body limit, enforced before reading")
    max_connections: int = Field(
        1000, ge=1, description="open HTTP connections per process; past it the longest idle one is closed, or the "
                                "new one refused with 503 too_many_connections when all are busy (lowered to fit ulimit -n)")
    idle_timeout_s: float = Field(5.0, gt=0, description="a connection with no request in progress (before the first, "
                                                         "between keep-alive requests) is closed after this long")
    header_timeout_s: float = Field(10.0, gt=0, description="a request's line and headers must arrive within this long "
                                                            "of their first byte, else 408 and the connection closes")
    body_timeout_s: float = Field(30.0, gt=0, description="a request's body must arrive within this long after its "
                                                          "headers, else 408, the bytes so far dropped, the connection closed")
    send_timeout_s: float = Field(10.0, gt=0, description="an answer the client does not read within this long (the "
                                                          "socket's buffers full) closes its connection")
    public_docs: bool = Field(False, description="with API keys set, serve /docs, /redoc and /openapi.json without a key")
    metrics_key: str | None = Field(None, description="with API keys set, a key for GET /metrics alone (a scraper's); any API "
                                                       "key also reads it")
    max_concurrent_svg: int = Field(1, ge=1, description="map.svg renders at once per process; more wait (cached per map version)")
    max_width: int = Field(4096, ge=1, description="widest image accepted, pixels")
    max_height: int = Field(4096, ge=1, description="tallest image accepted, pixels")
    unknown_below: float = Field(0.0, ge=0.0, le=1.0, description="label a node 'unknown' when its score (the top "
                                 "probability, calibrated in retargeted bundles) is below this; a robot's unknown_below overrides "
                                 "it; 0 = off")
    max_map_nodes: int = Field(5000, ge=10, description="nodes kept in a robot's map (oldest dropped first)")
    max_stored_answers: int = Field(64, ge=1, description="recent answers kept per robot for idempotent retries")
    max_sessions_per_key: int = Field(0, ge=0, description="live sessions one API key may hold; 0 = max_sessions / number of keys")
    lock_timeout_s: float = Field(2.0, gt=0, description="how long a request waits for its robot's lock (less than a client's timeout)")
    lock_lease_s: float = Field(3.0, gt=0, description="Redis lock lease, renewed by the holder; a crashed holder frees it after this")
    max_lock_waiters: int = Field(24, ge=1, description="requests of a process waiting for busy robots at once; more get robot_busy")
    max_lock_waiters_per_robot: int = Field(8, ge=1, description="requests waiting for one busy robot at once; more get robot_busy")
    redis_socket_timeout_s: float = Field(0.5, gt=0, description="Redis socket timeout in seconds (an outage answers 503 within about a second)")
    redis_retries: int = Field(1, ge=0, le=5, description="quick retries of a Redis command that timed out")
    allow_evicting_redis: bool = Field(
        False, description="start even when Redis's maxmemory-policy is not noeviction: an evicting Redis drops "
                           "session keys, and the robots it hits get session_lost")
    bench_endpoints: bool = Field(False, description="mount /v1/bench/...: the frame routes' parsing with a fixed answer and no model "
                                                     "work, for measuring the HTTP limit (bench/service_load.py); off in production")
    ui: bool = Field(True, description="serve the fleet page at /ui: the robots this key may use and their maps, live "
                                       "(keyed like every route when keys are set)")
    fleet_read_share: float = Field(0.25, gt=0, le=1, description="share of a process's time the fleet reads (GET /v1/robots, "
                                                                 ".../map/nodes: the fleet page's polls) may take; past it they wait")
    log_level: str = Field("info", description="debug, info, warning or error")

    @field_validator("api_keys")
    @classmethod
    def _keys(cls, v: list[str]) -> list[str]:
        for k in v:
            if len(k) < 8 or k != k.strip():
                raise ValueError(f"API key {k[:2]!r}... must be at least 8 characters without surrounding spaces")
        return v

    @field_validator("metrics_key")
    @classmethod
    def _metrics_key(cls, v: str | None) -> str | None:
        if v is not None and (len(v) < 8 or v != v.strip()):
            raise ValueError("the metrics key must be at least 8 characters without surrounding spaces")
        return v

    @field_validator("store")
    @classmethod
    def _store(cls, v: str) -> str:
        if v.startswith(("rediscluster://", "redisclusters://")):
            from scenepolicy.service.store.cluster_store import cluster_nodes

            cluster_nodes(v)  # a ValueError names the part that is not HOST:PORT
            return v
        if v != "memory" and not v.startswith(("redis://", "rediss://", "unix://")):
            raise ValueError("store must be 'memory', a redis://, rediss:// or unix:// URL, or "
                             "rediscluster://HOST:PORT[,HOST:PORT...]")
        return v

    @property
    def uses_redis(self) -> bool:
        return self.store != "memory"

    def host_is_loopback(self) -> bool:
        if self.host in ("localhost",):
            return True
        try:
            return ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            return False

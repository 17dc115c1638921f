"""Prometheus metrics, one registry per app (so several apps in one test process do not clash).

With ``--workers N`` each worker process keeps its own counters; scrape each replica, or run
one worker per container.
"""

from __future__ import annotations

import math

from prometheus_client import CONTENT_TYPE_LATEST, CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from prometheus_client.core import CounterMetricFamily

STAGE_BUCKETS = (0.001, 0.0025, 0.005, 0.01, 0.02, 0.04, 0.08, 0.16, 0.32, 0.64, 1.28, 2.56, 5.0)
# the label values of a request's method: a closed set, whatever method strings clients send
METHODS = frozenset({"GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS"})


# why the connection guards (``service.protocol``) closed a connection -> the metric's reason label
CLOSE_REASONS = {"idle": "idle", "header timeout": "header_timeout", "body timeout": "body_timeout",
                 "idle, over the connection cap": "evicted_over_cap", "refused, over the connection cap": "refused_over_cap"}


class ConnectionsClosed:
    """``scenepolicy_connections_closed_total{reason}``: the protocol's closings of this process, every
    reason always present (0 until one happens)."""

    def collect(self):
        from scenepolicy.service.protocol import CLOSINGS

        c = CounterMetricFamily("scenepolicy_connections_closed", "connections the server closed, by reason (idle, "
                                "header_timeout, body_timeout; evicted_over_cap and refused_over_cap at max_connections)",
                                labels=["reason"])
        for why, reason in CLOSE_REASONS.items():
            c.add_metric([reason], CLOSINGS.totals.get(why, 0))
        yield c


def method_label(method: str) -> str:
    return method if method in METHODS else "other"


class Metrics:
    content_type = CONTENT_TYPE_LATEST

    def __init__(self):
        self.registry = r = CollectorRegistry()
        self.requests = Counter("scenepolicy_requests", "HTTP requests by route template, method and status",
                                ["route", "method", "status"], registry=r)
        self.request_seconds = Histogram("scenepolicy_request_seconds", "HTTP request latency by route",
                                         ["route"], buckets=STAGE_BUCKETS, registry=r)
        self.decisions = Counter("scenepolicy_decisions", "node decisions by kind (inherit, recognize, rotate, abandoned)",
                                 ["decision"], registry=r)
        self.classifier_runs = Counter("scenepolicy_classifier_runs", "classifier runs", registry=r)
        self.stage_seconds = Histogram("scenepolicy_stage_seconds", "latency of a stage (queued, decode, gate, classifier, policy, store)",
                                       ["stage"], buckets=STAGE_BUCKETS, registry=r)
        self.errors = Counter("scenepolicy_errors", "error answers by code", ["code"], registry=r)
        self.evictions = Counter("scenepolicy_session_evictions", "sessions expired after the idle TTL", registry=r)
        self.store_lost = Counter("scenepolicy_store_data_lost", "times the session store was found empty (lost its data)",
                                  registry=r)
        self.replays = Counter("scenepolicy_idempotent_replays", "repeated requests answered from the stored answer", registry=r)
        self.active_sessions = Gauge("scenepolicy_active_sessions", "live sessions in the store", registry=r)
        self.ready = Gauge("scenepolicy_ready", "1 when the bundle is loaded and warmed up", registry=r)
        r.register(ConnectionsClosed())
        self._count_fn = None

    def watch_sessions(self, count_fn) -> None:
        def safe() -> float:
            try:
                return float(count_fn())
            except Exception:
                return math.nan
        self.active_sessions.set_function(safe)

    def watch_slots(self, slots: dict) -> None:
        """Per kind of slot (frames: the fair queue in front of the threads; decode; inference):
        places taken in all, waiters whose client went away, requests waiting now."""
        if not hasattr(self, "_slot_gauges"):
            r = self.registry
            self._slot_gauges = (
                Gauge("scenepolicy_slots_granted", "slots taken since start, by kind", ["slots"], registry=r),
                Gauge("scenepolicy_slots_abandoned", "requests that left a slot's queue because their client went away",
                      ["slots"], registry=r),
                Gauge("scenepolicy_slots_waiting", "requests waiting for a slot now", ["slots"], registry=r))
        granted, abandoned, waiting = self._slot_gauges
        for name, s in slots.items():
            granted.labels(name).set_function(lambda s=s: s.granted)
            abandoned.labels(name).set_function(lambda s=s: s.abandoned)
            waiting.labels(name).set_function(lambda s=s: len(s.waiting))

    def observe_stages(self, timings_ms: dict) -> None:
        for stage, ms in timings_ms.items():
            if stage != "total" and ms:
                self.stage_seconds.labels(stage).observe(ms / 1000.0)

    def render(self) -> bytes:
        return generate_latest(self.registry)

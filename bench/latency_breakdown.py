"""Request latency by kind and by stage: where the tail of a load run goes.

Each answered request is one sample: its kind (``first_node`` of a path, ``continuing_node``,
``view``), its latency at the client, and its answer's ``timings_ms`` (whatever stages the service
reports: decode, gate, classifier, policy, store, queued...; ``total`` is the time inside the
service's node code). Two parts of a request are in no stage: ``in_app_other`` (``total`` less the
named stages) and ``outside_app`` (the client's latency less ``total``: HTTP, parsing, the event
loop and the thread hand-off, queueing before the node code, and the client itself)."""

from __future__ import annotations

import threading

import numpy as np

KINDS = ("first_node", "continuing_node", "view")


def kind_of(route: str, answer: dict) -> str:
    """``route`` "node" or "view" and its answer -> the sample's kind."""
    if route == "view":
        return "view"
    return "first_node" if answer.get("first_node") else "continuing_node"


class Samples:
    """The answered requests of a run (thread-safe ``add``)."""

    def __init__(self):
        self.lock = threading.Lock()
        self.rows: list[tuple[str, float, dict]] = []

    def add(self, route: str, client_ms: float, answer: dict) -> None:
        timings = answer.get("timings_ms") or {}
        with self.lock:
            self.rows.append((kind_of(route, answer), client_ms, {k: float(v) for k, v in timings.items() if v is not None}))


def _parts(client_ms: float, timings: dict) -> dict[str, float]:
    stages = {k: v for k, v in timings.items() if k != "total"}
    total = timings.get("total", 0.0)
    return {**stages, "in_app_other": max(total - sum(stages.values()), 0.0), "outside_app": client_ms - total}


def _pcts(xs) -> dict[str, float]:
    return {"p50": float(np.percentile(xs, 50)), "p99": float(np.percentile(xs, 99))}


def summarise(rows: list[tuple[str, float, dict]]) -> dict:
    """Per kind (and over all): requests, client p50/p99, each part's p50/p99, and the mean parts of
    the requests at or above the client p99 (``at_p99``: what the tail is made of)."""
    out = {}
    for kind in (*KINDS, "all"):
        mine = [(ms, _parts(ms, t)) for k, ms, t in rows if kind in ("all", k)]
        if not mine:
            continue
        client = [ms for ms, _ in mine]
        names = sorted({name for _, parts in mine for name in parts})
        p99 = float(np.percentile(client, 99))
        tail = [parts for ms, parts in mine if ms >= p99]
        out[kind] = {"n": len(mine), "client_ms": _pcts(client),
                     "parts_ms": {name: _pcts([parts.get(name, 0.0) for _, parts in mine]) for name in names},
                     "at_p99_mean_ms": {name: float(np.mean([parts.get(name, 0.0) for parts in tail])) for name in names}}
    return out


def table(summary: dict) -> list[str]:
    """Markdown rows: one per kind, client p50/p99, then each part's p50/p99."""
    names = sorted({n for s in summary.values() for n in s["parts_ms"]}, key=lambda n: (n in ("in_app_other", "outside_app"), n))
    lines = ["| kind | requests | client p50 / p99 ms | " + " | ".join(f"{n} p50 / p99" for n in names) + " |",
             "|---" * (3 + len(names)) + "|"]
    for kind, s in summary.items():
        cells = [f"{s['parts_ms'][n]['p50']:.1f} / {s['parts_ms'][n]['p99']:.1f}" if n in s["parts_ms"] else "-" for n in names]
        lines.append(f"| {kind} | {s['n']} | {s['client_ms']['p50']:.1f} / {s['client_ms']['p99']:.1f} | " + " | ".join(cells) + " |")
    return lines

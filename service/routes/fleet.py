"""The fleet: ``GET /v1/robots`` (the robots the caller's key may use, each summed up, a page at a
time), ``GET /v1/robots/{robot_id}/map/nodes`` (a map's nodes after a node index, a page at a time:
what a viewer polls to follow a map as it grows) and the fleet page ``GET /ui`` that shows both
(``--no-ui`` / ``SCENEPOLICY_UI=false`` leaves it out).

Bounded so that many robots or big maps cannot stall the service:

- a page holds at most ``MAX_ROBOTS_PAGE`` robots or ``MAX_NODES_PAGE`` nodes;
- the work runs in threads of its own (``READ_THREADS`` at once per process; more requests wait on
  the event loop), never in the threads that answer robots' frames, and takes at most
  ``fleet_read_share`` of the process's time (``Pacer``: past it reads wait their turn, and past 64
  waiting they get 503 ``fleet_busy``);
- a robot's summary is kept per process and brought up to date from the map records added since
  it was made (the first found by bisection on the node index), at most ``RECORDS_PER_READ`` per
  listing (a summary still counting says ``complete: false``; the next listing goes on), so a
  listing re-reads only what changed; a node page finds its first node the same way.

The summary counts the labels and decisions of the session's nodes (past ``max_map_nodes``, the
nodes the map dropped before this process first listed the robot are not in it) and the answer
times of the robot's stored answers (``max_stored_answers``, the most recent ones).

The page is one HTML document with its script and style inlined (``service/static/ui.*``, shipped
in the package): no build step, no other host. When the server has keys, ``/ui`` takes the key as
every route does, or as ``?key=`` (the page then sends it as ``X-API-Key`` and drops it from the
address bar)."""

from __future__ import annotations

import base64
import bisect
import functools
import hashlib
import json
import math
import threading
import time
from collections import Counter, OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import anyio
from fastapi import APIRouter, Depends, FastAPI, Query, Request, Security
from fastapi.responses import HTMLResponse
from pydantic import BaseModel, Field

from scenepolicy.service.auth import Auth, Grant
from scenepolicy.service.core import ServiceCore
from scenepolicy.service.deps import api_key, authenticated, authorised_robot, get_core
from scenepolicy.service.node_step import damaged
from scenepolicy.service.schemas import COMMON_ERRORS, ID_PATTERN, ApiError, PendingInfo, error_responses
from scenepolicy.service.stored_answers import split_record

MAX_ROBOTS_PAGE = 200
MAX_NODES_PAGE = 2000
RECORDS_PER_READ = 20_000  # map records one listing parses at most to bring its summaries up to date
READ_THREADS = 2
SUMMARY_CACHE = 20_000  # robots' summaries kept per process (least recently listed dropped first)
STATIC = Path(__file__).resolve().parent.parent / "static"
DECISIONS = ("inherit", "recognize", "rotate")

router = APIRouter(tags=["fleet"])
ui_router = APIRouter(include_in_schema=False)

Core = Annotated[ServiceCore, Depends(get_core)]


# ---- answers ------------------------------------------------------------------------------------------
class AnswerTimes(BaseModel):
    p50: float | None = Field(description="median total answer time, ms (null: no stored answer)")
    p99: float | None = Field(description="99th percentile of the total answer time, ms")
    n: int = Field(description="stored answers these come from (the robot's most recent ones)")


class RobotSummary(BaseModel):
    robot_id: str
    session_id: str | None
    nodes: int = Field(description="nodes in the map now")
    node_count: int = Field(description="nodes the session has seen (labelled or pending)")
    dropped_nodes: int = Field(description="oldest nodes dropped past max_map_nodes")
    paths: int = Field(description="paths of the session")
    created_at: float = Field(description="unix time the session started")
    last_seen: float = Field(description="unix time of the robot's last node or view")
    pending: str | None = Field(description="the node awaiting its view, if one does")
    labels: dict[str, int] = Field(description="nodes per label")
    decisions: dict[str, int] = Field(description="nodes per decision: inherit, recognize, rotate")
    unknown: int = Field(description="nodes labelled unknown (below the robot's confidence threshold)")
    answer_ms: AnswerTimes
    complete: bool = Field(description="false while the counts are still being brought up to date (a big map "
                                       "listed for the first time): a later listing goes on")

    model_config = {"json_schema_extra": {"examples": [{
        "robot_id": "robot-1", "session_id": "5f0c2a9e1b7d4c3a", "nodes": 42, "node_count": 43, "dropped_nodes": 0,
        "paths": 3, "created_at": 1766660400.0, "last_seen": 1766660461.5, "pending": "n43",
        "labels": {"kitchen": 20, "living_room": 22}, "decisions": {"inherit": 30, "recognize": 3, "rotate": 9},
        "unknown": 0, "answer_ms": {"p50": 11.2, "p99": 40.8, "n": 51}, "complete": True}]}}


class RobotsPage(BaseModel):
    robots: list[RobotSummary] = Field(description="robots in id order, those after `after`")
    total: int = Field(description="live robots this key may use")
    next: str | None = Field(description="`after` for the next page; null on the last one")
    limit: int


class MapNodesPage(BaseModel):
    robot_id: str
    session_id: str | None
    labels: list[str]
    nodes: list[dict[str, Any]] = Field(description="nodes with an index above `after_index`, oldest first, as in "
                                                    "`GET /v1/robots/{robot_id}/map`; recent ones carry `timings_ms` "
                                                    "(`initial` and `view`: the answers' stage times)")
    edges: list[dict[str, Any]] = Field(description="the edges that reach these nodes")
    pending: PendingInfo | None
    first_index: int | None = Field(description="index of the map's oldest node")
    last_index: int | None = Field(description="index of the map's newest node")
    nodes_in_map: int
    dropped_nodes: int
    more: bool = Field(description="more nodes follow this page: ask again with `after_index` = the last index here")
    updated_at: float


ROBOTS_ERRORS = error_responses(*COMMON_ERRORS, "invalid_parameter", "fleet_busy")
NODES_ERRORS = error_responses(*COMMON_ERRORS, "invalid_parameter", "invalid_robot_id", "unknown_robot",
                               "session_expired", "session_lost", "fleet_busy")


# ---- the reads ----------------------------------------------------------------------------------------
def _percentile(values: list[float], q: float) -> float | None:
    if not values:
        return None
    v = sorted(values)
    return round(v[min(len(v) - 1, max(0, math.ceil(q * len(v)) - 1))], 3)


def _is_unknown(node: dict) -> bool:
    return node.get("label") == "unknown" or node.get("unknown") is True


def _state_fields(blob: bytes) -> tuple[dict, Any]:
    """(the state record's fields but its answers, the answers: ``StoredAnswers`` or a list of pairs)."""
    split = split_record(blob)
    if split is not None:
        return split
    d = json.loads(blob)
    return d, dict((k, v) for k, v in d.get("answers") or ())


def _index(record: bytes) -> int:
    return int(json.loads(record)["node"]["index"])


def _first_after(records: list[bytes], index: int) -> int:
    """The position of the first record whose node index is above ``index`` (indices grow along the
    records), by bisection."""
    lo, hi = 0, len(records)
    while lo < hi:
        mid = (lo + hi) // 2
        if _index(records[mid]) <= index:
            lo = mid + 1
        else:
            hi = mid
    return lo


@dataclass
class _Tally:
    session_id: str | None
    updated_at: float = -1.0
    last_index: int = -1
    labels: Counter = field(default_factory=Counter)
    decisions: Counter = field(default_factory=Counter)
    unknown: int = 0
    summary: dict | None = None


class Fleet:
    """The reads behind the routes, with the summaries kept per robot."""

    def __init__(self, core: ServiceCore):
        self.core = core
        self._tallies: OrderedDict[str, _Tally] = OrderedDict()
        self._guard = threading.Lock()

    def _snapshot(self, robot_id: str):
        snap = self.core.store.snapshot(robot_id)
        if snap.damage is not None:
            raise ApiError("session_lost", damaged(robot_id, snap.damage))
        return snap

    def _legacy_records(self, snap) -> list[bytes]:
        """A state of the older layout keeps its map inside: its nodes as records."""
        d = json.loads(snap.blob)
        edges = {e["target"]: e for e in d.get("edges", ())}
        return [json.dumps({"node": n, "edge": edges.get(n["node_id"])}).encode() for n in d.get("nodes", ())]

    def summary(self, robot_id: str, budget: int = 10**9) -> tuple[dict | None, int]:
        """The robot's summary (None when it has no readable session: ended, expired, damaged) and
        how many map records it parsed: at most ``budget`` besides a bisection's few (the summary
        says ``complete: false`` until a later read has counted the rest)."""
        try:
            snap = self._snapshot(robot_id)
        except ApiError:
            return None, 0
        if snap.blob is None:
            return None, 0
        fields, answers = _state_fields(snap.blob)
        records = self._legacy_records(snap) if snap.legacy else snap.records
        with self._guard:
            tally = self._tallies.pop(robot_id, None)
            if tally is None or tally.session_id != snap.session_id:
                tally = _Tally(snap.session_id)
            self._tallies[robot_id] = tally
            while len(self._tallies) > SUMMARY_CACHE:
                self._tallies.popitem(last=False)
        if tally.summary is not None and tally.updated_at == fields["updated_at"] and tally.summary["complete"]:
            return tally.summary, 0
        start = _first_after(records, tally.last_index)  # the oldest record not counted yet
        used = max(1, len(records).bit_length())
        for rec in records[start:start + max(0, budget)]:
            n = json.loads(rec)["node"]
            tally.labels[n["label"]] += 1
            tally.decisions[n["decision"]] += 1
            tally.unknown += _is_unknown(n)
            tally.last_index = max(tally.last_index, n["index"])
            used += 1
        complete = start + max(0, budget) >= len(records)
        totals = []
        for _, entry in answers.items():
            for kind in ("initial", "view"):
                t = (entry.get(kind) or {}).get("response", {}).get("timings_ms", {}).get("total")
                if isinstance(t, (int, float)):
                    totals.append(float(t))
        pending = fields.get("pending")
        tally.summary = {
            "robot_id": robot_id, "session_id": snap.session_id, "nodes": len(records),
            "node_count": int(fields.get("node_count", 0)), "dropped_nodes": int(fields.get("dropped", 0)),
            "paths": int(fields.get("path", 0)) + 1, "created_at": fields["created_at"], "last_seen": fields["updated_at"],
            "pending": pending["node_id"] if pending else None, "labels": dict(tally.labels),
            "decisions": {d: tally.decisions.get(d, 0) for d in DECISIONS}, "unknown": tally.unknown,
            "answer_ms": {"p50": _percentile(totals, 0.5), "p99": _percentile(totals, 0.99), "n": len(totals)},
            "complete": complete,
        }
        tally.updated_at = fields["updated_at"]
        return tally.summary, used

    def robots(self, grant: Grant | None, after: str | None, limit: int) -> dict:
        ids = self.core.store.robot_ids()
        if grant is not None:
            mine = []
            for rid in ids:
                try:
                    Auth.authorise(grant, rid)
                except ApiError:
                    continue
                mine.append(rid)
            ids = mine
        start = 0 if after is None else bisect.bisect_right(ids, after)
        out, i, budget = [], start, RECORDS_PER_READ
        while i < len(ids) and len(out) < limit:
            s, used = self.summary(ids[i], budget)
            budget -= used
            if s is not None:
                out.append(s)
            i += 1
        return {"robots": out, "total": len(ids), "next": ids[i - 1] if i < len(ids) else None, "limit": limit}

    def nodes(self, robot_id: str, after: int, limit: int) -> dict:
        snap = self._snapshot(robot_id)
        if snap.blob is None:
            if snap.expired:
                raise ApiError("session_expired", f"the session of robot {robot_id} expired after "
                                                  f"{self.core.settings.ttl_s:.0f} s idle")
            raise ApiError("unknown_robot", f"no session for robot {robot_id}")
        fields, answers = _state_fields(snap.blob)
        records = self._legacy_records(snap) if snap.legacy else snap.records
        lo = _first_after(records, after)
        page = [json.loads(r) for r in records[lo:lo + limit]]
        nodes, edges = [], []
        for r in page:
            n = r["node"]
            n.setdefault("unknown", False)  # as the map shows it (records carry it only when true)
            if n["node_id"] in answers:
                entry = answers.get(n["node_id"]) or {}
                n["timings_ms"] = {k: entry[k]["response"].get("timings_ms") for k in ("initial", "view") if k in entry}
            nodes.append(n)
            if r.get("edge"):
                edges.append(r["edge"])
        p = fields.get("pending")
        return {
            "robot_id": robot_id, "session_id": snap.session_id, "labels": list(self.core.runtime.labels),
            "nodes": nodes, "edges": edges,
            "pending": None if p is None else {"node_id": p["node_id"], "angle_deg": p["angle_deg"], "action": p["action"],
                                               "since": p["seen_at"]},
            "first_index": _index(records[0]) if records else None,
            "last_index": _index(records[-1]) if records else None,
            "nodes_in_map": len(records), "dropped_nodes": int(fields.get("dropped", 0)),
            "more": lo + limit < len(records), "updated_at": fields["updated_at"],
        }


def _fleet(request: Request) -> Fleet:
    return request.app.state.fleet


class Pacer:
    """Keeps the fleet reads to ``share`` of the process's time: each read's duration is debited
    (``duration / share``) from a clock that starts ``BURST_S`` ahead of now; a read that finds the
    clock ahead waits on the event loop (costing no thread) until it catches up. At most
    ``max_waiting`` wait; the next gets 503 ``fleet_busy`` at once."""

    BURST_S = 0.5

    def __init__(self, share: float, max_waiting: int = 64):
        self.share, self.max_waiting = share, max_waiting
        self.free_at = 0.0
        self.waiting = 0

    async def run(self, limiter, fn, *args):
        wait = self.free_at - self.BURST_S - time.monotonic()
        if wait > 0:
            if self.waiting >= self.max_waiting:
                raise ApiError("fleet_busy", f"{self.waiting} fleet reads already wait for their share of the server; retry",
                               headers={"Retry-After": str(max(1, math.ceil(wait)))})
            self.waiting += 1
            try:
                while (wait := self.free_at - self.BURST_S - time.monotonic()) > 0:
                    await anyio.sleep(wait)
            finally:
                self.waiting -= 1
        t0 = time.monotonic()
        try:
            return await anyio.to_thread.run_sync(fn, *args, limiter=limiter)
        finally:
            self.free_at = max(self.free_at, t0) + (time.monotonic() - t0) / self.share


async def _in_threads(request: Request, fn, *args):
    state = request.app.state
    return await state.fleet_pacer.run(state.fleet_limiter, fn, *args)


@router.get("/v1/robots", operation_id="getRobots", response_model=RobotsPage, responses=ROBOTS_ERRORS,
            summary="The robots this key may use, summed up")
async def get_robots(request: Request, grant: Annotated[Grant | None, Depends(authenticated)],
                     after: Annotated[str | None, Query(pattern=ID_PATTERN, description="the last robot id of the page before")] = None,
                     limit: Annotated[int, Query(ge=1, le=MAX_ROBOTS_PAGE, description="robots per page")] = 50):
    """The live sessions whose robot id this API key may use (every one without keys), in id order:
    nodes, last seen, nodes per label and per decision, and the p50/p99 of the robot's recent answer
    times. A page at a time: `next` is the `after` of the next page."""
    return await _in_threads(request, _fleet(request).robots, grant, after, limit)


@router.get("/v1/robots/{robot_id}/map/nodes", operation_id="getMapNodes", response_model=MapNodesPage,
            responses=NODES_ERRORS, summary="A map's nodes after an index, a page at a time")
async def get_map_nodes(request: Request, robot_id: Annotated[str, Depends(authorised_robot)],
                        after_index: Annotated[int, Query(ge=-1, le=2**53, description="the last node index the caller has (-1: none)")] = -1,
                        limit: Annotated[int, Query(ge=1, le=MAX_NODES_PAGE, description="nodes per page")] = 500):
    """The nodes of `GET /v1/robots/{robot_id}/map` whose index is above `after_index`, oldest first, with
    the edges reaching them and the pending node: polling with the last index seen reads only what is
    new. A new `session_id` means the robot's session started over."""
    return await _in_threads(request, _fleet(request).nodes, robot_id, after_index, limit)


# ---- the page -----------------------------------------------------------------------------------------
def _csp_hash(text: str) -> str:
    return "'sha256-" + base64.b64encode(hashlib.sha256(text.encode()).digest()).decode() + "'"


@functools.cache
def page() -> tuple[str, str]:
    """(the HTML with its script and style inlined, its Content-Security-Policy)."""
    html = (STATIC / "ui.html").read_text(encoding="utf-8")
    css = (STATIC / "ui.css").read_text(encoding="utf-8")
    js = (STATIC / "ui.js").read_text(encoding="utf-8")
    html = html.replace("<!--STYLE-->", f"<style>{css}</style>").replace("<!--SCRIPT-->", f"<script>{js}</script>")
    csp = (f"default-src 'none'; script-src {_csp_hash(js)}; style-src {_csp_hash(css)}; connect-src 'self'; "
           "img-src 'self' data:; base-uri 'none'; form-action 'none'; frame-ancestors 'none'")
    return html, csp


@ui_router.get("/ui")
async def ui(request: Request, core: Core):
    if core.auth.enabled:  # the key as a header, or once as ?key= from a link
        key = Auth.key_from(request.headers) or request.query_params.get("key")
        core.auth.authenticate({"x-api-key": key} if key else {})
    html, csp = page()
    return HTMLResponse(html, headers={"Content-Security-Policy": csp, "Cache-Control": "no-store",
                                       "Referrer-Policy": "no-referrer", "X-Content-Type-Options": "nosniff"})


def install(app: FastAPI, core: ServiceCore) -> None:
    """The fleet routes (keyed), and the page unless the settings leave it out."""
    app.state.fleet = Fleet(core)
    app.state.fleet_limiter = anyio.CapacityLimiter(READ_THREADS)
    app.state.fleet_pacer = Pacer(core.settings.fleet_read_share)
    app.include_router(router, dependencies=[Security(api_key)])
    if core.settings.ui:
        app.include_router(ui_router)

"""Replay paths of AVD-format homes through a live scenepolicy server.

K robots (ids ``replay-0`` .. ``replay-<K-1>``) walk in parallel, each its own path at a time;
every path starts with ``new_path=true``. At each node the robot sends the path's arrival view;
when the service answers ``rotate`` by ``angle_deg`` the robot "turns" by reading the rotated view
of the same scan point from the data (+30 = clockwise = one ``rotate_cw`` hop = view index +1,
``Home.rotated``) and sends it as the view.

Paths per home are ``scenepolicy.data.paths.generate_paths(home, n_paths, home_seed(seed, home.name))``,
the evaluation harness's generator and seed convention, and the figures are computed by ``scenepolicy.data.metrics``
(the harness's code): per home, the mean over homes (``average``, the paper's convention) and
over all nodes (``pooled``). So the same homes and bundle give the same acc and re as
``scenepolicy eval``.

Printed: acc, re (classifier runs / correct nodes), decision counts (inherit / recognize /
rotate, and per policy action) and latency percentiles (p50/p90/p99, ms) per stage: ``decode``,
``policy`` and ``classifier`` from the service's own timings (summed over the node's one or two
requests; ``classifier`` over classified nodes only), ``roundtrip`` (client-side wall time of the
node's requests) and ``request`` (each HTTP request). ``--json`` prints one JSON object instead.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from scenepolicy.actions import ACTIONS, ANGLES, INHERIT, ROTATE_0, VIEW_STEP_DEG
from scenepolicy.errors import UserError

STAGES = ("decode", "policy", "classifier")
LATENCIES = STAGES + ("roundtrip", "request")
PERCENTILES = (50, 90, 99)
DECISIONS = ("inherit", "recognize", "rotate")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--server", required=True, help="service URL, e.g. http://127.0.0.1:8000")
    parser.add_argument("--data", required=True, type=Path, help="a folder of AVD-format homes (or one home)")
    parser.add_argument("--homes", nargs="+", default=None, metavar="NAME",
                        help="only these homes (names of folders under --data; comma-separated works too)")
    parser.add_argument("--paths", type=int, default=10, metavar="N", help="paths per home (default 10)")
    parser.add_argument("--seed", type=int, default=0, help="path seed, as in `scenepolicy eval` (default 0)")
    parser.add_argument("--robots", type=int, default=1, metavar="K", help="robots walking in parallel (default 1)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of tables")
    parser.add_argument("--api-key", default=None, help="API key of the service (X-API-Key header)")
    parser.add_argument("--timeout", type=float, default=30.0, help="seconds per request (default 30)")
    parser.add_argument("--retries", type=int, default=4, help="retries on connection errors / 503 (default 4)")
    parser.add_argument("--wait", type=float, default=30.0,
                        help="seconds to wait for the server to be ready (default 30)")
    parser.add_argument("--keep-sessions", action="store_true",
                        help="leave the robots' sessions (and maps) on the server at the end")


# --------------------------------------------------------------------------- figures


def percentile(values: Sequence[float], q: float) -> float | None:
    """Linear-interpolated percentile (numpy's default method); None for no values."""
    xs = sorted(values)
    if not xs:
        return None
    pos = (len(xs) - 1) * q / 100.0
    lo = math.floor(pos)
    hi = min(lo + 1, len(xs) - 1)
    return xs[lo] + (xs[hi] - xs[lo]) * (pos - lo)


def summarize(values: Sequence[float]) -> dict[str, float | int | None]:
    out: dict[str, float | int | None] = {f"p{q}": percentile(values, q) for q in PERCENTILES}
    out["mean"] = (sum(values) / len(values)) if values else None
    out["n"] = len(values)
    return out


@dataclass
class NodeOutcome:
    """One node of a replayed path, from the service's answers."""

    home: str
    path: int
    t: int
    point: int
    initial: tuple[int, int]
    decision: str
    angle_deg: int | None
    label: str
    score: float
    truth: str
    classified: tuple[tuple[int, int], ...]
    timings: list[dict[str, float]] = field(default_factory=list)  # per request
    roundtrips_ms: list[float] = field(default_factory=list)  # per request

    @property
    def action(self) -> int:
        if self.decision == "inherit":
            return INHERIT
        if self.decision == "recognize":
            return ROTATE_0
        return ANGLES.index(self.angle_deg)

    @property
    def correct(self) -> bool:
        return self.label == self.truth

    @property
    def inherited(self) -> bool:
        return self.decision == "inherit"

    @property
    def n_classifier_runs(self) -> int:
        return len(self.classified)


def figures(outcomes: Sequence[NodeOutcome], home_order: Sequence[str]) -> dict[str, Any]:
    """acc, re, ... per home, averaged over homes and pooled (``scenepolicy.data.metrics``)."""
    from scenepolicy.data import metrics as M

    per_home_paths: dict[str, dict[int, list[NodeOutcome]]] = {h: {} for h in home_order}
    for o in sorted(outcomes, key=lambda o: (o.home, o.path, o.t)):
        per_home_paths[o.home].setdefault(o.path, []).append(o)
    per_home, counts = {}, []
    for h in home_order:
        paths = [per_home_paths[h][k] for k in sorted(per_home_paths[h])]
        if not paths:
            continue
        counts.append(M.count(paths))
        per_home[h] = counts[-1].figures()
    return {"per_home": per_home, "avg": M.average(per_home), "pooled": M.pooled(counts)}


def decision_counts(outcomes: Sequence[NodeOutcome]) -> dict[str, Any]:
    by_decision = {d: 0 for d in DECISIONS}
    by_action = {a: 0 for a in ACTIONS}
    for o in outcomes:
        by_decision[o.decision] += 1
        by_action[ACTIONS[o.action]] += 1
    return {"decisions": by_decision, "actions": by_action}


def latencies(outcomes: Sequence[NodeOutcome]) -> dict[str, dict]:
    series: dict[str, list[float]] = {k: [] for k in LATENCIES}
    for o in outcomes:
        for s in ("decode", "policy"):
            series[s].append(sum(t.get(s, 0.0) for t in o.timings))
        if o.classified:
            series["classifier"].append(sum(t.get("classifier", 0.0) for t in o.timings))
        series["roundtrip"].append(sum(o.roundtrips_ms))
        series["request"].extend(o.roundtrips_ms)
    return {k: summarize(v) for k, v in series.items()}


# --------------------------------------------------------------------------- walking


def select_homes(data: Path, names: Sequence[str] | None) -> list:
    from scenepolicy.data.avd import load_homes

    homes = load_homes(data)
    if not homes:
        raise UserError(f"{data}: no AVD-format home folders found (a home has jpg_rgb/ and annotations.json)")
    if names:
        wanted = [n for item in names for n in item.split(",") if n]
        by_name = {h.name: h for h in homes}
        missing = [n for n in wanted if n not in by_name]
        if missing:
            raise UserError(f"{data}: no home named {', '.join(missing)} (there are: {', '.join(sorted(by_name))})")
        homes = [by_name[n] for n in dict.fromkeys(wanted)]
    return homes


def paths_for(home, n_paths: int, seed: int) -> list[list[tuple[int, int]]]:
    """The home's paths, as the evaluation harness makes them: ``generate_paths`` with the
    per-home seed ``scenepolicy.data.paths.home_seed(seed, home.name)`` (independent of which other
    homes are loaded)."""
    from scenepolicy.data.paths import generate_paths, home_seed

    return [[(int(p), int(k)) for p, k in path] for path in generate_paths(home, n_paths, home_seed(seed, home.name))]


def make_jobs(homes: Sequence, n_paths: int, seed: int) -> list[tuple[Any, int, list[tuple[int, int]]]]:
    return [(home, i, path) for home in homes for i, path in enumerate(paths_for(home, n_paths, seed))]


def node_id_for(token: str, home: str, path: int, t: int) -> str:
    nid = f"{token}.{home}.p{path}.n{t}"
    if len(nid) > 64:  # the service's limit; keep it unique and readable
        nid = f"{token}.{uuid.uuid5(uuid.NAMESPACE_URL, home).hex[:16]}.p{path}.n{t}"
    return nid


def pose_of(home, ref: tuple[int, int]) -> tuple[float, float, float] | None:
    """The scan point's position and the view's heading (degrees), when the home knows them."""
    p = home.points[ref[0]]
    if p.position is None:
        return None
    yaw = p.headings_deg[ref[1]] if p.headings_deg else 30.0 * ref[1]
    return (float(p.position[0]), float(p.position[1]), float(yaw))


async def walk_path(client, robot_id: str, home, path_index: int, path: Sequence[tuple[int, int]],
                    token: str) -> list[NodeOutcome]:
    """Walk one path with one robot (``clients/walker.py``); one outcome per node."""
    from scenepolicy.clients.walker import walk_node

    out = []
    for t, ref in enumerate(path):
        def look(hops: int, ref=ref) -> bytes:
            return home.image_path(home.rotated(ref, hops)).read_bytes()

        walk = await walk_node(client, robot_id, node_id_for(token, home.name, path_index, t), look,
                               new_path=(t == 0), pose=pose_of(home, ref))
        ans = walk.answer
        if ans is None:
            raise UserError(f"the server lost node {walk.node_id} of robot {robot_id} ({walk.lost}) mid-path")
        views = list(getattr(ans, "views_deg", None) or [])
        if views:  # the service lists every classified view (the frame in hand included)
            classified = tuple(home.rotated(ref, d // VIEW_STEP_DEG) for d in views)
        elif ans.decision == "recognize":
            classified = (ref,)
        else:
            classified = tuple(home.rotated(ref, hops) for hops in walk.view_hops)
        out.append(NodeOutcome(
            home=home.name, path=path_index, t=t, point=ref[0], initial=ref, decision=ans.decision,
            angle_deg=ans.angle_deg, label=ans.label, score=float(ans.score), truth=home.label_of(ref),
            classified=classified, timings=[e.answer.timings_ms.model_dump() for e in walk.exchanges],
            roundtrips_ms=[e.ms for e in walk.exchanges],
        ))
    return out


async def replay(server: str, homes: Sequence, n_paths: int, seed: int, robots: int = 1, *,
                 api_key: str | None = None, timeout: float = 30.0, retries: int = 4, wait: float = 30.0,
                 keep_sessions: bool = False) -> dict[str, Any]:
    """Replay and return the report (what ``--json`` prints)."""
    import httpx

    from scenepolicy.clients.walker import walker_client
    from scenepolicy_client import ScenePolicyError, UnknownRobot

    if robots < 1:
        raise UserError(f"--robots must be at least 1, got {robots}")
    if n_paths < 1:
        raise UserError(f"--paths must be at least 1, got {n_paths}")
    jobs = make_jobs(homes, n_paths, seed)
    robot_ids = [f"replay-{k}" for k in range(min(robots, len(jobs)))]
    token = uuid.uuid4().hex[:8]
    # a batch tool, not a control loop: no overall deadline, --timeout per attempt, --retries of
    # the walkers' retry policy
    async with walker_client(server, api_key=api_key, timeout=timeout, retries=retries,
                             limits=httpx.Limits(max_connections=len(robot_ids) + 2)) as client:
        try:
            ready = await client.wait_ready(timeout=wait)
        except TimeoutError as e:
            raise UserError(f"server {server} is not ready ({e}); start it with `scenepolicy serve`") from None
        labels = await client.labels()
        missing = sorted({p.label for h in homes for p in h.points} - set(labels))
        if missing:
            raise UserError(
                f"scene labels {missing} of the homes are not among the served bundle's labels {labels}; "
                "relabel the homes (scene_labels.json) or serve a bundle trained on these labels"
            )
        queue: asyncio.Queue = asyncio.Queue()
        for job in jobs:
            queue.put_nowait(job)
        outcomes: list[NodeOutcome] = []

        async def robot(robot_id: str) -> None:
            try:
                await client.end(robot_id)  # a fresh session: nothing left from an earlier run
            except UnknownRobot:
                pass
            while True:
                try:
                    home, i, path = queue.get_nowait()
                except asyncio.QueueEmpty:
                    break
                outcomes.extend(await walk_path(client, robot_id, home, i, path, token))
            if not keep_sessions:
                await client.end(robot_id)

        t0 = time.perf_counter()
        try:
            await asyncio.gather(*(robot(r) for r in robot_ids))
        except ScenePolicyError as e:
            raise UserError(f"the server answered an error: {e}") from None
        wall = time.perf_counter() - t0
    figs = figures(outcomes, [h.name for h in homes])
    report: dict[str, Any] = {
        "server": server,
        "bundle": ready.bundle.model_dump() if ready.bundle else None,
        "provider": ready.provider,
        "homes": [h.name for h in homes],
        "paths_per_home": n_paths,
        "seed": seed,
        "robots": len(robot_ids),
        "nodes": len(outcomes),
        "acc": figs["avg"]["acc"],
        "re": figs["avg"]["re"],
        **figs,
        **decision_counts(outcomes),
        "classifier_runs": sum(o.n_classifier_runs for o in outcomes),
        "correct": sum(o.correct for o in outcomes),
        "latency_ms": latencies(outcomes),
        "wall_s": wall,
        "nodes_per_s": len(outcomes) / wall if wall > 0 else None,
    }
    return report


# --------------------------------------------------------------------------- output


def _f(x: Any, nd: int = 3) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return "inf" if math.isinf(x) else f"{x:.{nd}f}"
    return str(x)


def format_report(r: dict[str, Any]) -> str:
    b = r.get("bundle") or {}
    lines = [
        f"replay: {len(r['homes'])} home(s) x {r['paths_per_home']} path(s) (seed {r['seed']}), "
        f"{r['robots']} robot(s), {r['nodes']} nodes, server {r['server']} "
        f"(bundle {b.get('name', '?')} v{b.get('version', '?')}, {r.get('provider') or '?'})",
        "",
        f"{'home':<24}{'nodes':>7}{'acc':>8}{'re':>8}{'runs/node':>11}{'inherit':>9}",
    ]
    for name, h in r["per_home"].items():
        lines.append(f"{name:<24}{h['nodes']:>7}{_f(h['acc']):>8}{_f(h['re']):>8}{_f(h['runs_per_node']):>11}"
                     f"{_f(h['inherit_rate']):>9}")
    a, p = r["avg"], r["pooled"]
    lines.append(f"{'mean over homes':<24}{'':>7}{_f(a['acc']):>8}{_f(a['re']):>8}{_f(a['runs_per_node']):>11}"
                 f"{_f(a['inherit_rate']):>9}")
    lines.append(f"{'all nodes':<24}{p['nodes']:>7}{_f(p['acc']):>8}{_f(p['re']):>8}{_f(p['runs_per_node']):>11}"
                 f"{_f(p['inherit_rate']):>9}")
    n = max(1, r["nodes"])
    lines += ["", "decisions: " + ", ".join(f"{d} {c} ({100 * c / n:.1f}%)" for d, c in r["decisions"].items()),
              "actions:   " + ", ".join(f"{a} {c}" for a, c in r["actions"].items()), "",
              f"{'latency ms':<24}{'p50':>9}{'p90':>9}{'p99':>9}{'n':>7}"]
    for stage, s in r["latency_ms"].items():
        lines.append(f"{stage:<24}{_f(s['p50'], 2):>9}{_f(s['p90'], 2):>9}{_f(s['p99'], 2):>9}{s['n']:>7}")
    lines += ["", f"wall {r['wall_s']:.2f} s, {_f(r['nodes_per_s'], 1)} nodes/s"]
    return "\n".join(lines)


def _json_safe(x: Any) -> Any:
    if isinstance(x, float) and (math.isinf(x) or math.isnan(x)):
        return None  # as the evaluation harness writes them (results.json)
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    return x


def run(args: argparse.Namespace) -> int:
    homes = select_homes(args.data, args.homes)
    report = asyncio.run(replay(
        args.server, homes, args.paths, args.seed, args.robots, api_key=args.api_key, timeout=args.timeout,
        retries=args.retries, wait=args.wait, keep_sessions=args.keep_sessions,
    ))
    if args.json:
        json.dump(_json_safe(report), sys.stdout, sort_keys=False)
        sys.stdout.write("\n")
    else:
        print(format_report(report))
    return 0

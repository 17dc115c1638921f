"""The limits beside the service, measured on the frames and decisions of a load run
(``bench/service_load.py``): what the server would reach with free HTTP, and with free models.

- ``walk``: the requests one robot sends along its path (its initial frames, and the rotated
  views the answers ask for), as a generator that is sent each answer.
- ``compute_limit``: the models plus decode alone, in this process, through the service's own
  code (``ServiceCore``'s decode, its ``Engine`` on a session kept in memory: no HTTP, no store,
  no session encoding, no logging or metrics), in as many threads as the server has inference
  slots, each thread walking its share of the robots node by node. It also writes the requests
  the walks sent (the same frames and decisions), which ``http_limit`` replays.
- ``http_limit``: those requests, one client thread per robot as in the load, against the
  server's no-model endpoints (``--bench-endpoints``, ``service/routes/bench_echo.py``), which
  parse every request as the frame routes do and answer a fixed body.
- ``process_cpu_s``: a process's CPU seconds (user + system, its worker processes included),
  read from ``/proc``, for the server's CPU over a window.
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

CLOCK_TICKS = os.sysconf("SC_CLK_TCK")
MAX_VIEWS = 8  # views a walk sends for one node at most (the service asks for 3 at most)


def _children(pid: int) -> list[int]:
    try:
        return [int(p) for p in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def process_cpu_s(pid: int) -> float:
    """User + system CPU seconds of ``pid`` (all its threads) and of its child processes (uvicorn's
    workers), from ``/proc/PID/stat``."""
    total = 0
    for p in [pid, *_children(pid)]:
        try:
            fields = Path(f"/proc/{p}/stat").read_text().rpartition(")")[2].split()
        except OSError:
            continue
        total += int(fields[11]) + int(fields[12])  # utime, stime: fields 14 and 15 of stat(5)
    return total / CLOCK_TICKS


@dataclass(frozen=True)
class Request:
    """One request a walk sends: ``kind`` "node" or "view", the node's id, the form's text fields."""

    kind: str
    node_id: str
    fields: dict
    image: bytes


def walk(robot_id: str, home, path, nodes: int, image):
    """The requests of robot ``robot_id`` walking ``nodes`` nodes of ``path`` (looping over it, a
    new path each time round), as the load's robots send them; ``image(point, heading)`` gives a
    frame's bytes. A generator: each ``Request`` it yields is answered by sending the answer's JSON
    (a dict), or None for a refused request (the node is then left)."""
    for n in range(nodes):
        p, k = path[n % len(path)]
        x, y = home.points[p].position[0], home.points[p].position[1]
        fields = {"robot_id": robot_id, "node_id": f"n{n}", "pose": f"{x:.3f},{y:.3f},{30 * k}"}
        if n % len(path) == 0:
            fields["new_path"] = "true"
        answer = yield Request("node", f"n{n}", fields, image(p, k))
        heading = k
        for _ in range(MAX_VIEWS):
            if answer is None or answer.get("status") != "awaiting_view":
                break
            heading = (heading + int(answer["angle_deg"]) // 30) % 12
            answer = yield Request("view", f"n{n}", {"robot_id": robot_id}, image(p, heading))


@dataclass
class Script:
    """Every robot's requests in order, as their walks sent them, and the nodes they labelled."""

    requests: dict[str, list[Request]] = field(default_factory=dict)
    nodes: int = 0


def _in_process(core, states: dict, req: Request) -> dict:
    """One request through the service's decode and node step, no HTTP and no store."""
    from scenepolicy.service.frames import Frame
    from scenepolicy.service.node_step import Stopwatch, fingerprint, sha256
    from scenepolicy.service.parsing import node_params
    from scenepolicy.service.state import SessionState

    rid = req.fields["robot_id"]
    state = states.get(rid)
    if state is None:
        state = states[rid] = SessionState(robot_id=rid, created_at=time.time(), updated_at=time.time())
    clock = Stopwatch()
    with clock.stage("decode"):
        frame = Frame.decode(core.runtime, req.image, core.settings.max_width, core.settings.max_height)
    if req.kind == "node":
        p = node_params(req.fields)
        sha = fingerprint(req.image, p.pose, p.new_path)
        return core.steps.arrive(state, frame, sha, p.node_id, p.pose, p.new_path, False, time.time(), clock).answer
    return core.steps.see(state, frame, sha256(req.image), time.time(), clock).answer


def compute_limit(bundle: str, walks: dict[str, object], slots: int) -> tuple[dict, Script]:
    """Walk every robot's ``walks[robot_id]`` (a ``walk`` generator) in-process in ``slots``
    threads (robot i in thread i mod slots, each thread taking its robots' next requests in turn).
    Returns the figures and the script of the requests sent."""
    from scenepolicy.service.core import ServiceCore
    from scenepolicy.service.settings import Settings

    core = ServiceCore(Settings(bundle=bundle, store="memory", log_level="warning"))
    robots = list(walks)
    script = Script({r: [] for r in robots})
    done = [0] * slots
    states: dict = {}

    def run(slot: int) -> None:
        mine = {r: walks[r] for r in robots[slot::slots]}
        pending = {r: next(g, None) for r, g in mine.items()}
        while any(v is not None for v in pending.values()):
            for r, req in pending.items():
                if req is None:
                    continue
                answer = _in_process(core, states, req)
                script.requests[r].append(req)
                if answer.get("status") == "done":
                    done[slot] += 1
                try:
                    pending[r] = mine[r].send(answer)
                except StopIteration:
                    pending[r] = None

    threads = [threading.Thread(target=run, args=(s,)) for s in range(slots)]
    cpu0, t0 = time.process_time(), time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    core.close()
    script.nodes = sum(done)
    n = max(script.nodes, 1)
    return {"nodes": script.nodes, "requests": sum(len(v) for v in script.requests.values()), "slots": slots,
            "seconds": wall, "nodes_per_s": script.nodes / wall, "cpu_ms_per_node": 1000 * cpu / n,
            "wall_ms_per_node": 1000 * wall / n}, script


def http_limit(url: str, script: Script, server_pid: int) -> dict:
    """Replay ``script`` (one client thread per robot, closed loop, the load's multipart form)
    against the no-model endpoints of the server at ``url``; the server's CPU over the replay."""
    import httpx

    errors: list[str] = []

    def replay(requests: list[Request]) -> None:
        with httpx.Client(base_url=url, timeout=30.0) as c:
            for req in requests:
                route = "/v1/bench/node" if req.kind == "node" else f"/v1/bench/node/{req.node_id}/view"
                r = c.post(route, data=req.fields, files={"image": ("f.jpg", req.image, "image/jpeg")})
                if r.status_code != 200:
                    errors.append(f"{r.status_code} {r.text[:200]}")

    threads = [threading.Thread(target=replay, args=(reqs,)) for reqs in script.requests.values()]
    cpu0, t0 = process_cpu_s(server_pid), time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wall, cpu = time.perf_counter() - t0, process_cpu_s(server_pid) - cpu0
    n = max(script.nodes, 1)
    return {"nodes": script.nodes, "requests": sum(len(v) for v in script.requests.values()), "seconds": wall,
            "nodes_per_s": script.nodes / wall, "server_cpu_ms_per_node": 1000 * cpu / n, "errors": len(errors),
            "first_error": errors[0] if errors else None}


# ---- in a load run (bench/service_load.py) ---------------------------------------------------------

def add_limit_arguments(ap) -> None:
    import argparse

    ap.add_argument("--limits", action=argparse.BooleanOptionalAction, default=False,
                    help="also measure the compute and HTTP limits on the run's frames and decisions, and the server's "
                         "CPU per node with a py-spy profile (bench/service_load.py: on by default)")
    ap.add_argument("--flame-graph", type=Path, default=Path("runs/bench/server_flame.svg"),
                    help="where the server's flame graph goes (default runs/bench/server_flame.svg)")
    ap.add_argument("--out", type=Path, default=None, help="also write the report as JSON to this file")


class LoadWindow:
    """The server's CPU seconds, and with the limits its py-spy profile, from ``start`` to ``stop``."""

    def __init__(self, pid: int, args, log_dir: Path):
        from server_profile import Profile

        self.pid = pid
        self.profile = Profile(pid, log_dir, subprocesses=args.workers > 1) if args.limits else None
        self.title = (f"scenepolicy serve under load: {args.robots} robots, "
                      + (f"{args.rate:g} nodes/s each" if args.rate > 0 else "closed loop") + f", {args.store} store")
        self.flame_graph = Path(args.flame_graph)
        self.cpu_s = 0.0
        self.summary: dict | None = None

    def start(self) -> "LoadWindow":
        self.load_average = os.getloadavg()[0]  # other work on the machine, said beside the figures
        if self.profile is not None:
            self.profile.start()
        self.cpu0 = process_cpu_s(self.pid)
        return self

    def stop(self) -> None:
        self.cpu_s = process_cpu_s(self.pid) - self.cpu0
        if self.profile is not None:
            self.summary = self.profile.stop(self.flame_graph, self.title)


def _frames(home, path, nodes: int):
    """``image(point, heading)`` over the bytes of every heading of the path's first ``nodes`` points,
    read before any timing."""
    points = {path[n % len(path)][0] for n in range(nodes)}
    frames = {(p, k): home.image_path((p, k)).read_bytes() for p in points for k in range(12)}
    return lambda p, k: frames[(p, k)]


def measure_limits(args, server, window: LoadWindow, walkers, served_nodes: int, samples, nodes_per_s: float) -> dict:
    """The report's fields beside the load's own: the server's CPU per node over the window, the
    breakdown by kind and stage, and with ``args.limits`` the compute and HTTP limits on the robots'
    frames (``walkers``: (robot id, home, path); each walks as many nodes as the load's robots did on
    average) and the profile."""
    import latency_breakdown
    from scenepolicy.service.runtime import default_concurrency

    n = max(served_nodes, 1)
    out = {"load_average_at_start": window.load_average, "server_cpu_s": window.cpu_s, "server_cpu_ms_per_node": 1000 * window.cpu_s / n,
           "by_kind_stage": latency_breakdown.summarise(samples.rows),
           "compute_ms_per_node": None, "compute_limit_nodes_per_s": None, "http_limit_nodes_per_s": None}
    if not args.limits:
        return out
    per_robot = max(1, -(-served_nodes // len(walkers)))
    walks = {rid: walk(rid, home, path, per_robot, _frames(home, path, per_robot)) for rid, home, path in walkers}
    compute, script = compute_limit(args.bundle, walks, default_concurrency(1))
    http = http_limit(server.url, script, server.proc.pid)
    out.update({
        "compute_ms_per_node": compute["cpu_ms_per_node"], "compute_limit_nodes_per_s": compute["nodes_per_s"],
        "http_limit_nodes_per_s": http["nodes_per_s"],
        "served_over_compute_limit": nodes_per_s / compute["nodes_per_s"],
        "served_over_http_limit": nodes_per_s / http["nodes_per_s"],
        "server_cpu_over_compute": out["server_cpu_ms_per_node"] / max(compute["cpu_ms_per_node"], 1e-9),
        "limits": {"compute": compute, "http": http},
        "profile": window.summary, "profile_problem": window.profile.problem if window.profile else None,
    })
    return out


def print_limits(rep: dict) -> None:
    """The limits, the ratios, the breakdown by kind and stage and the profile, as text."""
    import latency_breakdown

    print(f"server CPU {rep['server_cpu_ms_per_node']:.1f} ms per labelled node ({rep['server_cpu_s']:.1f} s over the load "
          f"window for {rep['nodes']} nodes; load average {rep['load_average_at_start']:.2f} at its start)")
    if rep.get("compute_limit_nodes_per_s"):
        c, h = rep["limits"]["compute"], rep["limits"]["http"]
        print(f"compute limit (decode + models in-process, {c['slots']} slots, {c['nodes']} nodes): "
              f"{rep['compute_limit_nodes_per_s']:.1f} nodes/s, {rep['compute_ms_per_node']:.1f} ms CPU per node")
        print(f"HTTP limit (the same {h['requests']} requests, no-model endpoints): {rep['http_limit_nodes_per_s']:.1f} nodes/s, "
              f"server CPU {h['server_cpu_ms_per_node']:.1f} ms per node, errors {h['errors']}")
        print(f"served / compute limit = {rep['served_over_compute_limit']:.2f}; served / HTTP limit = "
              f"{rep['served_over_http_limit']:.2f}; server CPU / compute CPU per node = {rep['server_cpu_over_compute']:.2f}")
    print("latency by kind and stage (ms):")
    for line in latency_breakdown.table(rep["by_kind_stage"]):
        print(line)
    prof = rep.get("profile")
    if prof:
        print(f"server profile ({prof['samples']} samples, {prof.get('flame_graph')}): "
              + ", ".join(f"{s} {100 * v:.1f} %" for s, v in prof["by_stage"].items()))
        print("| self share | function | stage | called from |\n|---|---|---|---|")
        for t in prof["top_self"]:
            print(f"| {100 * t['self_share']:.1f} % | `{t['function']}` | {t['stage']} | {t['called_from']} |")

"""A sampling profile of the live server over a load window (py-spy, an optional tool): where its
CPU goes, split by stage, the heaviest functions by self time, and the flame graph.

py-spy samples the server's running Python threads (idle ones left out) without pausing it
(``--nonblocking``) and writes collapsed stacks; each sample is put in the first stage of
``STAGES`` that one of its frames belongs to (a JSON dump inside the session's encoding is the
session's, a log call inside the node route is logging's), and its leaf frame, without the line
number, is the function its self time goes to. Without py-spy (``.venv/bin/pip install py-spy``)
one line says so and there is no profile."""

from __future__ import annotations

import re
import shutil
import signal
import subprocess
import sys
from collections import Counter
from pathlib import Path

from flamegraph import write_svg

# (stage, substrings of "function (file)" that put a sample in it): the first stage that any frame
# of a sample matches wins; a sample in none of them goes to the layer of LAYERS of its innermost
# frame that matches one (the server's framework code runs under every request)
STAGES = (
    ("models (onnxruntime)", ("onnxruntime",)),
    ("decode + crop", ("PIL/", "service/images.py", "service/frames.py", "preprocess.py", "normalise (", "crop (")),
    ("session state + store", ("service/session.py", "service/state.py", "service/stored_answers.py", "service/store", "service/memory.py")),
    ("multipart + field parsing", ("multipart", "formparsers", "service/parsing.py")),
    ("logging", ("logging/",)),
    ("metrics", ("prometheus_client", "service/metrics.py")),
    ("inference slots (fair share)", ("service/fairshare.py",)),
    ("JSON + responses", ("json/", "JSONResponse.render", "jsonable_encoder")),
    ("node logic (engine)", ("service/node_step.py", "service/policy.py", "service/dqn_policy.py", "service/lookaround.py", "gated_state.py", "labelling.py")),
)
LAYERS = (
    ("HTTP (uvicorn, h11, sockets)", ("h11", "uvicorn", "httptools", "service/protocol.py", "_SelectorSocketTransport")),
    ("routing + middleware", ("starlette", "fastapi", "service/middleware.py", "service/deps.py", "service/auth.py", "routes/")),
    ("event loop + thread hand-offs", ("asyncio", "anyio", "threading.py", "concurrent/futures", "selectors.py", "queue.py")),
)
OTHER = "other"
# leaf functions where a thread waits (py-spy's idle filter misses some in non-blocking mode): counted
# apart as waiting, not as CPU
WAITS = ("select (selectors.py)", "Condition.wait (threading.py)", "Event.wait (threading.py)", "Queue.get (queue.py)",
         "sleep (", "Lock.acquire", "poll (")
COLOURS = ("#e0603a", "#e8a33d", "#8fbf4d", "#4dbf9f", "#4d9fbf", "#6d6dd6", "#b26dd6", "#d6c36d", "#d66da8",
           "#a0a0a0", "#c0b070", "#70b0c0")
FRAME_RE = re.compile(r"^(?P<fn>.*) \((?P<file>.*?)(?::\d+)?\)$")
NOT_INSTALLED = "py-spy is not installed (.venv/bin/pip install py-spy): no profile of the server"


def py_spy() -> str | None:
    beside = Path(sys.executable).parent / "py-spy"
    return str(beside) if beside.is_file() else shutil.which("py-spy")


def frame_name(frame: str) -> str:
    """``fn (path/file.py:12)`` -> ``fn (path/file.py)``: one name per function."""
    m = FRAME_RE.match(frame)
    return f"{m['fn']} ({m['file']})" if m else frame


def stage_of(frames: tuple[str, ...]) -> str:
    for stage, marks in STAGES:
        if any(mark in f for f in frames for mark in marks):
            return stage
    for f in reversed(frames):
        for layer, marks in LAYERS:
            if any(mark in f for mark in marks):
                return layer
    return OTHER


def read_collapsed(path: Path) -> dict[tuple[str, ...], int]:
    """py-spy's raw output -> {(root, ..., leaf) frames without line numbers: samples}."""
    stacks: Counter = Counter()
    for line in path.read_text(errors="replace").splitlines():
        head, _, count = line.rpartition(" ")
        if head and count.isdigit():
            stacks[tuple(frame_name(f) for f in head.split(";"))] += int(count)
    return dict(stacks)


def waiting(leaf: str) -> bool:
    return any(leaf.startswith(w) or f".{w}" in leaf for w in WAITS)


def summarise(stacks: dict[tuple[str, ...], int], top: int = 10) -> dict:
    """Busy samples by stage (shares of the busy ones), the share of samples that wait, and the
    ``top`` functions by self time among the busy ones, each with its stage and commonest callers."""
    waits = sum(n for frames, n in stacks.items() if waiting(frames[-1]))
    total = (sum(stacks.values()) - waits) or 1
    by_stage: Counter = Counter()
    self_time: Counter = Counter()
    callers: dict[str, Counter] = {}
    stage_votes: dict[str, Counter] = {}
    for frames, n in stacks.items():
        if waiting(frames[-1]):
            continue
        stage = stage_of(frames)
        by_stage[stage] += n
        leaf = frames[-1]
        self_time[leaf] += n
        callers.setdefault(leaf, Counter())[" < ".join(reversed(frames[-4:-1]))] += n
        stage_votes.setdefault(leaf, Counter())[stage] += n
    return {
        "samples": total, "waiting_samples": waits, "waiting_share": round(waits / (total + waits), 4),
        "by_stage": {s: round(n / total, 4) for s, n in by_stage.most_common()},
        "top_self": [{"function": f, "self_share": round(n / total, 4), "samples": n,
                      "stage": stage_votes[f].most_common(1)[0][0], "called_from": callers[f].most_common(1)[0][0]}
                     for f, n in self_time.most_common(top)],
    }


def colour(frame: str) -> str:
    for (stage, marks), c in zip(STAGES + LAYERS, COLOURS):
        if any(mark in frame for mark in marks):
            return c
    return "#d0d0d0"


class Profile:
    """``py-spy record`` attached to ``pid`` from ``start()`` to ``stop()``."""

    def __init__(self, pid: int, out_dir: Path, subprocesses: bool = False, rate: int = 100):
        self.pid, self.out_dir, self.subprocesses, self.rate = pid, Path(out_dir), subprocesses, rate
        self.raw = self.out_dir / f"server-profile-{pid}.txt"
        self.proc: subprocess.Popen | None = None
        self.problem: str | None = None

    def start(self) -> "Profile":
        binary = py_spy()
        if binary is None:
            self.problem = NOT_INSTALLED
            print(f"bench: {NOT_INSTALLED}", file=sys.stderr, flush=True)
            return self
        self.out_dir.mkdir(parents=True, exist_ok=True)
        cmd = [binary, "record", "--pid", str(self.pid), "--format", "raw", "--output", str(self.raw),
               "--rate", str(self.rate), "--nonblocking"] + (["--subprocesses"] if self.subprocesses else [])
        self.log = open(self.out_dir / f"server-profile-{self.pid}.log", "wb")
        self.proc = subprocess.Popen(cmd, stdout=self.log, stderr=subprocess.STDOUT)
        return self

    def stop(self, flame_svg: Path | None, title: str) -> dict | None:
        """The summary (``summarise``) of the samples, the flame graph written to ``flame_svg``;
        None (``problem`` says why) when py-spy is missing or recorded nothing."""
        if self.proc is None:
            return None
        self.proc.send_signal(signal.SIGINT)  # py-spy writes its output on Ctrl-C
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.log.close()
        if not self.raw.is_file() or self.raw.stat().st_size == 0:
            self.problem = f"py-spy recorded no samples (its log: {self.log.name})"
            print(f"bench: {self.problem}", file=sys.stderr, flush=True)
            return None
        stacks = read_collapsed(self.raw)
        summary = summarise(stacks)
        summary["collapsed_stacks"] = str(self.raw)
        if flame_svg is not None:  # the busy samples: where the CPU goes
            busy = {frames: n for frames, n in stacks.items() if not waiting(frames[-1])}
            summary["flame_graph"] = str(write_svg(busy, flame_svg, f"{title} ({summary['samples']} busy samples)",
                                                   colour_of=colour))
        return summary

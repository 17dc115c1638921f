"""Hypothesis state machine over the session logic: any interleaving of initial images, views,
retries, new paths, abandoned views and deletes for several robots keeps each robot's state what
a simple model says (labelled nodes in order, at most one pending node, edges between
consecutive nodes of a path, errors change nothing), and the memory store and the Redis store
(a real redis-server) give the same answers and the same maps step by step."""

from __future__ import annotations

import itertools

import pytest
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, rule

from scenepolicy.clients.sample_images import candidates
from scenepolicy.service.core import ServiceCore
from scenepolicy.service.runtime import Runtime
from scenepolicy.service.schemas import ApiError
from scenepolicy.service.settings import Settings

IMAGES = candidates(n_noise=4)
ROBOTS = ("r0", "r1", "r2")
NODE_IDS = ("a", "b", "c", "d", "e", "f", None)
_prefix = itertools.count()
ANSWER_VOLATILE = {"timings_ms", "session_id"}
MAP_VOLATILE = {"seen_at", "labelled_at", "created_at", "updated_at", "session_id", "since"}


def _strip(x, drop):
    if isinstance(x, dict):
        return {k: _strip(v, drop) for k, v in x.items() if k not in drop}
    if isinstance(x, list):
        return [_strip(v, drop) for v in x]
    return x


def _call(fn, *args, **kw):
    try:
        out = fn(*args, **kw)
        answer, replayed = out if isinstance(out, tuple) else (out, False)
        return ("ok", _strip(answer, ANSWER_VOLATILE), replayed)
    except ApiError as e:
        return ("error", e.code, None)


class Model:
    def __init__(self):
        self.labelled: list[str] = []
        self.pending: str | None = None
        self.initial: dict[str, tuple] = {}  # node id -> (image index, new_path) of its accepted initial image
        self.viewed: dict[str, int] = {}
        self.exists = False


@pytest.fixture(scope="module")
def runtime(shared_bundle):
    rt = Runtime(shared_bundle)
    rt.warmup()
    return rt


def test_sessions_stay_consistent_and_stores_agree(runtime, redis_server, shared_bundle):
    class Sessions(RuleBasedStateMachine):
        @initialize()
        def start(self):
            base = dict(bundle=shared_bundle, max_stored_answers=64, lock_timeout_s=2.0)
            self.mem = ServiceCore(Settings(**base), runtime=runtime)
            self.red = ServiceCore(Settings(**base, store=redis_server.url, store_prefix=f"sm{next(_prefix)}:"),
                                   runtime=runtime)
            self.model = {r: Model() for r in ROBOTS}
            self.last: dict[str, tuple] = {}

        def both(self, method, *args, **kw):
            robot = args[0]
            before = (self.mem.store.peek(robot), self.red.store.peek(robot))
            a = _call(getattr(self.mem, method), *args, **kw)
            b = _call(getattr(self.red, method), *args, **kw)
            assert a == b, (method, args, kw, a, b)
            if a[0] == "error":  # a refused request changes nothing
                assert self.mem.store.peek(robot) == before[0] and self.red.store.peek(robot) == before[1], a
            return a

        @rule(robot=st.sampled_from(ROBOTS), img=st.integers(0, len(IMAGES) - 1), nid=st.sampled_from(NODE_IDS),
              new_path=st.booleans(), abandon=st.booleans())
        def node(self, robot, img, nid, new_path, abandon):
            m = self.model[robot]
            kind, ans, replayed = self.both("node", robot, IMAGES[img], nid, None, new_path, abandon)
            self.last[robot] = ("node", img, nid, new_path, abandon)
            if nid is not None and nid in m.initial and m.initial[nid] == (img, new_path):
                assert kind == "ok" and replayed, ans  # a retry of an accepted request: its stored answer
                if nid in m.viewed:
                    assert ans["status"] == "done"
                return
            if nid is not None and (nid in m.labelled or nid == m.pending):
                assert (kind, ans) == ("error", "node_exists")
                return
            if m.pending is not None and not abandon:
                assert (kind, ans) == ("error", "view_pending")
                return
            assert kind == "ok" and not replayed, ans
            if m.pending is not None:  # abandoned: labelled from its initial image
                assert ans["abandoned"]["node_id"] == m.pending
                m.labelled.append(m.pending)
                m.pending = None
            assert ans["index"] == len(m.labelled) + 1 and ans["first_node"] == (not m.labelled or new_path)
            m.initial[ans["node_id"]] = (img, new_path)
            m.exists = True
            if ans["status"] == "done":
                m.labelled.append(ans["node_id"])
            else:
                m.pending = ans["node_id"]

        @rule(robot=st.sampled_from(ROBOTS), img=st.integers(0, len(IMAGES) - 1), which=st.sampled_from(("pending", "a", "zz")))
        def view(self, robot, img, which):
            m = self.model[robot]
            nid = m.pending if which == "pending" and m.pending else which
            kind, ans, replayed = self.both("view", robot, nid, IMAGES[img])
            if not m.exists:
                assert (kind, ans) == ("error", "unknown_robot")
            elif nid == m.pending:
                assert kind == "ok" and not replayed and ans["status"] == "done" and ans["node_id"] == nid
                m.labelled.append(nid)
                m.pending = None
                m.viewed[nid] = img
            elif m.viewed.get(nid) == img:
                assert kind == "ok" and replayed
            elif nid in m.labelled:
                assert (kind, ans) == ("error", "node_already_labelled")
            else:
                assert (kind, ans) == ("error", "unknown_node")

        @rule(robot=st.sampled_from(ROBOTS))
        def retry_last(self, robot):
            last = self.last.get(robot)
            if last is not None:
                _, img, nid, new_path, abandon = last
                self.node(robot, img, nid, new_path, abandon)

        @rule(robot=st.sampled_from(ROBOTS))
        def delete(self, robot):
            kind, ans, _ = self.both("delete", robot)
            m = self.model[robot]
            if m.exists:
                assert kind == "ok" and ans["deleted"] and ans["nodes"] == len(m.labelled)
            else:
                assert (kind, ans) == ("error", "unknown_robot")
            self.model[robot] = Model()
            self.last.pop(robot, None)

        @invariant()
        def maps_agree_with_the_model(self):
            if not hasattr(self, "model"):
                return
            for robot, m in self.model.items():
                got = []
                for core in (self.mem, self.red):
                    try:
                        got.append(_strip(core.map(robot), MAP_VOLATILE))
                    except ApiError as e:
                        got.append(e.code)
                assert got[0] == got[1], robot
                if not m.exists:
                    assert got[0] == "unknown_robot"
                    continue
                mp = got[0]
                assert [n["node_id"] for n in mp["nodes"]] == m.labelled
                assert (mp["pending"] or {}).get("node_id") == m.pending
                ids = [n["node_id"] for n in mp["nodes"]]
                assert len(set(ids)) == len(ids)
                paths = {n["node_id"]: n["path"] for n in mp["nodes"]}
                for e in mp["edges"]:
                    assert paths[e["source"]] == paths[e["target"]] == e["path"]

        def teardown(self):
            if hasattr(self, "red"):
                self.mem.close()
                self.red.close()

    Sessions.TestCase.settings = settings(max_examples=30, stateful_step_count=40, deadline=None,
                                          suppress_health_check=list(HealthCheck))
    Sessions.TestCase("runTest").runTest()

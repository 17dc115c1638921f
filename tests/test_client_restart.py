"""Retries across a server restart in the middle of a path: with the Redis store nothing is
lost, the client's retries (connection refused while the server is down) carry the walk on,
and every answer equals a walk on a server that never went down."""

from __future__ import annotations

import threading
import pytest

from scenepolicy_client import Client, RetryPolicy, RotateRequest


@pytest.fixture(scope="module")
def home(tmp_path_factory):
    from avd_fixture import write_avd_folder
    from scenepolicy.data.avd import load_home

    root = tmp_path_factory.mktemp("homes")
    return load_home(write_avd_folder(root, n_points=9, rooms=("bathroom", "kitchen", "bedroom"), image_size=16))


def _walk_plan(home):
    """Three paths one after another: (view, new_path) per node."""
    from scenepolicy.data.paths import generate_paths

    return [((int(p), int(k)), t == 0) for path in generate_paths(home, 3, 7, min_nodes=4, max_nodes=6)
            for t, (p, k) in enumerate(path)]


def _strip(a):
    return a.model_dump(exclude={"timings_ms"})


def _walk(c, robot, home, plan, on_rotate=None):
    first, final = [], []
    for t, (ref, new) in enumerate(plan):
        a = c.node(robot, home.image_path(ref), node_id=f"n{t}", new_path=new)
        first.append(a)
        if isinstance(a, RotateRequest):
            if on_rotate is not None:
                on_rotate(t)
            a = c.view(robot, a.node_id, home.image_path(home.rotated(ref, a.angle_deg // 30)))
        final.append(a)
    return first, final


def test_walk_survives_a_server_crash_mid_path(redis_server, shared_bundle, home, serve):
    plan = _walk_plan(home)
    redis_server.flush()
    server = serve(shared_bundle, store=redis_server.url)
    restarter = None
    try:
        retry = RetryPolicy(retries=60, backoff=0.05, backoff_max=0.5)
        with Client(server.url, retry=retry, deadline=60.0) as c:  # the restart takes seconds
            # the reference: robot "ref" walks the plan while the server stays up
            ref_first, ref_final = _walk(c, "ref", home, plan)
            ref_map = c.map("ref")
            cut = next((t for t, a in enumerate(ref_first) if t >= 2 and isinstance(a, RotateRequest)), None)
            assert cut is not None, "the walk needs a rotation after its second node (seed 8 rotates at path starts)"

            def crash(t):
                nonlocal restarter
                if t == cut:
                    # the server dies (SIGKILL) while this node awaits its view and comes back on
                    # the same port a moment later; the view request retries meanwhile
                    server.stop(kill=True)
                    restarter = threading.Timer(0.3, server.start)
                    restarter.start()

            first, final = _walk(c, "robot", home, plan, on_rotate=crash)
            assert server.starts == 2, "the restart did not happen"
            # a repeated request after the restart is answered from the store, not re-run
            again = c.node("robot", home.image_path(plan[-1][0]), node_id=f"n{len(plan) - 1}")
            m = c.map("robot")
    finally:
        if restarter is not None:
            restarter.join()

    strip = lambda a: a.model_dump(exclude={"timings_ms", "robot_id", "session_id"})  # noqa: E731
    assert [strip(a) for a in first] == [strip(a) for a in ref_first]
    assert [strip(a) for a in final] == [strip(a) for a in ref_final]
    assert strip(again) == strip(first[-1])
    assert [(n.node_id, n.label, n.score, n.decision, n.path) for n in m.nodes] == \
           [(n.node_id, n.label, n.score, n.decision, n.path) for n in ref_map.nodes]
    assert len(m.nodes) == len(plan) and m.pending is None
    assert [(e.source, e.target) for e in m.edges] == [(e.source, e.target) for e in ref_map.edges]
    assert len(m.edges) == len(plan) - 3  # consecutive nodes of each of the three paths

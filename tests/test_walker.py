"""The path walker of the replay, the load benchmark, the fleet load and the soak
(scenepolicy.clients.walker) against a real server on the tiny shared bundle: the views it sends
are the turns the service asked for, every answer passes its watched transport, a session ended
under the robot is reported and the node sent again on a new path, and a node whose pending view
the service lost is given up and said so."""

from __future__ import annotations

import asyncio

import httpx

from scenepolicy.clients.walker import WatchedTransport, walk_node, walk_node_sync, walker_client, walker_sync_client
from scenepolicy_client import Client, RotateRequest
from sdk_walks import path_of


def looker(home, ref, sent=None):
    def look(hops: int) -> bytes:
        if sent is not None:
            sent.append(hops)
        return home.image_path(home.rotated(ref, hops)).read_bytes()

    return look


def test_a_path_is_walked_with_the_turns_the_service_asks_for(server, home):
    path = path_of(home)
    answers: list[httpx.Response] = []

    async def walk():
        transport = WatchedTransport(lambda resp, seconds: answers.append(resp))
        async with walker_client(server.url, transport=transport) as client:
            return [await walk_node(client, "walker-clean", f"n{t}", looker(home, ref), new_path=t == 0)
                    for t, ref in enumerate(path)]

    walks = asyncio.run(walk())
    assert all(w.answer is not None and w.lost is None for w in walks)
    assert any(w.view_hops for w in walks), "the tiny bundle rotates at some node of the path"
    for w in walks:
        asked = [e.answer for e in w.exchanges[:-1]]
        assert all(isinstance(a, RotateRequest) for a in asked)
        assert [e.kind for e in w.exchanges] == ["node"] + ["view"] * len(w.view_hops)
        # each view is the sum of the turns asked so far, in 30-degree hops
        assert w.view_hops == [sum(a.angle_deg for a in asked[:i + 1]) // 30 for i in range(len(asked))]
        assert all(e.ms > 0 for e in w.exchanges)
    assert len(answers) == sum(len(w.exchanges) for w in walks)
    assert all(r.status_code == 200 for r in answers)
    with Client(server.url) as c:
        assert [n.node_id for n in c.map("walker-clean").nodes] == [f"n{t}" for t in range(len(path))]
        c.end("walker-clean")


def test_the_threads_walker_walks_as_the_async_one(server, home):
    """walk_node_sync (the load benchmark's robots are threads) sends the same requests and gets
    the same answers as walk_node."""
    path = path_of(home)

    async def walk_async():
        async with walker_client(server.url) as client:
            return [await walk_node(client, "walker-async", f"n{t}", looker(home, ref), new_path=t == 0)
                    for t, ref in enumerate(path)]

    with walker_sync_client(server.url) as client:
        threads = [walk_node_sync(client, "walker-sync", f"n{t}", looker(home, ref), new_path=t == 0)
                   for t, ref in enumerate(path)]
    asyncs = asyncio.run(walk_async())

    def seen(walks):
        return [(w.node_id, w.view_hops, [e.kind for e in w.exchanges], w.answer.decision, w.answer.label)
                for w in walks]

    assert seen(threads) == seen(asyncs)
    assert any(w.view_hops for w in threads)
    with Client(server.url) as c:
        c.end("walker-async")
        c.end("walker-sync")


def test_a_session_ended_under_the_robot_is_reported_and_the_node_sent_on_a_new_path(server, home):
    path = path_of(home)

    with walker_sync_client(server.url) as client:
        first = walk_node_sync(client, "walker-ended", "n0", looker(home, path[0]), new_path=True)
        httpx.delete(f"{server.url}/v1/robots/walker-ended")
        again = walk_node_sync(client, "walker-ended", "n1", looker(home, path[1]))
    assert first.lost is None and not first.session_gone
    assert again.lost == "session_lost" and again.session_gone
    assert again.answer is not None and again.answer.index == 1
    assert [e.kind for e in again.exchanges][0] == "node"
    with Client(server.url) as c:
        assert [n.node_id for n in c.map("walker-ended").nodes] == ["n1"]
        c.end("walker-ended")


def test_a_node_whose_pending_view_went_with_its_session_is_given_up(server, home):
    """The robot's session is ended while the service awaits the node's view."""
    path = path_of(home)

    async def walk():
        async with walker_client(server.url) as client:
            for t, ref in enumerate(path):
                plain = looker(home, ref)

                def look(hops: int, plain=plain) -> bytes:
                    if hops:
                        httpx.delete(f"{server.url}/v1/robots/walker-pending")
                    return plain(hops)

                w = await walk_node(client, "walker-pending", f"n{t}", look, new_path=True)
                if w.lost:
                    return w
        raise AssertionError("no node of the path was asked for a view")

    w = asyncio.run(walk())
    assert w.answer is None and w.view_hops == []
    assert w.lost == "session_lost" and w.session_gone and [e.kind for e in w.exchanges] == ["node"]


def test_a_robot_started_before_its_server_is_carried_over_by_the_retry_policy(shared_bundle, home, tmp_path):
    """Connection errors are retried (same node id, same bytes) until the server answers; each
    retry is passed to the hook."""
    import threading

    from scenepolicy.clients.local_server import ServerProcess, free_port

    port = free_port()
    retried, out = [], {}

    def robot():
        with walker_sync_client(f"http://127.0.0.1:{port}", on_retry=retried.append) as client:
            out["walk"] = walk_node_sync(client, "walker-early", "n0", looker(home, path_of(home)[0]), new_path=True)

    t = threading.Thread(target=robot)
    t.start()
    with ServerProcess(shared_bundle, tmp_path, port=port) as server:
        t.join(60)
        assert out["walk"].answer is not None and out["walk"].lost is None
        assert retried and {e.reason for e in retried} == {"connect_error"}
        assert all(e.path == "/v1/node" for e in retried)
        with Client(server.url) as c:
            assert [n.node_id for n in c.map("walker-early").nodes] == ["n0"]

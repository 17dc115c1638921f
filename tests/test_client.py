"""The Python SDK (clients/python) against a real server process (uvicorn on a free loopback
port, a tiny ONNX bundle): every method, sync and async, every result type, the typed errors,
retries and backoff, label_node, and the import without numpy/torch/onnxruntime/PIL."""

from __future__ import annotations

import asyncio
import io
import json
import re
import subprocess
import sys
import textwrap
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import scenepolicy_client as sc
from scenepolicy_client import (AsyncClient, Client, Ended, Inherit, NodeMap, Ready, Recognized, RetryPolicy,
                                RotateRequest)
from scenepolicy.clients.local_server import free_port
from sdk_walks import FakeRobot, path_of, walk

# The tiny bundle of seed 8 (conftest's shared_bundle) inherits often and rotates by +-60
# otherwise: every answer type (inherit; rotate then the view's label) comes up on these paths.
BUNDLE_SEED = 8


@pytest.fixture(scope="module")
def bundle(shared_bundle):
    """conftest's tiny shared-backbone bundle (seed 8)."""
    return shared_bundle


class Syncified:
    """An AsyncClient driven from a sync test: every coroutine method runs on one event loop,
    so the same scenario tests both clients."""

    def __init__(self, aclient: AsyncClient, loop: asyncio.AbstractEventLoop) -> None:
        self._c, self._loop = aclient, loop

    def another(self, **kw) -> "Syncified":
        return Syncified(AsyncClient(self._c.base_url, **kw), self._loop)

    def close(self) -> None:
        self._loop.run_until_complete(self._c.aclose())

    def __getattr__(self, name):
        attr = getattr(self._c, name)
        if not callable(attr):
            return attr

        def call(*a, **kw):
            return self._loop.run_until_complete(attr(*a, **kw))

        return call


class SyncClient(Client):
    def another(self, **kw) -> "SyncClient":
        return SyncClient(self.base_url, **kw)


@pytest.fixture(params=["sync", "async"])
def client(request, server):
    if request.param == "sync":
        c = SyncClient(server.url)
        yield c
        c.close()
    else:
        loop = asyncio.new_event_loop()
        c = Syncified(AsyncClient(server.url), loop)
        yield c
        c.close()
        loop.close()


# --------------------------------------------------------------------------- methods


def test_info_methods(client, bundle):
    assert client.health() == {"status": "ok"}
    r = client.ready()
    assert isinstance(r, Ready) and r.ready and r.store_ok and r.bundle.name == "tiny"
    assert r.provider == "CPUExecutionProvider"
    manifest = json.loads((bundle / "manifest.json").read_text())
    assert client.labels() == manifest["labels"]
    assert client.wait_ready(timeout=5).ready


def test_walk_node_view_map_end(client, home):
    robot = f"walker-{id(client) % 10000}"
    path = path_of(home)
    finals, firsts = walk(client, robot, home, path)
    kinds = {type(a).__name__ for a in firsts}
    assert {"Inherit", "RotateRequest"} <= kinds, f"tiny bundle seed {BUNDLE_SEED} no longer mixes answers: {kinds}"
    prev = None
    for t, (first, final) in enumerate(zip(firsts, finals)):
        assert first.robot_id == robot and first.node_id == f"n{t}" and first.index == t + 1
        assert first.bundle_version == "0.0.1" and first.timings_ms.decode > 0
        if t == 0:
            assert first.first_node and not isinstance(first, Inherit)
        if isinstance(first, RotateRequest):
            assert not first.done and first.status == "awaiting_view" and first.label is None
            assert first.angle_deg in (-60, -30, 30, 60)
            assert isinstance(final, Recognized) and final.done and final.decision == "rotate"
            assert final.angle_deg == first.angle_deg and final.recognized and final.classifier_runs == 1
            assert final.timings_ms.classifier > 0
        elif isinstance(first, Inherit):
            assert first.done and not first.recognized and first.classifier_runs == 0
            assert first.label == prev.label  # the belief's argmax carries over
        assert abs(sum(final.probs.values()) - 1) < 1e-6 and final.score == max(final.probs.values())
        prev = final

    m = client.map(robot)
    assert isinstance(m, NodeMap) and len(m) == len(path) and m.pending is None
    assert [n.node_id for n in m.nodes] == [f"n{t}" for t in range(len(path))]
    for t, (n, a) in enumerate(zip(m.nodes, finals)):
        assert (n.label, n.score, n.decision, n.angle_deg) == (a.label, a.score, a.decision, a.angle_deg)
        assert n.inherited == isinstance(a, Inherit)
        assert (n.pose.x, n.pose.y, n.pose.yaw) == (t, -t, 30 * path[t][1])
    assert [(e.source, e.target) for e in m.edges] == [(f"n{t}", f"n{t + 1}") for t in range(len(path) - 1)]
    assert m.node("n2").index == 3
    assert client.map_svg(robot).lstrip().startswith("<svg")

    ended = client.end(robot)
    assert isinstance(ended, Ended) and ended.deleted and ended.nodes == len(path)
    with pytest.raises(sc.UnknownRobot) as e:
        client.map(robot)
    assert e.value.status == 404 and e.value.code == "unknown_robot" and isinstance(e.value, sc.NotFound)


def test_image_forms_give_the_same_answer(client, home):
    """bytes, str/Path, a binary file, a PIL image, a numpy array (uint8 and float) of one view."""
    path = home.image_path((2, 5))
    with Image.open(path) as im:
        pixels = np.asarray(im.convert("RGB"))
    forms = {
        "bytes": path.read_bytes(), "str": str(path), "path": path, "file": io.BytesIO(path.read_bytes()),
        "pil": Image.fromarray(pixels), "array": pixels, "float_array": pixels.astype(np.float32) / 255.0,
    }
    answers = {}
    png = client.another(image_format="png")  # lossless, so the server sees the pixels of the JPEG
    for i, (name, img) in enumerate(forms.items()):
        c = png if name in ("pil", "array", "float_array") else client
        answers[name] = c.node(f"forms-{i}", img, node_id="x", new_path=True)
        c.end(f"forms-{i}")
    png.close()
    ref = answers["bytes"]
    for name, a in answers.items():
        assert (a.decision, a.angle_deg) == (ref.decision, ref.angle_deg), name
        assert a.model_dump(exclude={"robot_id", "timings_ms", "session_id"}) == ref.model_dump(exclude={"robot_id", "timings_ms", "session_id"}), name
    with pytest.raises(TypeError, match="cannot send int"):
        client.node("forms-x", 42)


def test_idempotent_repeat_and_generated_node_id(client, home):
    robot = f"idem-{id(client) % 10000}"
    img = home.image_path((0, 0)).read_bytes()
    a = client.node(robot, img, new_path=True)
    assert re.fullmatch(r"[0-9a-f]{32}", a.node_id)  # the SDK always sends a node_id
    b = client.node(robot, img, node_id=a.node_id, new_path=True)
    assert b.model_dump(exclude={"timings_ms"}) == a.model_dump(exclude={"timings_ms"})
    if isinstance(a, RotateRequest):
        v1 = client.view(robot, a.node_id, home.image_path((0, a.angle_deg // 30 % 12)))
        v2 = client.view(robot, a.node_id, home.image_path((0, a.angle_deg // 30 % 12)))
        assert v1.model_dump(exclude={"timings_ms"}) == v2.model_dump(exclude={"timings_ms"})
    assert len(client.map(robot)) == 1  # repeats did not advance the session
    client.end(robot)


# --------------------------------------------------------------------------- typed errors


def _png(w, h):
    buf = io.BytesIO()
    Image.new("RGB", (w, h), (10, 20, 30)).save(buf, format="PNG")
    return buf.getvalue()


def test_input_errors(client, home):
    img = home.image_path((0, 0)).read_bytes()
    cases = [
        (lambda: client.node("bad robot!", img), sc.InvalidRobotId, 422),
        (lambda: client.node("r-err", img, node_id="no/slash"), sc.InvalidNodeId, 422),
        (lambda: client.node("r-err", img, pose=(float("nan"), 0, 0)), sc.InvalidPose, 422),
        (lambda: client.node("r-err", img[:40]), sc.ImageCorrupt, 422),
        (lambda: client.node("r-err", b"GIF89a" + bytes(200)), sc.UnsupportedImageType, 415),
        (lambda: client.node("r-err", _png(4100, 8)), sc.ImageTooLarge, 413),
    ]
    for call, cls, status in cases:
        with pytest.raises(cls) as e:
            call()
        err = e.value
        assert err.status == status and err.code == cls.code and err.detail, (cls, err)
        assert isinstance(err, sc.ClientError) and isinstance(err, sc.ScenePolicyError)
    big = b"\xff\xd8\xff" + bytes(9 * 1024 * 1024)
    with pytest.raises(sc.BodyTooLarge) as e:  # refused before sending
        client.node("r-err", big)
    assert e.value.status is None and "max_image_bytes" in str(e.value)
    with pytest.raises(sc.BodyTooLarge) as e:  # the service's own 413
        Client(client.base_url, max_image_bytes=None, retry=0).node("r-err", big)
    assert e.value.status == 413 and e.value.code == "body_too_large"
    assert issubclass(sc.ImageCorrupt, sc.InvalidImage) and issubclass(sc.InvalidPose, sc.InvalidRequest)
    with pytest.raises(sc.UnknownRobot):
        client.map("r-err")  # no bad request created a session


def test_protocol_errors(client, home):
    robot = f"proto-{id(client) % 10000}"
    img = lambda p, k: home.image_path((p, k)).read_bytes()  # noqa: E731
    first = client.node(robot, img(0, 0), node_id="a", new_path=True)
    assert isinstance(first, RotateRequest), "seed 8: the first node of a path rotates"
    with pytest.raises(sc.ViewPending) as e:
        client.node(robot, img(1, 0), node_id="b")
    assert e.value.status == 409 and e.value.pending is not None and e.value.pending.node_id == "a"
    assert e.value.pending.angle_deg == first.angle_deg
    with pytest.raises(sc.UnknownNode) as e:
        client.view(robot, "zzz", img(0, 1))
    assert e.value.status == 404
    with pytest.raises(sc.NodeExists) as e:
        client.node(robot, img(3, 3), node_id="a")
    assert e.value.status == 409 and isinstance(e.value, sc.Conflict)
    b = client.node(robot, img(1, 0), node_id="b", abandon_pending=True)
    assert b.abandoned is not None and b.abandoned.node_id == "a"
    m = client.map(robot)
    assert m.node("a").view == "initial_abandoned"
    if isinstance(b, RotateRequest):
        client.view(robot, "b", img(1, b.angle_deg // 30 % 12))
    with pytest.raises(sc.NodeAlreadyLabelled) as e:
        client.view(robot, "a", img(0, 2))
    assert e.value.status == 409
    with pytest.raises(sc.UnknownRobot):
        client.view("nobody-here", "a", img(0, 2))
    client.end(robot)
    with pytest.raises(sc.UnknownRobot):
        client.end(robot)


def test_auth_session_limit_and_expiry(bundle, tmp_path, home, serve):
    """One server with API keys, room for one session and a 2 s TTL: 401, 403, 503 session_limit
    (retried with its Retry-After, then raised), 410 session_expired."""
    keys = tmp_path / "keys.json"
    keys.write_text(json.dumps({"key-for-robot-a": ["robot-a"], "admin-key-123": "*"}))
    env = {"SCENEPOLICY_KEYS_FILE": str(keys), "SCENEPOLICY_MAX_SESSIONS": "1", "SCENEPOLICY_TTL_S": "2",
           "SCENEPOLICY_RETRY_AFTER_S": "7"}
    img = home.image_path((0, 0)).read_bytes()
    s = serve(bundle, env=env)
    with Client(s.url) as anon:
        assert anon.health() == {"status": "ok"}
        with pytest.raises(sc.Unauthorized) as e:
            anon.node("robot-a", img)
        assert e.value.status == 401
        with pytest.raises(sc.Unauthorized):
            anon.labels()
    with Client(s.url, api_key="key-for-robot-a") as a:
        assert a.node("robot-a", img, new_path=True).robot_id == "robot-a"  # the one session
        with pytest.raises(sc.Forbidden) as e:
            a.node("robot-b", img)
        assert e.value.status == 403
        with pytest.raises(sc.Forbidden):
            a.map("robot-b")
    with Client(s.url, api_key="wrong-key-000") as w:
        with pytest.raises(sc.Unauthorized):
            w.map("robot-a")

    async def go(key):
        async with AsyncClient(s.url, api_key=key) as c:
            return await c.map("robot-a")

    m = asyncio.run(go("admin-key-123"))
    assert m.robot_id == "robot-a" and m.pending is not None  # the node sent with robot-a's key
    with pytest.raises(sc.Unauthorized):
        asyncio.run(go(None))
    # the header is configurable: the service also reads `Authorization: Bearer <key>`
    with Client(s.url, api_key="Bearer admin-key-123", api_key_header="Authorization") as b:
        assert b.map("robot-a").pending is not None

    # by default a Retry-After over the policy's retry_after_max (3 s) is not waited for: raised at once
    slept: list[float] = []
    with Client(s.url, api_key="admin-key-123", sleep=slept.append) as c:
        with pytest.raises(sc.SessionLimit) as e:
            c.node("robot-c", img, new_path=True)
        assert e.value.retry_after == 7.0 and slept == []
    with Client(s.url, api_key="admin-key-123", sleep=slept.append, deadline=None,
                retry=RetryPolicy(retries=2, backoff=0.1, jitter=0.0, retry_after_max=10.0)) as c:
        with pytest.raises(sc.SessionLimit) as e:
            c.node("robot-c", img, new_path=True)
        err = e.value
        assert err.status == 503 and err.code == "session_limit" and err.retry_after == 7.0
        assert isinstance(err, sc.ServiceUnavailable)
        assert slept == [7.0, 7.0]  # two retries, each waiting Retry-After (longer than the backoff)
        time.sleep(2.3)  # robot-a idles past the TTL (reading its map does not refresh it)
        with pytest.raises(sc.SessionExpired) as e:
            c.node("robot-a", home.image_path((1, 0)).read_bytes())
        assert e.value.status == 410
        restarted = c.node("robot-a", home.image_path((1, 0)).read_bytes(), new_path=True)
        assert restarted.index == 1 and restarted.first_node  # a new session


def test_store_unavailable_and_not_ready(bundle, home, serve):
    """A Redis store nobody listens on: the service runs but is not ready; node requests get 503
    store_unavailable, retried, then raised."""
    dead = f"redis://127.0.0.1:{free_port()}/0"
    s = serve(bundle, store=dead, wait=False)
    deadline = time.monotonic() + 60
    with Client(s.url, retry=RetryPolicy(retries=1, backoff=0.05)) as c:
        while True:
            try:
                r = c.ready()
                break
            except sc.TransportError:
                assert time.monotonic() < deadline, s.log_tail()
                time.sleep(0.2)
        assert isinstance(r, Ready) and r.ready is False and r.store_ok is False
        with pytest.raises(TimeoutError):
            c.wait_ready(timeout=0.3, interval=0.1)
        with pytest.raises(sc.StoreUnavailable) as e:
            c.node("robot-s", home.image_path((0, 0)))
        assert e.value.status == 503 and isinstance(e.value, sc.ServiceUnavailable)


def test_connection_errors_retry_with_exponential_backoff():
    slept: list[float] = []
    url = f"http://127.0.0.1:{free_port()}"  # nothing listens
    with Client(url, retry=RetryPolicy(retries=3, backoff=0.1, backoff_max=0.3, jitter=0.0), sleep=slept.append) as c:
        with pytest.raises(sc.TransportError) as e:
            c.labels()
    assert slept == [0.1, 0.2, 0.3]
    assert e.value.status is None and "4 attempt" in str(e.value)

    aslept: list[float] = []

    async def asleep(d):
        aslept.append(d)

    async def go():
        async with AsyncClient(url, retry=1, sleep=asleep) as c:
            await c.health()

    with pytest.raises(sc.TransportError):
        asyncio.run(go())
    assert len(aslept) == 1 and 0.2 <= aslept[0] <= 0.25  # default backoff 0.25 s, jitter up to 20 %


def test_unknown_codes_fall_back_by_status():
    e = sc.error_for(418, {"error": "teapot", "detail": "short and stout"})
    assert type(e) is sc.ClientError and e.code == "teapot" and e.status == 418
    e = sc.error_for(503, "plain text from a proxy")
    assert type(e) is sc.ServiceUnavailable and e.code == "http_503" and e.detail == "plain text from a proxy"
    # every code the service documents has its own class, under the base class of its status
    from scenepolicy.service.schemas import ERRORS as SERVICE_ERRORS

    assert SERVICE_ERRORS and set(SERVICE_ERRORS) <= set(sc.ERRORS), set(SERVICE_ERRORS) - set(sc.ERRORS)
    for code, (status, _) in SERVICE_ERRORS.items():
        base = sc.ServiceUnavailable if status == 503 else sc.ServerError if status >= 500 else sc.ClientError
        assert sc.ERRORS[code].code == code and issubclass(sc.ERRORS[code], base), (code, status)


def test_one_class_per_service_error_code_with_one_name():
    """ERRORS maps exactly the service's codes, each to the class named after it (session_limit ->
    SessionLimit), and no class is exported under a second name."""
    from scenepolicy.service.schemas import ERRORS as SERVICE_ERRORS

    assert set(sc.ERRORS) == set(SERVICE_ERRORS)
    for code, cls in sc.ERRORS.items():
        assert cls.code == code and cls.__name__ == "".join(w.capitalize() for w in code.split("_")), (code, cls)
        assert getattr(sc, cls.__name__) is cls
        e = sc.error_for(SERVICE_ERRORS[code][0], {"error": code, "detail": "x"})
        assert type(e) is cls and e.status == SERVICE_ERRORS[code][0]
    classes = [getattr(sc, n) for n in sc.__all__ if isinstance(getattr(sc, n), type)]
    assert len(classes) == len(set(classes)), "a class is exported under two names"
    assert not hasattr(sc, "TooManySessions")


# --------------------------------------------------------------------------- label_node


def test_label_node_sync_and_async(server, home):
    path = path_of(home, seed=5)
    with Client(server.url) as c:
        expected, _ = walk(c, "label-ref", home, path)
        c.end("label-ref")

        bot = FakeRobot(home)
        got = []
        for t, ref in enumerate(path):
            bot.at = ref
            got.append(c.label_node("label-sync", bot.capture, bot.rotate, node_id=f"n{t}", new_path=t == 0,
                                    turn_back=True))
            assert bot.at == ref  # turned back to the arrival heading
        assert bot.turns == [x for a in got if isinstance(a, Recognized) and a.decision == "rotate"
                             for x in (a.angle_deg, -a.angle_deg)]
        c.end("label-sync")

    async def go():
        bot = FakeRobot(home)

        async def capture():
            await asyncio.sleep(0)
            return bot.capture()

        out = []
        async with AsyncClient(server.url) as ac:
            for t, ref in enumerate(path):
                bot.at = ref
                out.append(await ac.label_node("label-async", capture, bot.rotate, node_id=f"n{t}", new_path=t == 0))
            await ac.end("label-async")
        return out

    got_async = asyncio.run(go())
    strip = lambda a: a.model_dump(exclude={"robot_id", "timings_ms", "session_id"})  # noqa: E731
    assert [strip(a) for a in got] == [strip(a) for a in expected] == [strip(a) for a in got_async]
    assert all(a.done for a in got)


def test_async_robots_in_parallel(server, home):
    """Several robots at once on one AsyncClient: each robot's answers equal its solo walk."""
    paths = [path_of(home, seed=s) for s in (11, 12, 13)]

    async def one(ac, robot, path):
        out = []
        for t, ref in enumerate(path):
            a = await ac.node(robot, home.image_path(ref), node_id=f"n{t}", new_path=t == 0)
            if isinstance(a, RotateRequest):
                a = await ac.view(robot, a.node_id, home.image_path(home.rotated(ref, a.angle_deg // 30)))
            out.append((a.label, a.score, a.decision))
        await ac.end(robot)
        return out

    async def go():
        async with AsyncClient(server.url) as ac:
            together = await asyncio.gather(*(one(ac, f"par-{i}", p) for i, p in enumerate(paths)))
            alone = [await one(ac, f"solo-{i}", p) for i, p in enumerate(paths)]
        return together, alone

    together, alone = asyncio.run(go())
    assert together == alone


# --------------------------------------------------------------------------- the install


def test_sdk_imports_and_works_without_numpy_torch_onnxruntime_pil(server, home):
    code = textwrap.dedent(f"""
        import sys
        BLOCKED = ("numpy", "torch", "onnxruntime", "PIL")

        class Block:
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] in BLOCKED:
                    raise ModuleNotFoundError(f"blocked: {{name}}", name=name)
                return None

        sys.meta_path.insert(0, Block())
        import scenepolicy_client as sc
        with sc.Client({server.url!r}) as c:
            a = c.node("no-numpy", {str(home.image_path((0, 0)))!r}, new_path=True)
            assert a.robot_id == "no-numpy", a
            assert c.labels()
            c.end("no-numpy")
        loaded = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)
        assert not loaded, loaded
        print("ok", type(a).__name__)
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.startswith("ok"), r.stdout + r.stderr


def test_distribution_depends_on_httpx_and_pydantic_only():
    from importlib.metadata import requires

    reqs = requires("scenepolicy-client") or []
    core = sorted(re.split(r"[<>=!~ ;\[]", r)[0].lower() for r in reqs if "extra ==" not in r)
    assert core == ["httpx", "pydantic"], reqs
    pyproject = Path(sc.__file__).resolve().parents[1] / "pyproject.toml"
    assert tomllib.loads(pyproject.read_text())["project"]["dependencies"] == ["httpx>=0.25", "pydantic>=2.5"]


def test_the_sdk_types_every_stage_the_service_times():
    """The SDK's ``Timings`` declares each stage of the service's answer schema, so a script reads
    ``answer.timings_ms.queued`` typed rather than as an untyped extra."""
    from scenepolicy.service.schemas import Timings as ServiceTimings
    from scenepolicy_client.models import Timings

    assert list(Timings.model_fields) == list(ServiceTimings.model_fields)

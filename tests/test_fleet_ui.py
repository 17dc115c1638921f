"""The fleet: ``GET /v1/robots``, ``GET /v1/robots/{id}/map/nodes`` and the page ``GET /ui``, against a
real ``scenepolicy serve`` with a keys file (real HTTP), while ``scenepolicy replay`` (what ``make
demo`` runs) walks two robots; the page in a real headless Chromium (Debian's ``chromium``, driven by
Playwright). Screenshots go under ``runs/ui/`` and are read back."""

from __future__ import annotations

import io
import json
import os
import shutil
import struct
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from PIL import Image

import requires
from avd_fixture import write_avd_folder
from scenepolicy.clients.local_server import ServerProcess

ROOT = Path(__file__).resolve().parents[1]
SHOTS = ROOT / "runs" / "ui"
KEY_A, KEY_B = "fleet-key-aaaa", "fleet-key-bbbb"
A, B = {"X-API-Key": KEY_A}, {"X-API-Key": KEY_B}
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]
VIEWPORT = {"width": 1400, "height": 1000}


def png(seed: int, size: int = 32) -> bytes:
    buf = io.BytesIO()
    Image.fromarray((np.random.default_rng(seed).random((size, size, 3)) * 255).astype(np.uint8)).save(buf, "PNG")
    return buf.getvalue()


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR", f"{path} is not a PNG"
    return struct.unpack(">II", data[16:24])


@pytest.fixture(scope="module")
def fleet_home(tmp_path_factory):
    return write_avd_folder(tmp_path_factory.mktemp("fleet_ui_home"), n_points=16,
                            rooms=("kitchen", "living_room", "bedroom", "bathroom"), image_size=24, seed=5)


@pytest.fixture(scope="module")
def keyed(shared_bundle, tmp_path_factory):
    """A server with two keys: A for the replay's robots, B for others."""
    folder = tmp_path_factory.mktemp("fleet_ui")
    keys = folder / "keys.json"
    keys.write_text(json.dumps({KEY_A: ["replay-*"], KEY_B: ["other-*"]}))
    with ServerProcess(shared_bundle, folder, env={"SCENEPOLICY_KEYS_FILE": str(keys)}) as s:
        yield s


def replay(server, home, paths: int, *extra) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "scenepolicy.cli", "replay", "--server", server.url, "--data", str(home),
                             "--paths", str(paths), "--robots", "2", "--api-key", KEY_A, "--keep-sessions", *extra],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def post_node(server, robot: str, headers: dict, seed: int) -> httpx.Response:
    return httpx.post(f"{server.url}/v1/robots/{robot}/nodes", content=png(seed), params={"new_path": "true"},
                      headers={**headers, "content-type": "image/png"}, timeout=30)


@pytest.fixture(scope="module")
def walked(keyed, fleet_home):
    """Two robots walked to the end by the replay (sessions kept), and one robot of key B."""
    for rid in ("replay-0", "replay-1", "other-1"):
        httpx.delete(f"{keyed.url}/v1/robots/{rid}", headers=A if rid.startswith("replay") else B)
    proc = replay(keyed, fleet_home, 4)
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, out
    assert post_node(keyed, "other-1", B, 1).status_code == 200
    return keyed


# ---- the API the page reads -------------------------------------------------------------------------
def test_robots_lists_only_the_robots_of_the_callers_key(walked):
    a = httpx.get(walked.url + "/v1/robots", headers=A).json()
    b = httpx.get(walked.url + "/v1/robots", headers=B).json()
    assert [r["robot_id"] for r in a["robots"]] == ["replay-0", "replay-1"] and a["total"] == 2 and a["next"] is None
    assert [r["robot_id"] for r in b["robots"]] == ["other-1"]
    for r in (httpx.get(walked.url + "/v1/robots"), httpx.get(walked.url + "/v1/robots", headers={"X-API-Key": "nope-nope-nope"})):
        assert r.status_code == 401 and r.json()["error"] == "unauthorized"


def test_robot_summary_matches_its_map(walked):
    for s in httpx.get(walked.url + "/v1/robots", headers=A).json()["robots"]:
        m = httpx.get(f"{walked.url}/v1/robots/{s['robot_id']}/map", headers=A).json()
        nodes = m["nodes"]
        assert s["nodes"] == len(nodes) > 0 and s["session_id"] == m["session_id"]
        assert s["last_seen"] == m["updated_at"] and s["created_at"] == m["created_at"]
        labels: dict[str, int] = {}
        for n in nodes:
            labels[n["label"]] = labels.get(n["label"], 0) + 1
        assert s["labels"] == labels
        assert s["decisions"] == {d: sum(n["decision"] == d for n in nodes) for d in ("inherit", "recognize", "rotate")}
        assert s["paths"] == len({n["path"] for n in nodes})
        t = s["answer_ms"]
        assert t["n"] > 0 and 0 < t["p50"] <= t["p99"]


def test_robots_pages_follow_one_another(walked):
    first = httpx.get(walked.url + "/v1/robots", params={"limit": 1}, headers=A).json()
    assert [r["robot_id"] for r in first["robots"]] == ["replay-0"] and first["next"] == "replay-0"
    second = httpx.get(walked.url + "/v1/robots", params={"limit": 1, "after": first["next"]}, headers=A).json()
    assert [r["robot_id"] for r in second["robots"]] == ["replay-1"] and second["next"] is None


def test_map_nodes_pages_are_the_map_after_an_index(walked):
    m = httpx.get(walked.url + "/v1/robots/replay-0/map", headers=A).json()
    got, after = [], -1
    while True:
        page = httpx.get(walked.url + "/v1/robots/replay-0/map/nodes", params={"after_index": after, "limit": 3}, headers=A).json()
        assert len(page["nodes"]) <= 3 and page["session_id"] == m["session_id"]
        got += page["nodes"]
        if not page["more"]:
            break
        after = page["nodes"][-1]["index"]
    assert [n["node_id"] for n in got] == [n["node_id"] for n in m["nodes"]]
    assert [{k: n.get(k) for k in mn} for n, mn in zip(got, m["nodes"])] == m["nodes"]  # the map's fields, and more
    assert page["last_index"] == m["nodes"][-1]["index"] and page["first_index"] == m["nodes"][0]["index"]
    assert page["nodes_in_map"] == len(m["nodes"])
    recent = got[-1]
    assert recent["timings_ms"]["initial"]["total"] > 0  # the stored answer's stage times
    edges = {(e["source"], e["target"]) for e in m["edges"]}
    assert edges == {(e["source"], e["target"]) for e in httpx.get(walked.url + "/v1/robots/replay-0/map/nodes",
                                                                     params={"limit": 2000}, headers=A).json()["edges"]}
    tail = httpx.get(walked.url + "/v1/robots/replay-0/map/nodes", params={"after_index": recent["index"]}, headers=A).json()
    assert tail["nodes"] == [] and tail["more"] is False


@pytest.mark.parametrize("path, params, headers, status, code", [
    ("/v1/robots/other-1/map/nodes", {}, A, 403, "forbidden"),
    ("/v1/robots/replay-9/map/nodes", {}, A, 404, "unknown_robot"),
    ("/v1/robots/replay-0/map/nodes", {"after_index": "x"}, A, 422, "invalid_parameter"),
    ("/v1/robots/replay-0/map/nodes", {"limit": 0}, A, 422, "invalid_parameter"),
    ("/v1/robots/replay-0/map/nodes", {"limit": 100000}, A, 422, "invalid_parameter"),
    ("/v1/robots", {"limit": 201}, A, 422, "invalid_parameter"),
    ("/v1/robots", {"after": "../x"}, A, 422, "invalid_parameter"),
    ("/ui", {}, {}, 401, "unauthorized"),
    ("/ui", {"key": "wrong-wrong-wrong"}, {}, 401, "unauthorized"),
])
def test_bad_requests_are_json_4xx(walked, path, params, headers, status, code):
    r = httpx.get(walked.url + path, params=params, headers=headers)
    assert r.status_code == status and r.headers["content-type"] == "application/json", r.text
    assert r.json()["error"] == code


def test_ui_is_one_self_contained_page_with_a_strict_policy(walked):
    for r in (httpx.get(walked.url + "/ui", headers=A), httpx.get(walked.url + "/ui", params={"key": KEY_A})):
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    html = r.text
    csp = r.headers["content-security-policy"]
    assert "default-src 'none'" in csp and "connect-src 'self'" in csp and "unsafe" not in csp
    assert r.headers["referrer-policy"] == "no-referrer" and r.headers["cache-control"] == "no-store"
    assert "<script src" not in html and "<link" not in html and "<!--SCRIPT-->" not in html
    hosts = {u for u in __import__("re").findall(r"https?://[^\s\"'<>)]+", html)}
    assert hosts <= {"http://www.w3.org/2000/svg"}, hosts  # the SVG namespace, never fetched


def test_ui_off_with_the_setting(shared_bundle, serve):
    s = serve(shared_bundle, args=("--no-ui",))
    r = httpx.get(s.url + "/ui")
    assert r.status_code == 404 and r.json()["error"] == "not_found"
    assert httpx.get(s.url + "/v1/robots").json()["robots"] == []  # the API stays


def test_ui_ships_in_the_package():
    from scenepolicy.service.routes import fleet

    assert {p.name for p in fleet.STATIC.iterdir()} >= {"ui.html", "ui.js", "ui.css"}
    assert "static/*" in (ROOT / "setup.py").read_text()


# ---- the page in Chromium -----------------------------------------------------------------------------
def chromium():
    """Playwright's Chromium driver on Debian's chromium (no browser download)."""
    pw = requires.module("playwright.sync_api", requires.DEV_EXTRA)
    exe = shutil.which("chromium") or ("/usr/bin/chromium" if os.path.exists("/usr/bin/chromium") else None)
    requires.tool(exe, "chromium", "apt-get install chromium; .ci/run installs it")
    return pw, exe


def test_page_in_chromium_follows_two_walking_robots(keyed, fleet_home):
    pw, exe = chromium()
    for rid, h in (("replay-0", A), ("replay-1", A), ("replay-u", A), ("other-1", B)):
        httpx.delete(f"{keyed.url}/v1/robots/{rid}", headers=h)
    assert post_node(keyed, "other-1", B, 2).status_code == 200  # a robot of another key
    SHOTS.mkdir(parents=True, exist_ok=True)
    walker = replay(keyed, fleet_home, 400)  # walks for about a minute; ended below
    try:
        with pw.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=exe, args=CHROMIUM_FLAGS)  # a new empty profile folder
            try:
                page = browser.new_page(viewport=VIEWPORT)
                errors: list[str] = []
                page.on("pageerror", lambda e: errors.append(str(e)))
                page.goto(f"{keyed.url}/ui?key={KEY_A}")
                assert "key=" not in page.url  # the key left the address bar
                for rid in ("replay-0", "replay-1"):
                    page.wait_for_selector(f'#robots tr[data-robot="{rid}"]', timeout=30_000)
                rows = page.eval_on_selector_all("#robots tbody tr", "rs => rs.map(r => r.dataset.robot)")
                assert sorted(rows) == ["replay-0", "replay-1"], rows
                assert httpx.get(keyed.url + "/v1/robots", headers=B).json()["robots"][0]["robot_id"] == "other-1"

                page.click('#robots tr[data-robot="replay-0"]')
                count = "+document.getElementById('map').dataset.nodes || 0"
                page.wait_for_function(f"() => ({count}) > 0", timeout=30_000)
                n1 = page.evaluate(f"() => {count}")
                page.wait_for_function(f"() => ({count}) > {n1}", timeout=30_000)  # the map grows as the robot walks
                n2 = page.evaluate(f"() => {count}")
                assert n2 > n1 > 0
                assert walker.poll() is None, "the replay ended before the page saw the map grow"

                page.wait_for_selector("#map line.turn", timeout=30_000)
                walker.terminate()  # the map stops changing: what the pointer is on stays
                walker.wait(30)
                page.wait_for_timeout(2500)
                # a turned node on top of any other at its place (a revisited point stacks its nodes)
                node_id = page.evaluate("""() => {
                  for (const t of document.querySelectorAll('#map line.turn')) {
                    const c = document.querySelector(`#map circle.node[data-node="${t.dataset.node}"]`), b = c.getBoundingClientRect();
                    if (document.elementFromPoint(b.x + b.width / 2, b.y + b.height / 2) === c) return t.dataset.node;
                  }
                  return null; }""")
                assert node_id, "no turned node is on top"
                turn = page.query_selector(f'#map line.turn[data-node="{node_id}"]')
                angle = int(turn.get_attribute("data-angle"))
                m = httpx.get(keyed.url + "/v1/robots/replay-0/map", headers=A).json()
                node = next(n for n in m["nodes"] if n["node_id"] == node_id)
                assert node["decision"] == "rotate" and node["angle_deg"] == angle
                circle = page.query_selector(f'#map circle.node[data-node="{node_id}"]')
                assert float(turn.get_attribute("x1")) == pytest.approx(float(circle.get_attribute("cx")))
                assert float(turn.get_attribute("y1")) == pytest.approx(float(circle.get_attribute("cy")))
                n_turns = page.eval_on_selector_all("#map line.turn", "ls => ls.length")
                n_circles = page.eval_on_selector_all("#map circle.node", "cs => cs.length")
                assert n_circles == len(m["nodes"])  # every node of the map, once the page caught up
                assert n_turns == sum(n["decision"] == "rotate" for n in m["nodes"]) > 0

                circle.hover()
                page.wait_for_selector("#tip:not([hidden])")
                tip = page.inner_text("#tip")
                for text in (node_id, node["label"], "rotate", "probs", "initial ms", "total"):
                    assert text in tip, (text, tip)

                paths = page.eval_on_selector_all("#path option", "os => os.map(o => o.value)")
                assert "0" in paths
                everything = page.evaluate(f"() => {count}")
                page.select_option("#path", "0")
                page.wait_for_function(f"() => ({count}) > 0 && ({count}) < {everything}")  # path 0 alone
                page.select_option("#path", "")

                # a robot whose nodes are all below its unknown threshold: marked unknown on the map
                for i in range(4):
                    r = httpx.post(f"{keyed.url}/v1/robots/replay-u/nodes", content=png(50 + i),
                                   params={"new_path": str(i == 0).lower(), "abandon_pending": "true", "unknown_below": "0.99"},
                                   headers={**A, "content-type": "image/png"}, timeout=30)
                    assert r.status_code == 200, r.text
                mu = httpx.get(keyed.url + "/v1/robots/replay-u/map", headers=A).json()
                assert mu["nodes"] and all(n["label"] == "unknown" for n in mu["nodes"])
                page.wait_for_selector('#robots tr[data-robot="replay-u"]', timeout=30_000)
                page.click('#robots tr[data-robot="replay-u"]')
                page.wait_for_function(f"() => ({count}) == {len(mu['nodes'])}", timeout=30_000)
                assert page.eval_on_selector_all("#map circle.node.unknown", "cs => cs.length") == len(mu["nodes"])
                assert page.eval_on_selector_all("#map text.unknown-mark", "ts => ts.length") == len(mu["nodes"])
                assert "unknown" in page.inner_text('#robots tr[data-robot="replay-u"]')
                page.click('#robots tr[data-robot="replay-0"]')
                page.wait_for_function(f"() => ({count}) == {len(m['nodes'])}", timeout=30_000)

                whole, map_only = SHOTS / "fleet.png", SHOTS / "fleet_map.png"
                page.mouse.move(0, 0)
                page.screenshot(path=str(whole))
                page.locator("#map").screenshot(path=str(map_only))
                assert errors == [], errors
            finally:
                browser.close()
    finally:
        walker.terminate()
        walker.wait(30)
    assert whole.stat().st_size > 10_000 and png_size(whole) == (VIEWPORT["width"], VIEWPORT["height"])
    assert map_only.stat().st_size > 5_000 and png_size(map_only) == (902, 602)  # the 900x600 map and its border
    shot = np.asarray(Image.open(whole).convert("RGB"))
    assert len(np.unique(shot.reshape(-1, 3), axis=0)) > 50  # a drawn page, not a blank one


def test_fleet_reads_past_their_share_wait_then_get_fleet_busy(shared_bundle, serve):
    """With a tiny share, one listing debits seconds of the reads' clock: the next ones wait on the
    event loop, and past 64 waiting the next gets 503 fleet_busy with Retry-After at once, while
    the frame routes answer as before."""
    from concurrent.futures import ThreadPoolExecutor

    s = serve(shared_bundle, args=("--fleet-read-share", "0.0001"))
    assert post_node(s, "paced-1", {}, 3).status_code == 200
    assert httpx.get(s.url + "/v1/robots").status_code == 200  # within the burst

    def get(_):
        try:
            return httpx.get(s.url + "/v1/robots", timeout=4)
        except httpx.TimeoutException:
            return None  # waiting its turn

    with ThreadPoolExecutor(80) as pool:
        answers = list(pool.map(get, range(80)))
    busy = [r for r in answers if r is not None and r.status_code == 503]
    assert busy and all(r.json()["error"] == "fleet_busy" and int(r.headers["retry-after"]) >= 1 for r in busy)
    assert all(r is None or r.status_code in (200, 503) for r in answers)
    assert post_node(s, "paced-2", {}, 4).status_code == 200  # robots are not paced
    assert httpx.get(s.url + "/healthz").status_code == 200


@pytest.mark.parametrize("kind", ["redis", "cluster"])
def test_robots_are_listed_from_every_store(kind, shared_bundle, serve, redis_server, tmp_path):
    """The listing reads each store's live index: one Redis (``live``) and Redis Cluster (its buckets);
    an ended session leaves it."""
    if kind == "redis":
        redis_server.flush()
        s = serve(shared_bundle, store=redis_server.url)
        listed = lambda: [r["robot_id"] for r in httpx.get(s.url + "/v1/robots").json()["robots"]]  # noqa: E731
        return _listing_follows_sessions(s, listed)
    from scenepolicy.clients.local_cluster import LocalCluster

    with LocalCluster(tmp_path / "cluster") as c:
        s = serve(shared_bundle, store=c.url)
        listed = lambda: [r["robot_id"] for r in httpx.get(s.url + "/v1/robots").json()["robots"]]  # noqa: E731
        _listing_follows_sessions(s, listed)


def _listing_follows_sessions(s, listed) -> None:
    for i, rid in enumerate(("store-b", "store-a", "store-c")):
        assert post_node(s, rid, {}, 10 + i).status_code == 200
    assert listed() == ["store-a", "store-b", "store-c"]
    assert httpx.delete(s.url + "/v1/robots/store-b").status_code == 200
    assert listed() == ["store-a", "store-c"]
    page = httpx.get(s.url + "/v1/robots/store-a/map/nodes").json()
    assert len(page["nodes"]) == page["nodes_in_map"] and page["nodes_in_map"] + (page["pending"] is not None) == 1


def test_a_listing_counts_a_bounded_number_of_records(shared_bundle, monkeypatch):
    """Each listing parses at most RECORDS_PER_READ map records: a big map's summary says
    complete: false until later listings have counted it all, then equals the map (in process,
    FastAPI's TestClient, the budget lowered to 4)."""
    from fastapi.testclient import TestClient

    from scenepolicy.service.app import create_app
    from scenepolicy.service.routes import fleet
    from scenepolicy.service.settings import Settings

    monkeypatch.setattr(fleet, "RECORDS_PER_READ", 4)
    with TestClient(create_app(Settings(bundle=shared_bundle))) as c:
        for i in range(11):
            r = c.post("/v1/robots/count-1/nodes", content=png(100 + i), params={"abandon_pending": "true"},
                       headers={"content-type": "image/png"})
            assert r.status_code == 200, r.text
        m = c.get("/v1/robots/count-1/map").json()
        seen = []
        for _ in range(10):
            s = c.get("/v1/robots").json()["robots"][0]
            seen.append(sum(s["decisions"].values()))
            if s["complete"]:
                break
        assert seen[0] == 4 and seen[1] == 8 and s["complete"] and len(seen) == -(-len(m["nodes"]) // 4)
        assert s["decisions"] == {d: sum(n["decision"] == d for n in m["nodes"]) for d in ("inherit", "recognize", "rotate")}

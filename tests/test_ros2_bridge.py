"""The ROS 2 bridge's logic (clients/ros2/scenepolicy_ros2/bridge.py) without ROS: frames,
triggers, turns through a Nav2-Spin-like action or a callback, REP 103 angles, and whole nodes
against a real server with a simulated robot whose camera keeps publishing."""

from __future__ import annotations

import io
import json
import math
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "clients" / "ros2"))

from scenepolicy_ros2.bridge import (RAW_ENCODINGS, UNKNOWN, Bridge, BridgeConfig, BridgeError,  # noqa: E402
                                     CallbackTurner, LatestFrame, OnceLog, SpinTurner, check_raw, classification,
                                     frame_bytes, label_info, label_message, load_callback, parse_trigger,
                                     quaternion_to_yaw, raw_to_jpeg, spin_time_allowance)
from scenepolicy_client import Client, Recognized  # noqa: E402
from sdk_walks import path_of, walk  # noqa: E402


def _jpeg(colour=(200, 10, 10)) -> bytes:
    buf = io.BytesIO()
    Image.new("RGB", (8, 8), colour).save(buf, format="JPEG")
    return buf.getvalue()


@pytest.mark.parametrize("theta", [0.0, 0.3, math.pi / 2, -2.0, math.pi - 1e-6])
def test_quaternion_to_yaw(theta):
    assert quaternion_to_yaw(0.0, 0.0, math.sin(theta / 2), math.cos(theta / 2)) == pytest.approx(theta, abs=1e-9)


def test_frame_bytes_accepts_jpeg_and_png_only():
    jpg = _jpeg()
    buf = io.BytesIO()
    Image.new("RGB", (4, 4)).save(buf, format="PNG")
    assert frame_bytes("jpeg", jpg) == jpg
    assert frame_bytes("bgr8; jpeg compressed bgr8", bytearray(jpg)) == jpg
    assert frame_bytes("png", list(buf.getvalue())) == buf.getvalue()
    with pytest.raises(BridgeError, match="neither JPEG nor PNG: publish the camera through image_transport's 'compressed'"):
        frame_bytes("bgr8", b"\x00" * 12)
    with pytest.raises(BridgeError, match="compressed depth image"):
        frame_bytes("16UC1; compressedDepth", b"\x00" * 12)


@pytest.mark.parametrize("text, expected", [
    ("", (None, False)), ("  n17 ", ("n17", False)), ('{"node_id": "n3", "new_path": true}', ("n3", True)),
    ('{"new_path": false}', (None, False)),
])
def test_parse_trigger(text, expected):
    assert parse_trigger(text) == expected


@pytest.mark.parametrize("text, match", [
    ('{"node_id": 3}', "node_id must be a string"), ('{"new_path": "yes"}', "new_path true or false"),
    ('{"node": "x"}', "expected"), ("{oops", "not valid JSON"),
])
def test_parse_trigger_errors(text, match):
    with pytest.raises(BridgeError, match=match):
        parse_trigger(text)


def test_latest_frame_waits_for_a_newer_one():
    frames = LatestFrame()
    frames.put("jpeg", _jpeg((1, 2, 3)))
    old = frames.latest()
    threading.Timer(0.1, lambda: frames.put("jpeg", _jpeg((250, 250, 250)))).start()
    t0 = time.monotonic()
    got = frames.wait_newer(old.received, timeout=2.0)
    assert got != old.data and time.monotonic() - t0 >= 0.09
    with pytest.raises(BridgeError, match=r"no camera frame newer than the turn within 0.1 s \(the newest is"):
        frames.wait_newer(time.monotonic(), timeout=0.1)
    with pytest.raises(BridgeError, match="no frame yet"):
        LatestFrame().wait_newer(0.0, timeout=0.05)


def test_spin_turner_sends_rep103_goals_and_reports_failures():
    goals = []
    ok = SpinTurner(lambda yaw, allow: goals.append((yaw, allow)) or (True, "status 4"), max_angular_speed=0.5)
    ok.turn(math.pi / 6)
    ok.turn(0.0)                                 # no goal for a zero turn
    assert goals == [(pytest.approx(math.pi / 6), pytest.approx(2 * (math.pi / 6) / 0.5 + 5.0))]
    assert spin_time_allowance(-math.pi / 3, 1.0) == pytest.approx(2 * math.pi / 3 + 5.0)
    bad = SpinTurner(lambda yaw, allow: (False, "status 6"), max_angular_speed=0.5)
    with pytest.raises(BridgeError, match=r"Nav2 Spin by -60 degrees failed \(status 6\)"):
        bad.turn(-math.pi / 3)


def test_callback_turner_and_loader():
    assert load_callback("math:radians") is math.radians
    got = []
    CallbackTurner(got.append).turn(0.5)
    assert got == [0.5]
    with pytest.raises(BridgeError, match=r"turn callback failed turning by \+0.500 rad \(ZeroDivisionError"):
        CallbackTurner(lambda r: 1 / 0).turn(0.5)
    for spec, match in [("math.radians", "expected 'package.module:function'"), ("no_such_mod_x:f", "cannot import"),
                        ("math:no_such_fn", "has no function")]:
        with pytest.raises(BridgeError, match=match):
            load_callback(spec)


@pytest.mark.parametrize("kw, match", [
    ({"turn": "wheels"}, "use 'spin'"), ({"turn": "callback"}, "needs turn_callback"),
    ({"max_angular_speed": 0.0}, "must be > 0 rad/s"), ({"frame_timeout_s": 0}, "frame_timeout_s=0"),
])
def test_config_errors(kw, match):
    with pytest.raises(BridgeError, match=match):
        BridgeConfig(**kw).check()


def test_bridge_module_does_not_import_rclpy():
    code = ("import sys; sys.path.insert(0, 'clients/ros2'); import scenepolicy_ros2.bridge; "
            "bad = [m for m in ('rclpy', 'torch', 'onnxruntime') if m in sys.modules]; sys.exit(str(bad) if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr + r.stdout
    compile((ROOT / "clients/ros2/scenepolicy_ros2/node.py").read_text(), "node.py", "exec")  # the shell parses


# ----------------------------------------------------------------------------- whole nodes




class SimRobot:
    """A robot in the home: its camera publishes the view it faces every 10 ms; a Spin goal
    (REP 103 radians, counter-clockwise positive) turns it in 30-degree views after a delay."""

    def __init__(self, home, frames: LatestFrame, fail_turns: int = 0):
        self.home, self.frames, self.at, self.goals, self.fail_turns = home, frames, None, [], fail_turns
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._camera, daemon=True)

    def _camera(self):
        while not self._stop.is_set():
            if self.at is not None:
                self.frames.put("jpeg", self.home.image_path(self.at).read_bytes())
            time.sleep(0.01)

    def send_goal(self, target_yaw: float, allowance: float) -> tuple[bool, str]:
        self.goals.append(target_yaw)
        if self.fail_turns:
            self.fail_turns -= 1
            return False, "status 6"
        time.sleep(0.05)
        hops = -math.degrees(target_yaw) / 30.0     # +30 degrees counter-clockwise = one view back
        assert abs(hops - round(hops)) < 1e-9
        self.at = self.home.rotated(self.at, int(round(hops)))
        return True, "status 4"

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()


def test_bridge_labels_a_path_like_the_service_walk(server, home):
    path = path_of(home, seed=5)
    with Client(server.url) as ref:
        expected, _ = walk(ref, "ros-ref", home, path)
        ref.end("ros-ref")
    assert any(a.decision == "rotate" for a in expected)

    frames, sent, logs = LatestFrame(), [], []
    with SimRobot(home, frames) as bot:
        bridge = Bridge(BridgeConfig(service_url=server.url, robot_id="ros-1", settle_s=0.03, turn_back=True),
                        frames, SpinTurner(bot.send_goal, 0.5), lambda topic, fields: sent.append((topic, fields)),
                        pose=lambda: (1.0, 2.0, math.pi / 2), log=logs.append, now=lambda: (1234, 500))
        for t, view in enumerate(path):
            bot.at = view
            time.sleep(0.03)                       # the camera has seen the new node
            text = bridge.on_trigger(f"n{t}")
            assert text is not None, logs
            assert bot.at == view                  # turned back to the arrival heading
    assert not logs
    got = [json.loads(fields["data"]) for topic, fields in sent if topic == "details"]
    assert [(g["node_id"], g["label"], g["decision"], g["angle_deg"]) for g in got] == \
        [(a.node_id, a.label, a.decision, a.angle_deg) for a in expected]
    for g, a in zip(got, expected):
        assert g["probs"] == pytest.approx(a.probs)
        assert g["pose"] == {"x": 1.0, "y": 2.0, "yaw": pytest.approx(math.pi / 2)}
        assert g["turn_rad"] == (None if a.angle_deg is None else pytest.approx(-math.radians(a.angle_deg)))
        assert g["stamp"] == pytest.approx(1234.0000005)                 # the node's clock, not the wall clock
    classifications = [fields for topic, fields in sent if topic == "labels"]
    assert [c["results"][0]["class_id"] for c in classifications] == [a.label for a in expected]
    assert all(c["header"] == {"stamp": {"sec": 1234, "nanosec": 500}, "frame_id": "base_link"} for c in classifications)
    # the class map is sent once (latched), then a map per node
    assert [topic for topic, _ in sent if topic in ("label_info", "map")] == ["label_info"] + ["map"] * len(path)
    last_map = [fields for topic, fields in sent if topic == "map"][-1]
    spheres = [m for m in last_map["markers"] if m["ns"] == "scenepolicy_nodes"]
    assert len(spheres) == len(path) and all(m["pose"]["position"]["x"] == 1.0 for m in spheres)
    assert bridge.status.diagnostic(server.url)[:2] == ("OK", "service reachable")
    assert bridge.status.nodes_labelled == len(path) and bridge.status.last_latency_ms > 0
    turns = [x for a in expected if isinstance(a, Recognized) and a.decision == "rotate"
             for x in (-math.radians(a.angle_deg), math.radians(a.angle_deg))]
    assert bot.goals == pytest.approx(turns)
    with Client(server.url) as c:
        m = c.map("ros-1")
        assert [n.pose.yaw for n in m.nodes] == pytest.approx([-90.0] * len(path))   # REP 103 yaw pi/2, service degrees
        c.end("ros-1")


def test_bridge_survives_a_failed_turn(server, home):
    path = path_of(home, seed=5)
    with Client(server.url) as ref:
        _, firsts = walk(ref, "ros-ref2", home, path)
        ref.end("ros-ref2")
    k = next(i for i, a in enumerate(firsts) if a.decision == "rotate")
    frames, published, logs = LatestFrame(), [], []
    with SimRobot(home, frames, fail_turns=1) as bot:
        bridge = Bridge(BridgeConfig(service_url=server.url, robot_id="ros-2", settle_s=0.0, turn_back=False),
                        frames, SpinTurner(bot.send_goal, 0.5), lambda topic, fields: published.append(topic),
                        log=logs.append)
        for t, view in enumerate(path[: k + 2]):
            bot.at = view
            time.sleep(0.03)
            out = bridge.on_trigger(json.dumps({"node_id": f"m{t}", "new_path": t == 0}))
            assert (out is None) == (t == k), (t, k, logs)
            if t == k:
                level, message, values = bridge.status.diagnostic(server.url)
                assert level == "WARN" and message.startswith(f"node m{k} not labelled: Nav2 Spin by")
                assert values["reachable"] == "yes"
    assert len(logs) == 1 and logs[0].startswith(f"scenepolicy: node m{k} not labelled: Nav2 Spin by") and "\n" not in logs[0]
    with Client(server.url) as c:
        nodes = c.map("ros-2").nodes
        c.end("ros-2")
    by_id = {n.node_id: n for n in nodes}
    assert by_id[f"m{k}"].view == "initial_abandoned"          # labelled from its first image, map went on
    assert len(nodes) == k + 2


def test_bridge_without_frames_logs_and_publishes_nothing(server):
    published, logs = [], []
    bridge = Bridge(BridgeConfig(service_url=server.url, robot_id="ros-3"), LatestFrame(),
                    CallbackTurner(lambda r: None), lambda topic, fields: published.append(topic), log=logs.append)
    assert bridge.on_trigger("") is None and not published
    assert logs == ["scenepolicy: no camera frame on camera/image_raw/compressed yet: node not labelled"]
    assert bridge.on_trigger("{bad") is None and "not valid JSON" in logs[-1]
    assert bridge.trigger() == (False, "no camera frame on camera/image_raw/compressed yet")


def test_label_message_fields():
    r = Recognized.model_validate({
        "robot_id": "r", "node_id": "n1", "index": 1, "path": 0, "decision": "rotate", "action": "rotate_+30",
        "angle_deg": 30, "status": "done", "label": "kitchen", "score": 0.8, "recognized": True, "first_node": True,
        "probs": {"kitchen": 0.8, "bedroom": 0.2}, "classifier_runs": 1, "q": [0, 0, 0, 0, 0, 0],
        "timings_ms": {"decode": 1, "policy": 1, "classifier": 1, "total": 3},
        "bundle": {"name": "b", "version": "1", "policy_kind": "shared_backbone", "precision": "fp32"}})
    msg = json.loads(label_message(r, "r", (1.0, 2.0, 0.5), 123.0))
    assert msg == {"robot_id": "r", "node_id": "n1", "label": "kitchen", "score": 0.8,
                   "probs": {"kitchen": 0.8, "bedroom": 0.2}, "decision": "rotate", "angle_deg": 30,
                   "turn_rad": pytest.approx(-math.pi / 6), "recognized": True, "unknown": False,
                   "pose": {"x": 1.0, "y": 2.0, "yaw": 0.5}, "stamp": 123.0}


# ----------------------------------------------------------------------------- the trigger's frame

def test_a_trigger_labels_a_frame_received_after_it(server, home):
    """A robot publishes its new view and the trigger together; the trigger may arrive first.
    The bridge must wait for that frame, not label the one from before the trigger. Which frame
    the service got shows in the turn it asks for: the tiny bundle turns one way or the other
    depending on the image."""
    views = home.all_views()
    with Client(server.url) as c:
        first = {v: c.node(f"ref-trig-{i}", home.image_path(v), new_path=True) for i, v in enumerate(views[:24])}
    old = next(v for v, a in first.items() if a.decision == "rotate" and a.angle_deg < 0)
    new = next(v for v, a in first.items() if a.decision == "rotate" and a.angle_deg > 0)
    frames, turns = LatestFrame(), []
    bridge = Bridge(BridgeConfig(service_url=server.url, robot_id="ros-trig", settle_s=0.0, frame_timeout_s=2.0,
                                 turn_back=False),
                    frames, CallbackTurner(turns.append), lambda topic, fields: None, log=print)
    frames.put("jpeg", home.image_path(old).read_bytes())        # the view before the robot moved
    stop = threading.Event()

    def camera():                                                  # the new view, 50 ms after the trigger
        time.sleep(0.05)
        while not stop.is_set():
            frames.put("jpeg", home.image_path(new).read_bytes())
            time.sleep(0.01)

    cam = threading.Thread(target=camera)
    cam.start()
    try:
        text = bridge.on_trigger("t0")                             # the trigger arrives now
    finally:
        stop.set()
        cam.join()
    assert text is not None
    # REP 103: the service's +angle (clockwise) is a negative turn
    assert turns == [pytest.approx(-math.radians(first[new].angle_deg))], (turns, first[old].angle_deg)


def test_a_trigger_without_a_newer_frame_says_so(server, home):
    frames, logs = LatestFrame(), []
    frames.put("jpeg", home.image_path(home.all_views()[0]).read_bytes())
    bridge = Bridge(BridgeConfig(service_url=server.url, robot_id="ros-trig2", frame_timeout_s=0.2, settle_s=0.0),
                    frames, CallbackTurner(lambda rad: None), lambda topic, fields: None, log=logs.append)
    t0 = time.monotonic()
    assert bridge.trigger() == (False, bridge.status.last_error)
    assert 0.2 <= time.monotonic() - t0 < 5.0
    assert logs and "no camera frame newer than the trigger within 0.2 s" in logs[-1]


# ----------------------------------------------------------------------------- raw images

def _pattern(width=6, height=4):
    """An RGB test picture: red left half, blue right half, a green bottom third."""
    px = []
    for y in range(height):
        for x in range(width):
            px.append((0, 255, 0) if y >= height * 2 // 3 else (255, 0, 0) if x < width // 2 else (0, 0, 255))
    return px


def _raw(encoding, px, width, height, pad=0):
    rows = []
    for y in range(height):
        row = bytearray()
        for r, g, b in px[y * width:(y + 1) * width]:
            row += {"rgb8": bytes((r, g, b)), "bgr8": bytes((b, g, r)), "rgba8": bytes((r, g, b, 255)),
                    "bgra8": bytes((b, g, r, 255)), "mono8": bytes((round(0.299 * r + 0.587 * g + 0.114 * b),))}[encoding]
        rows.append(bytes(row) + b"\x7f" * pad)
    return b"".join(rows)


@pytest.mark.parametrize("encoding", sorted(RAW_ENCODINGS))
@pytest.mark.parametrize("pad", [0, 3])
def test_raw_images_become_the_same_picture_as_jpeg(encoding, pad):
    width, height = 64, 48
    px = _pattern(width, height)
    channels = RAW_ENCODINGS[encoding][0]
    data = _raw(encoding, px, width, height, pad)
    jpg = raw_to_jpeg(encoding, width, height, width * channels + pad, data, quality=95)
    assert jpg[:3] == b"\xff\xd8\xff"
    img = Image.open(io.BytesIO(jpg)).convert("RGB")
    assert img.size == (width, height)
    for (x, y), (r, g, b) in {(5, 5): (255, 0, 0), (58, 5): (0, 0, 255), (30, 42): (0, 255, 0)}.items():
        want = (r, g, b) if encoding != "mono8" else (round(0.299 * r + 0.587 * g + 0.114 * b),) * 3
        assert all(abs(a - w) <= 12 for a, w in zip(img.getpixel((x, y)), want)), (encoding, (x, y), img.getpixel((x, y)))


@pytest.mark.parametrize("fields, match", [
    (("16UC1", 4, 2, 8, 16), "encoding '16UC1' is not supported: publish one of"),
    (("yuv422", 4, 2, 8, 16), "encoding 'yuv422' is not supported"),
    (("rgb8", 4, 2, 11, 22), "step 11 is shorter than a row of 4 rgb8 pixels"),
    (("bgr8", 4, 2, 12, 20), "data of 20 bytes does not match step x height = 12 x 2 = 24"),
    (("mono8", 0, 2, 0, 0), "0x2 pixels is empty"),
])
def test_raw_images_that_cannot_be_read_are_refused_with_a_message(fields, match):
    with pytest.raises(BridgeError, match=match):
        check_raw(*fields)
    frames = LatestFrame()
    encoding, width, height, step, size = fields
    with pytest.raises(BridgeError, match=match):
        frames.put_raw(encoding, width, height, step, b"\0" * size)
    assert frames.latest() is None


def test_a_raw_frame_is_encoded_once_and_only_when_used():
    frames, width, height = LatestFrame(), 64, 48
    data = _raw("rgb8", _pattern(width, height), width, height)
    for _ in range(5):
        frames.put_raw("rgb8", width, height, width * 3, data)
    frame = frames.latest()
    assert frame._data is None                          # not encoded on arrival
    first = frame.data
    assert first[:3] == b"\xff\xd8\xff" and frame.data is first   # encoded once, then kept
    assert frames.wait_newer(frame.received - 1.0, 0.1) is first


def test_problems_are_logged_once():
    logs = []
    once = OnceLog(logs.append)
    for _ in range(50):
        once("image encoding 'yuv422' is not supported")
    once("image step 11 is too short")
    assert logs == ["image encoding 'yuv422' is not supported", "image step 11 is too short"]


def test_raw_parameters_are_checked():
    with pytest.raises(BridgeError, match="image_transport='theora': use 'compressed'"):
        BridgeConfig(image_transport="theora").check()
    with pytest.raises(BridgeError, match="jpeg_quality=0"):
        BridgeConfig(jpeg_quality=0).check()
    with pytest.raises(BridgeError, match="unknown_below=1.5"):
        BridgeConfig(unknown_below=1.5).check()


def test_a_node_from_raw_frames_is_labelled_like_its_jpeg(server, home):
    """A raw rgb8 camera through the bridge gets the label the service gives the frame's JPEG."""
    view = home.all_views()[0]
    img = Image.open(home.image_path(view)).convert("RGB").resize((64, 48))
    raw = img.tobytes()
    frames = LatestFrame()
    with Client(server.url, convention="rep103") as c:
        ref = c.label_node("ref-raw", lambda: raw_to_jpeg("rgb8", 64, 48, 64 * 3, raw), lambda rad: None,
                           new_path=True)
    stop = threading.Event()

    def camera():
        while not stop.is_set():
            frames.put_raw("rgb8", 64, 48, 64 * 3, raw)
            time.sleep(0.01)

    cam = threading.Thread(target=camera)
    cam.start()
    try:
        bridge = Bridge(BridgeConfig(service_url=server.url, robot_id="ros-raw", image_transport="raw",
                                     settle_s=0.0), frames, CallbackTurner(lambda rad: None), lambda t, f: None)
        time.sleep(0.05)
        got = json.loads(bridge.on_trigger("r0"))
    finally:
        stop.set()
        cam.join()
    assert got["label"] == ref.label and got["probs"] == pytest.approx(ref.probs)


# ----------------------------------------------------------------------------- unknown

def _answer(**kw):
    base = {"robot_id": "r", "node_id": "n1", "index": 1, "path": 0, "decision": "recognize", "angle_deg": 0,
            "status": "done", "label": "kitchen", "score": 0.8, "recognized": True, "first_node": True,
            "probs": {"kitchen": 0.8, "bedroom": 0.15, "bathroom": 0.05}}
    return Recognized.model_validate({**base, **kw})


def test_an_unknown_node_carries_unknown_first_then_every_label():
    r = _answer(label=UNKNOWN, unknown=True, score=0.4, probs={"kitchen": 0.4, "bedroom": 0.35, "bathroom": 0.25})
    hdr = {"stamp": {"sec": 1, "nanosec": 2}, "frame_id": "base_link"}
    msg = classification(r, hdr)
    assert msg["results"] == [{"class_id": "unknown", "score": 0.4}, {"class_id": "kitchen", "score": 0.4},
                              {"class_id": "bedroom", "score": 0.35}, {"class_id": "bathroom", "score": 0.25}]
    details = json.loads(label_message(r, "r", None, 1.0))
    assert details["unknown"] is True and details["label"] == "unknown"
    assert details["probs"] == {"kitchen": 0.4, "bedroom": 0.35, "bathroom": 0.25}
    known = classification(_answer(), hdr)
    assert [h["class_id"] for h in known["results"]] == ["kitchen", "bedroom", "bathroom"]
    assert json.loads(label_message(_answer(), "r", None, 1.0))["unknown"] is False


def test_the_class_map_lists_the_bundle_labels_then_unknown():
    hdr = {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": "base_link"}
    info = label_info(["bathroom", "bedroom", "kitchen", "lab"], hdr, 0.5)
    assert info["class_map"] == [{"class_id": 0, "class_name": "bathroom"}, {"class_id": 1, "class_name": "bedroom"},
                                 {"class_id": 2, "class_name": "kitchen"}, {"class_id": 3, "class_name": "lab"},
                                 {"class_id": 4, "class_name": "unknown"}]
    assert info["threshold"] == 0.5
    # a bundle that has a label of that name already keeps its own id for it
    assert [m["class_name"] for m in label_info(["a", "unknown"], hdr)["class_map"]] == ["a", "unknown"]


def test_unknown_below_is_sent_with_each_node(server, home):
    from scenepolicy_client._core import Core

    core = Core(server.url)
    image = home.image_path(home.all_views()[0]).read_bytes()
    req = core.node_request("r", image, "n1", None, True, True, unknown_below=0.35)
    assert req.data["unknown_below"] == "0.35"
    assert "unknown_below" not in core.node_request("r", image, "n1", None, True, True).data
    with pytest.raises(ValueError, match="unknown_below must be from 0 to 1"):
        core.node_request("r", image, "n1", None, True, True, unknown_below=2.0)
    # the bridge forwards its parameter; 0 (the default) sends nothing
    sent, frames = [], LatestFrame()
    bridge = Bridge(BridgeConfig(service_url=server.url, robot_id="ros-unk", unknown_below=0.35, settle_s=0.0),
                    frames, CallbackTurner(lambda rad: None), lambda t, f: sent.append(t))
    requests = []
    bridge.client._http.event_hooks["request"].append(requests.append)
    stop = threading.Event()

    def camera():
        while not stop.is_set():
            frames.put("jpeg", image)
            time.sleep(0.01)

    cam = threading.Thread(target=camera)
    cam.start()
    try:
        time.sleep(0.05)
        bridge.on_trigger("u0")
    finally:
        stop.set()
        cam.join()
    node_posts = [r for r in requests if r.url.path == "/v1/node"]
    # what was sent (a service without unknown labels refuses the field: the node is then not labelled)
    assert node_posts and all(b'name="unknown_below"\r\n\r\n0.35\r\n' in r.read() for r in node_posts)

"""The ROS 2 node run for real (``make ros2-test``, scripts/ros2_test.sh): real rclpy and DDS, the
package built by colcon and started by its launch file under launch's LaunchService, a real
``scenepolicy serve --bundle models/default`` over HTTP, and a simulated robot on the other end
(tests/ros2_sim_robot.py) walking a simulated home (tests/ros2_scene.py).

Not collected by ``make test`` (its name does not start with ``test_``): it needs rclpy, which only
the ROS 2 environment (.venv-ros) has. scripts/ros2_test.sh runs it there with
``--noconftest`` (tests/conftest.py needs the project's own environment) and sets

- SCENEPOLICY_ROS2_INSTALL: the colcon install folder (its setup already sourced), and
  SCENEPOLICY_ROS2_PACKAGE: the package's source folder (clients/ros2);
- SCENEPOLICY_BIN: the ``scenepolicy`` command of the project's .venv (the server), and
  SCENEPOLICY_PYTHON: that environment's Python (the simulated home);
- ROS_DOMAIN_ID (random) and ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST: no other run sees this one.

Every process is started here and stopped by its own pid.
"""

from __future__ import annotations

import ctypes
import importlib.util
import itertools
import json
import math
import os
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

os.environ.setdefault("ROS_DOMAIN_ID", str(random.randint(1, 100)))
# this process adopts what its children leave behind (PR_SET_CHILD_SUBREAPER = 36): a node whose
# launch died is reparented here, so its exit status can be read
ctypes.CDLL(None, use_errno=True).prctl(36, 1)
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from std_msgs.msg import String  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402
from vision_msgs.msg import Classification, LabelInfo  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from ros2_sim_robot import Scene, SimRobot  # noqa: E402
from scenepolicy_client import REP103, Client  # noqa: E402

API_KEY = "ros2-live-test-key-0123456789"
CLOCK_START = 1000.0            # the robot's simulated clock starts here (s): node stamps must follow it
_LATE = itertools.count()
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _env(name: str) -> str:
    value = os.environ.get(name)
    if not value:
        pytest.fail(f"{name} is not set: run this through `make ros2-test` (scripts/ros2_test.sh)", pytrace=False)
    return value


def _local_server():
    """clients/local_server.py (stdlib only), the project's one way to start a server, loaded by path:
    the project's package is not installed in the ROS 2 environment."""
    spec = importlib.util.spec_from_file_location("local_server", ROOT / "clients" / "local_server.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _as_from_a_shell() -> None:
    """In a child before it runs: SIGINT back to its default (a CI runner may start the test with
    SIGINT ignored, which children inherit; a terminal's Ctrl-C finds the default), and killed
    when the test process ends (PR_SET_PDEATHSIG), so nothing outlives the test."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))


def _state(pid: int) -> str | None:
    """A process's state letter, or None when it is gone (a zombie counts as ended)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return None
    return None if state in ("Z", "X") else state


def _children(pid: int) -> list[int]:
    kids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if int((d / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    kids.append(int(d.name))
            except (OSError, IndexError, ValueError):
                pass
    return kids


def _wait(cond, timeout: float, what: str, interval: float = 0.05):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = cond()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")


# ----------------------------------------------------------------------------- fixtures

@pytest.fixture(scope="module")
def install() -> Path:
    path = Path(_env("SCENEPOLICY_ROS2_INSTALL"))
    assert (path / "scenepolicy_ros2" / "lib" / "scenepolicy_ros2" / "scenepolicy_node").is_file(), path
    return path


def test_colcon_installs_an_ament_package(install):
    """colcon-ros read package.xml (else it builds a plain Python package that the ament index,
    and so launch and `ros2 run`, cannot find)."""
    from ament_index_python.packages import get_package_prefix, get_package_share_directory

    assert get_package_prefix("scenepolicy_ros2") == str(install / "scenepolicy_ros2")
    share = Path(get_package_share_directory("scenepolicy_ros2"))
    assert (share / "launch" / "scenepolicy.launch.py").is_file() and (share / "package.xml").is_file()
    assert (install / "scenepolicy_ros2" / "share" / "scenepolicy_ros2" / "package.dsv").is_file()


@pytest.fixture(scope="module")
def workdir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("ros2-live")
    os.environ["ROS_LOG_DIR"] = str(d / "ros-logs")     # the ROS log files of this run stay in its folder
    return d


@pytest.fixture(scope="module")
def scene(workdir) -> Scene:
    r = subprocess.run([_env("SCENEPOLICY_PYTHON"), str(ROOT / "tests" / "ros2_scene.py"), str(workdir / "scene")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    return Scene(workdir / "scene" / "scene.json")


@pytest.fixture(scope="module")
def server(workdir):
    key_file = workdir / "server-keys.txt"
    key_file.write_text(API_KEY + "\n")
    ls = _local_server()
    s = ls.ServerProcess(ROOT / "models" / "default", workdir / "server-logs", program=(_env("SCENEPOLICY_BIN"),),
                         args=("--api-key-file", str(key_file)), ready_timeout=120.0)
    s.start()
    yield s
    s.stop()


class Observer(Node):
    """The test's own node: what the scenepolicy node publishes, its trigger topic and service."""

    def __init__(self):
        super().__init__("ros2_live_observer")
        self.lock = threading.Lock()
        self.labels: list[Classification] = []
        self.details: list[dict] = []
        self.diagnostics: list[DiagnosticStatus] = []
        self.labels_sub = self.create_subscription(Classification, "scenepolicy/labels", self._on_label, 10)
        self.details_sub = self.create_subscription(String, "scenepolicy/label_details", self._on_details, 10)
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 10)
        self.trigger_pub = self.create_publisher(String, "scenepolicy/label_node", 10)
        self.trigger_client = self.create_client(Trigger, "scenepolicy/label")

    def _on_label(self, msg):
        with self.lock:
            self.labels.append(msg)

    def _on_details(self, msg):
        with self.lock:
            self.details.append(json.loads(msg.data))

    def _on_diagnostics(self, msg):
        with self.lock:
            self.diagnostics.extend(s for s in msg.status if s.name.startswith("scenepolicy"))

    def latched(self, kind, topic: str, timeout: float = 10.0, accept=lambda msg: True):
        """A subscriber that joins now: the message of a latched topic (the first ``accept`` takes).
        It lives on a node of its own, spun here: creating and destroying entities of a node that
        another thread's executor is spinning can hang rclpy."""
        late = rclpy.create_node(f"ros2_live_late_{next(_LATE)}")
        executor = SingleThreadedExecutor()
        executor.add_node(late)
        got = []
        late.create_subscription(kind, topic, got.append, LATCHED)
        deadline = time.monotonic() + timeout
        try:
            while time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.05)
                found = next((m for m in got if accept(m)), None)
                if found is not None:
                    return found
            raise AssertionError(f"timed out after {timeout:g} s waiting for the latched {topic}")
        finally:
            executor.shutdown()
            late.destroy_node()

    def wait_connected(self, robot: SimRobot, topic: str, timeout: float = 30.0) -> None:
        """Until discovery has matched both ends (a message sent before that is lost)."""
        _wait(lambda: self.trigger_pub.get_subscription_count() > 0 and self.labels_sub.get_publisher_count() > 0
              and self.details_sub.get_publisher_count() > 0
              and robot.count_subscribers(topic) > 0, timeout, "the node's topics to be matched")

    def wait_started(self, after: float, timeout: float = 30.0) -> LabelInfo:
        """Until a scenepolicy node has published its class map stamped after ``after`` (seconds
        of its clock; under use_sim_time a map sent before the first /clock is stamped 0): the
        node is up and has reached the service."""
        def attempt():
            try:
                return self.latched(LabelInfo, "scenepolicy/label_info", timeout=3.0,
                                    accept=lambda m: m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 > after)
            except AssertionError:
                return None
        return _wait(attempt, timeout, "the node's class map (it is up)", interval=0.2)

    def last_diagnostic(self) -> DiagnosticStatus | None:
        with self.lock:
            return self.diagnostics[-1] if self.diagnostics else None


@pytest.fixture(scope="module")
def ros(scene):
    rclpy.init()
    robot, observer = SimRobot(scene, clock_start=CLOCK_START), Observer()
    executor = MultiThreadedExecutor(num_threads=4)
    robot.attach(executor)
    executor.add_node(observer)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    yield robot, observer
    # stop the executor and join its thread before rclpy shuts down (else the process may abort)
    executor.shutdown(timeout_sec=5.0)
    thread.join(10.0)
    robot.stop_spin_server()
    robot.destroy_node()
    observer.destroy_node()
    rclpy.try_shutdown()


class Launched:
    """``ros2_launch.py scenepolicy_ros2 scenepolicy.launch.py params_file:=...`` (launch's
    LaunchService), the node it starts found as its child process."""

    def __init__(self, workdir: Path, name: str, params: dict, env: dict[str, str | None]):
        self.params_file = workdir / f"{name}.yaml"
        self.params_file.write_text(json.dumps({"scenepolicy": {"ros__parameters": params}}))   # JSON is YAML
        environ = {**os.environ}
        for k, v in env.items():
            if v is None:
                environ.pop(k, None)
            else:
                environ[k] = v
        self.log = open(workdir / f"{name}.log", "w+")
        self.proc = subprocess.Popen([sys.executable, str(ROOT / "tests" / "ros2_launch.py"), "scenepolicy_ros2",
                                      "scenepolicy.launch.py", f"params_file:={self.params_file}", "use_sim_time:=true"],
                                     env=environ, stdout=self.log, stderr=subprocess.STDOUT, preexec_fn=_as_from_a_shell)
        try:
            self.node_pid = _wait(lambda: _children(self.proc.pid) or self.proc.poll() is not None, 30,
                                  "launch to start scenepolicy_node")
            assert self.proc.poll() is None, f"launch ended ({self.proc.returncode}):\n{self.output()[-3000:]}"
            self.node_pid = _children(self.proc.pid)[0]
        except BaseException:
            self.kill()
            raise

    def output(self) -> str:
        return Path(self.log.name).read_text(errors="replace")

    def stop(self, sig=signal.SIGINT, timeout: float = 30.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            return self.proc.wait(timeout)
        finally:
            self.kill()

    def kill(self) -> None:
        """Whatever is still running, each by its own pid."""
        for pid in (getattr(self, "node_pid", None), self.proc.pid):
            if isinstance(pid, int) and _state(pid) is not None:
                os.kill(pid, signal.SIGKILL)
        self.proc.wait(10)
        self.log.close()


def _params(server, **kw) -> dict:
    base = {"service_url": server.url, "robot_id": "ros-live", "image_transport": "raw", "image_topic": "camera/image_raw",
            "settle_s": 0.2, "frame_timeout_s": 3.0, "health_period_s": 1.0, "max_angular_speed": 1.0, "retries": 1,
            "request_timeout_s": 5.0}
    return {**base, **kw}


@pytest.fixture(scope="module")
def node(ros, server, workdir):
    """The node under launch: raw frames, the API key from the environment, simulation time."""
    robot, observer = ros
    run = Launched(workdir, "launch-env-key", _params(server), {"SCENEPOLICY_API_KEY": API_KEY})
    try:
        observer.wait_started(-1.0)
        observer.wait_connected(robot, "camera/image_raw")
    except BaseException:
        run.kill()
        raise
    yield run
    run.kill()


# ----------------------------------------------------------------------------- walking the home

def _reference_walk(server, scene: Scene, nodes: list[int]) -> list[dict]:
    """What the service answers for the walk, asked directly with the SDK (REP 103, as the node
    does): per node the answer and the turns it asked for, with frames encoded as the node
    encodes a raw frame."""
    from scenepolicy_ros2.bridge import raw_to_jpeg      # the colcon install's

    out = []
    with Client(server.url, api_key=API_KEY, convention=REP103) as c:
        for t, i in enumerate(nodes):
            n = scene.nodes[i]
            view, turns = [n["view"]], []

            def capture():
                width, height, rgb = scene.rgb(n["views"][view[0]])
                return raw_to_jpeg("rgb8", width, height, width * 3, rgb, 90)

            def rotate(rad):
                turns.append(rad)
                view[0] = Scene.turned(view[0], rad)

            x, y, _ = n["pose"]
            a = c.label_node("ros-live-reference", capture, rotate, node_id=f"n{t}", new_path=t == 0, turn_back=True,
                             pose=(x, y, -math.radians(30 * n["view"])))
            out.append({"answer": a, "turns": turns})
        c.end("ros-live-reference")
    return out


def _label_at(robot: SimRobot, observer: Observer, index: int, node_id: str, timeout: float = 30.0) -> dict:
    """Stand at scene node ``index``, wait until the camera has sent that view, trigger, and
    return the node's details once its Classification arrived."""
    robot.go_to(index)
    sent = robot.frames_sent
    _wait(lambda: robot.frames_sent > sent, 5, "a frame of the new view")
    with observer.lock:
        n_labels, n_details = len(observer.labels), len(observer.details)
    observer.trigger_pub.publish(String(data=json.dumps({"node_id": node_id})))
    _wait(lambda: len(observer.details) > n_details and len(observer.labels) > n_labels, timeout,
          f"node {node_id} labelled")
    with observer.lock:
        return observer.details[-1]


def test_a_walk_is_labelled_as_the_service_labels_it(ros, node, server, scene):
    robot, observer = ros
    nodes = list(range(10))
    expected = _reference_walk(server, scene, nodes)
    rotating = [k for k, e in enumerate(expected) if e["turns"]]
    assert rotating, "the walk has no node where the service asks to rotate: pick another scene seed"
    sim_before = robot.sim_now()
    got = []
    for t, i in enumerate(nodes):
        got.append(_label_at(robot, observer, i, f"n{t}"))
        assert robot.view == scene.nodes[i]["view"], "the robot did not turn back to its arrival view"
    sim_after = robot.sim_now()
    # the labels, and the frames they came from: after a turn only a frame from after the turn
    # (during the turn the camera still shows the old view, whose probabilities differ)
    assert [(d["node_id"], d["label"], d["decision"], d["angle_deg"]) for d in got] == \
        [(f"n{t}", e["answer"].label, e["answer"].decision, e["answer"].angle_deg) for t, e in enumerate(expected)]
    for d, e in zip(got, expected):
        assert d["probs"] == pytest.approx(e["answer"].probs, abs=1e-4), d["node_id"]
    # a rotate answer became a Spin goal of the REP 103 sign, then the turn back
    goals = [g for e in expected for g in e["turns"]]
    assert robot.goals == pytest.approx(goals, abs=1e-6)
    for k in rotating:
        angle = expected[k]["answer"].angle_deg
        first, back = expected[k]["turns"][0], expected[k]["turns"][-1]
        assert math.copysign(1, first) == -math.copysign(1, angle)          # service +deg = clockwise = -yaw
        assert back == pytest.approx(-sum(expected[k]["turns"][:-1]))
    # one Classification per node, label first, stamped from the node's (simulated) clock
    with observer.lock:
        labels = list(observer.labels)
    assert len(labels) == len(nodes)
    for msg, d in zip(labels, got):
        assert msg.results[0].class_id == d["label"] and msg.results[0].score == pytest.approx(d["score"], abs=1e-6)
        assert sorted(h.class_id for h in msg.results[1:]) == sorted(n for n in d["probs"] if n != d["label"])
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        assert sim_before <= stamp <= sim_after and msg.header.frame_id == "base_link"
        assert stamp == pytest.approx(d["stamp"])
    # poses from TF map -> base_link, as the service stored them (service degrees, clockwise)
    with Client(server.url, api_key=API_KEY) as c:
        m = c.map("ros-live")
    for n, i in zip(m.nodes, nodes):
        x, y, yaw = scene.nodes[i]["pose"]
        assert (n.pose.x, n.pose.y, n.pose.yaw) == pytest.approx((x, y, -math.degrees(yaw)), abs=1e-3)


def test_label_info_is_latched_with_the_bundle_labels_and_unknown(ros, node, server):
    _, observer = ros
    info = observer.latched(LabelInfo, "scenepolicy/label_info")
    with Client(server.url, api_key=API_KEY) as c:
        labels = c.labels()
    assert [(v.class_id, v.class_name) for v in info.class_map] == list(enumerate(labels + ["unknown"]))


def test_the_map_is_latched_as_markers(ros, node, server, scene):
    _, observer = ros
    markers = observer.latched(MarkerArray, "scenepolicy/map").markers
    with Client(server.url, api_key=API_KEY) as c:
        m = c.map("ros-live")
    assert markers[0].action == 3                                               # DELETEALL first
    spheres = [k for k in markers if k.ns == "scenepolicy_nodes"]
    texts = [k.text for k in markers if k.ns == "scenepolicy_labels"]
    assert len(spheres) == len(m.nodes) >= 10
    assert texts == [f"{n.node_id}: {n.label}" for n in m.nodes]
    assert [c for s in spheres for c in (s.pose.position.x, s.pose.position.y)] == \
        pytest.approx([c for n in m.nodes for c in (n.pose.x, n.pose.y)], abs=1e-6)
    assert all(s.header.frame_id == "map" for s in spheres)
    assert any(k.ns == "scenepolicy_edges" and len(k.points) >= 2 for k in markers)


def test_the_trigger_service_labels_the_node(ros, node, server):
    robot, observer = ros
    robot.go_to(10)
    sent = robot.frames_sent
    _wait(lambda: robot.frames_sent > sent, 5, "a frame of the new view")
    assert observer.trigger_client.wait_for_service(timeout_sec=10.0)
    n_labels = len(observer.labels)
    future = observer.trigger_client.call_async(Trigger.Request())
    _wait(future.done, 30, "the Trigger service's answer")
    answer = future.result()
    with Client(server.url, api_key=API_KEY) as c:
        last = c.map("ros-live").nodes[-1]
    assert answer.success, answer.message
    assert answer.message == f"node {last.node_id}: {last.label} ({last.score:.2f})"
    _wait(lambda: len(observer.labels) > n_labels, 10, "the Classification of the triggered node")


def test_diagnostics_follow_the_spin_server_and_the_service(ros, node, server, scene):
    robot, observer = ros
    readme = (Path(_env("SCENEPOLICY_ROS2_PACKAGE")) / "README.md").read_text()
    ok = _wait(lambda: (s := observer.last_diagnostic()) and s.level == DiagnosticStatus.OK and s, 10, "diagnostics OK")
    # the name as diagnostic_updater publishes it is the one the README tells users to look for
    assert f"`{ok.name}`" in readme, ok.name
    assert ok.message == "service reachable" and {v.key: v.value for v in ok.values}["reachable"] == "yes"
    # the Spin server goes away: a node the service wants turned is not labelled (WARN) ...
    robot.stop_spin_server()
    try:
        _without_spin_server(robot, observer, server, scene)
    finally:
        if robot.spin_node is None:
            robot.start_spin_server()


def _without_spin_server(robot, observer, server, scene):
    failed_at = None
    for i in range(11, len(scene.nodes)):
        robot.go_to(i)
        sent = robot.frames_sent
        _wait(lambda: robot.frames_sent > sent, 5, "a frame of the new view")
        n_details = len(observer.details)
        observer.trigger_pub.publish(String(data=json.dumps({"node_id": f"w{i}"})))
        _wait(lambda: len(observer.details) > n_details or
              ((s := observer.last_diagnostic()) and s.level == DiagnosticStatus.WARN and f"w{i}" in s.message),
              30, f"node w{i} labelled or refused")
        if len(observer.details) == n_details:
            failed_at = i
            break
    assert failed_at is not None, "no node of the walk asked for a turn while the Spin server was away"
    warn = _wait(lambda: (s := observer.last_diagnostic()) and s.level == DiagnosticStatus.WARN and s, 10, "WARN")
    # the server gone from the graph ("no action server 'spin'"), or still in the node's discovery
    # cache but not answering ("goal not accepted")
    assert warn.message.startswith(f"node w{failed_at} not labelled: Nav2 Spin by ") and \
        ("(no action server 'spin')" in warn.message or "(goal not accepted)" in warn.message), warn.message
    # ... and with it back, the next node is labelled and the refused one kept from its first view
    robot.start_spin_server()
    nxt = (failed_at + 1) % len(scene.nodes)
    _label_at(robot, observer, nxt, f"w{nxt}-after")
    _wait(lambda: (s := observer.last_diagnostic()) and s.level == DiagnosticStatus.OK, 10, "diagnostics OK again")
    with Client(server.url, api_key=API_KEY) as c:
        by_id = {n.node_id: n for n in c.map("ros-live").nodes}
    assert by_id[f"w{failed_at}"].view == "initial_abandoned" and f"w{nxt}-after" in by_id
    # the service goes away: ERROR within a health period or two
    server.stop()
    try:
        err = _wait(lambda: (s := observer.last_diagnostic()) and s.level == DiagnosticStatus.ERROR and s, 20, "ERROR")
        assert err.message.startswith("service unreachable") and {v.key: v.value for v in err.values}["reachable"] == "no"
    finally:
        server.start()


def test_ctrl_c_to_launch_stops_the_node_cleanly(node):
    rc = node.stop(signal.SIGINT)
    out = node.output()
    assert rc == 0, out[-3000:]
    assert "process has finished cleanly" in out and "Traceback" not in out, out[-3000:]
    assert _state(node.node_pid) is None


def _reap(pid: int, timeout: float, what: str) -> int:
    """Wait for an adopted process (see PR_SET_CHILD_SUBREAPER above) and return its exit code."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            done, status = os.waitpid(pid, os.WNOHANG)
        except ChildProcessError:
            raise AssertionError(f"{what}: process {pid} is not a child of the test (not adopted)") from None
        if done == pid:
            return os.waitstatus_to_exitcode(status)
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")


def test_api_key_from_a_file_and_poses_from_odometry(ros, server, workdir, scene):
    """A second launch: JPEG frames, the key read from a file (none in the environment), a robot
    that has no TF map -> base_link at first (poses from odometry), then has one (from TF again);
    stopped by SIGTERM to launch: the node ends with it, cleanly."""
    robot, observer = ros
    key_file = workdir / "robot-key.txt"
    key_file.write_text(API_KEY + "\n")
    robot.publish_tf = False
    time.sleep(0.5)
    run = Launched(workdir, "launch-key-file",
                   _params(server, robot_id="ros-live-2", image_transport="compressed",
                           image_topic="camera/image_raw/compressed", api_key_file=str(key_file), tf_timeout_s=0.3),
                   {"SCENEPOLICY_API_KEY": None})
    try:
        observer.wait_started(-1.0)
        observer.wait_connected(robot, "camera/image_raw/compressed")
        first = _label_at(robot, observer, 0, "k0")
        ox, oy, oyaw = robot.odom_pose()
        assert first["pose"] == {"x": pytest.approx(ox), "y": pytest.approx(oy), "yaw": pytest.approx(oyaw)}
        robot.publish_tf = True
        time.sleep(0.5)
        second = _label_at(robot, observer, 1, "k1")
        x, y, yaw = robot.pose()
        assert second["pose"] == {"x": pytest.approx(x), "y": pytest.approx(y), "yaw": pytest.approx(yaw)}
        out = run.output()
        assert "no TF map -> base_link: node poses from odometry" in out
        assert "node poses from TF map -> base_link again" in out
        with Client(server.url, api_key=API_KEY) as c:
            assert [n.node_id for n in c.map("ros-live-2").nodes] == ["k0", "k1"]   # the key was accepted
        # SIGTERM to launch: launch ends at once (upstream launch warns that this can orphan what it
        # started); the node must not stay behind
        node_pid = run.node_pid
        run.proc.send_signal(signal.SIGTERM)
        run.proc.wait(30)
        # the node, orphaned, is this process's child now (subreaper): it must end, and cleanly
        rc = _reap(node_pid, 15, "the node to end after launch")
        assert rc == 0 and "Traceback" not in run.output(), (rc, run.output()[-2000:])
    finally:
        robot.publish_tf = True
        run.kill()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_the_node_alone_exits_0_on_a_signal(ros, server, workdir, install, sig):
    _, observer = ros
    """As `ros2 run scenepolicy_ros2 scenepolicy_node` starts it: the installed executable."""
    params = workdir / "alone.yaml"
    params.write_text(json.dumps({"scenepolicy": {"ros__parameters": _params(server, robot_id="ros-live-3")}}))
    exe = install / "scenepolicy_ros2" / "lib" / "scenepolicy_ros2" / "scenepolicy_node"
    log = open(workdir / f"alone-{sig.name}.log", "w+")
    started = time.time()                                # the node's clock: wall time here (no use_sim_time)
    proc = subprocess.Popen([str(exe), "--ros-args", "--params-file", str(params)], stdout=log, stderr=subprocess.STDOUT,
                            env={**os.environ, "SCENEPOLICY_API_KEY": API_KEY}, preexec_fn=_as_from_a_shell)
    try:
        observer.wait_started(started)
        time.sleep(0.5)
        proc.send_signal(sig)
        rc = proc.wait(20)
        out = Path(log.name).read_text()
        assert rc == 0 and "Traceback" not in out, out[-3000:]
        assert "scenepolicy: shutting down" in out
        assert not _children(proc.pid)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        log.close()


def _alone(install: Path, workdir: Path, name: str, params: dict, *ros_args: str) -> tuple[subprocess.Popen, Path]:
    """The installed executable, as `ros2 run scenepolicy_ros2 scenepolicy_node` starts it."""
    params_file = workdir / f"{name}.yaml"
    params_file.write_text(json.dumps({"scenepolicy": {"ros__parameters": params}}))
    exe = install / "scenepolicy_ros2" / "lib" / "scenepolicy_ros2" / "scenepolicy_node"
    log = workdir / f"{name}.log"
    with open(log, "w") as out:
        proc = subprocess.Popen([str(exe), "--ros-args", "--params-file", str(params_file), *ros_args], stdout=out,
                                stderr=subprocess.STDOUT, env={**os.environ, "SCENEPOLICY_API_KEY": API_KEY},
                                preexec_fn=_as_from_a_shell)
    return proc, log


@pytest.mark.parametrize("args, said", [
    (("-p", "image_transport:=theora"), "scenepolicy_node: parameter image_transport='theora': use 'compressed'"),
    (("-p", "image_qos_depth:=deep"), "scenepolicy_node: Trying to set parameter 'image_qos_depth' to 'deep' of type "
                                      "'STRING', expecting type 'INTEGER'"),
    (("-p", "turn:=callback"), "scenepolicy_node: parameter turn=callback needs turn_callback="),
], ids=["bad-value", "bad-type", "missing-callback"])
def test_a_bad_parameter_is_one_line_and_exit_2(server, workdir, install, args, said):
    proc, log = _alone(install, workdir, "bad-param", _params(server), *args)
    try:
        rc = proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    out = log.read_text()
    assert rc == 2 and said in out and "Traceback" not in out, out[-2000:]


def test_an_unreadable_raw_stream_is_logged_once_and_the_node_goes_on(ros, server, workdir, install):
    robot, observer = ros
    robot.go_to(0)
    proc, log = _alone(install, workdir, "depth", _params(server, robot_id="ros-live-4", image_topic="camera/depth/image_raw"))
    try:
        observer.wait_started(time.time())
        _wait(lambda: "encoding '16UC1' is not supported" in log.read_text(), 15, "the node to say the encoding is not read")
        time.sleep(1.5)                                   # 15 more frames of it
        assert observer.trigger_client.wait_for_service(timeout_sec=10.0)
        future = observer.trigger_client.call_async(Trigger.Request())
        _wait(future.done, 20, "the Trigger service's answer")
        assert not future.result().success
        assert future.result().message == "no camera frame on camera/depth/image_raw yet"
        out = log.read_text()
        assert out.count("is not supported") == 1 and "publish one of rgb8, bgr8, mono8, rgba8, bgra8" in out
        proc.send_signal(signal.SIGINT)
        assert proc.wait(20) == 0 and "Traceback" not in log.read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)

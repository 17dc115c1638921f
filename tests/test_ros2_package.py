"""The ROS 2 package (clients/ros2) without ROS: it installs the way colcon installs an
ament_python package (the executable in lib/scenepolicy_ros2/, where `ros2 run` looks), the
launch file and the parameter file agree with BridgeConfig, and every message the node publishes
(stamps, class map, markers, poses from TF, diagnostics, QoS, the API key) is built right."""

from __future__ import annotations

import ast
import dataclasses
import math
import os
import shutil
import subprocess
import sys
import types
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml

import requires

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "clients" / "ros2"
sys.path.insert(0, str(PKG))

from scenepolicy_client import Client, NodeMap, Recognized  # noqa: E402
from scenepolicy_client.models import Edge, MapNode, Pose  # noqa: E402
from scenepolicy_ros2.bridge import (DELETEALL, LATCHED, LINE_STRIP, PALETTE, SPHERE, TEXT_VIEW_FACING,  # noqa: E402
                                     Bridge, BridgeConfig, BridgeError, CallbackTurner, LatestFrame, PoseSource,
                                     ServiceStatus, classification, header, label_colour, label_info, map_markers,
                                     pose_from_transform, qos_settings, resolve_api_key)
from scenepolicy.clients.local_server import ServerProcess  # noqa: E402

LABELS = ["bathroom", "bedroom", "kitchen"]


# ----------------------------------------------------------------------------- packaging

@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """`setup.py install` into a fresh prefix, as colcon's ament_python build does."""
    prefix = tmp_path_factory.mktemp("ros2-install")
    build = tmp_path_factory.mktemp("ros2-build")
    r = subprocess.run([sys.executable, "setup.py", "-q", "build", "--build-base", str(build), "install",
                        "--prefix", str(prefix), "--single-version-externally-managed", "--record", str(build / "files.txt")],
                       cwd=PKG, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return prefix


def test_the_executable_lands_where_ros2_run_looks(installed):
    exe = installed / "lib" / "scenepolicy_ros2" / "scenepolicy_node"
    assert exe.is_file() and os.access(exe, os.X_OK)
    assert "'console_scripts', 'scenepolicy_node'" in exe.read_text()
    assert not (installed / "bin" / "scenepolicy_node").exists()
    # run it as `ros2 run` would (the install's site-packages on the path): it finds its entry
    # point and gets as far as node.py's first ROS import, the one thing this machine lacks
    site = next(installed.glob("lib/python3*/site-packages"))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), str(ROOT / "clients" / "python")])}
    r = subprocess.run([sys.executable, str(exe)], cwd=installed, env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode != 0 and "ModuleNotFoundError: No module named 'rclpy'" in r.stderr, r.stderr[-2000:]
    assert f"{site}/scenepolicy_ros2/node.py" in r.stderr


def test_the_install_carries_the_ament_marker_manifest_launch_and_parameters(installed):
    share = installed / "share"
    assert (share / "ament_index" / "resource_index" / "packages" / "scenepolicy_ros2").is_file()
    for rel in ("package.xml", "launch/scenepolicy.launch.py", "config/scenepolicy.yaml"):
        assert (share / "scenepolicy_ros2" / rel).read_bytes() == (PKG / rel).read_bytes(), rel
    site = list(installed.glob("lib/python3*/site-packages/scenepolicy_ros2/node.py"))
    assert site, "the Python package is not installed"


def test_package_xml_is_read_by_catkin_pkg():
    """colcon-ros and ament read the manifest with catkin_pkg, which checks it (e-mail, licence, ...)."""
    catkin_pkg_package = requires.module("catkin_pkg.package", "pip install -e '.[dev]'")
    pkg = catkin_pkg_package.parse_package(str(PKG / "package.xml"))
    pkg.validate()
    assert pkg.name == "scenepolicy_ros2" and pkg.get_build_type() == "ament_python"
    assert {d.name for d in pkg.exec_depends} >= {"rclpy", "vision_msgs", "nav2_msgs", "python3-pil"}


def test_package_xml_declares_what_the_node_imports():
    root = ET.parse(PKG / "package.xml").getroot()
    assert root.get("format") == "3" and root.findtext("name") == "scenepolicy_ros2"
    assert root.find("export/build_type").text == "ament_python"
    deps = {e.text for e in root.findall("exec_depend")}
    assert {"python3-httpx", "python3-pydantic"} <= deps              # the SDK's dependencies, as rosdep keys
    imported = set()
    for path in (PKG / "scenepolicy_ros2" / "node.py", PKG / "launch" / "scenepolicy.launch.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                imported.add(node.module.split(".")[0])
            elif isinstance(node, ast.Import):
                imported.update(a.name.split(".")[0] for a in node.names)
    local = {"scenepolicy_ros2"} | set(sys.stdlib_module_names)
    assert imported - local <= deps, sorted(imported - local - deps)
    ver = PKG.joinpath("setup.py").read_text()
    assert f'version="{root.findtext("version")}"' in ver


# ----------------------------------------------------------------------------- launch + parameters

def _params() -> dict:
    doc = yaml.safe_load((PKG / "config" / "scenepolicy.yaml").read_text())
    assert list(doc) == ["scenepolicy"] and list(doc["scenepolicy"]) == ["ros__parameters"]
    return doc["scenepolicy"]["ros__parameters"]


def test_parameter_file_names_every_bridgeconfig_field_with_its_type_and_default():
    params = _params()
    fields = {f.name: f.default for f in dataclasses.fields(BridgeConfig)}
    assert list(params) == list(fields)
    for name, default in fields.items():
        assert type(params[name]) is type(default), (name, params[name], default)
        assert params[name] == default, name
    assert "api_key" not in params                                     # never a plain parameter
    BridgeConfig(**params).check()


def _launch_node_call() -> ast.Call:
    tree = ast.parse((PKG / "launch" / "scenepolicy.launch.py").read_text())
    (fn,) = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "generate_launch_description"]
    (call,) = [n for n in ast.walk(fn) if isinstance(n, ast.Call) and getattr(n.func, "id", "") == "Node"]
    return call


def test_launch_file_starts_the_installed_executable_with_the_parameter_file():
    call = _launch_node_call()
    kw = {k.arg: k.value for k in call.keywords}
    assert ast.literal_eval(kw["package"]) == "scenepolicy_ros2"
    assert ast.literal_eval(kw["executable"]) == "scenepolicy_node"
    setup = (PKG / "setup.py").read_text()
    assert '"scenepolicy_node = scenepolicy_ros2.node:main"' in setup
    node_name = ast.literal_eval(kw["name"])
    assert node_name == "scenepolicy" == list(yaml.safe_load((PKG / "config" / "scenepolicy.yaml").read_text()))[0]
    assert 'super().__init__("scenepolicy")' in (PKG / "scenepolicy_ros2" / "node.py").read_text()
    source = (PKG / "launch" / "scenepolicy.launch.py").read_text()
    assert '"config", "scenepolicy.yaml"' in source and "LaunchConfiguration('params_file')" in ast.unparse(kw["parameters"])
    assert "'use_sim_time'" in ast.unparse(kw["parameters"])


def test_setup_cfg_puts_scripts_in_lib_of_the_package():
    cfg = (PKG / "setup.cfg").read_text()
    assert "[install]\ninstall_scripts=$base/lib/scenepolicy_ros2" in cfg
    assert "[develop]\nscript_dir=$base/lib/scenepolicy_ros2" in cfg         # colcon build --symlink-install


# ----------------------------------------------------------------------------- messages

def _result(label="kitchen", probs=None, score=0.7):
    probs = probs or {"bathroom": 0.1, "bedroom": 0.2, "kitchen": 0.7}
    return Recognized.model_validate({
        "robot_id": "r", "node_id": "n1", "index": 1, "path": 0, "decision": "recognize", "action": "rotate_0",
        "angle_deg": 0, "status": "done", "label": label, "score": score, "recognized": True, "first_node": True,
        "probs": probs, "classifier_runs": 1, "q": [0, 0, 0, 0, 0, 0],
        "timings_ms": {"decode": 1, "policy": 1, "classifier": 1, "total": 3},
        "bundle": {"name": "b", "version": "1", "policy_kind": "shared_backbone", "precision": "fp32"}})


def test_classification_has_the_header_of_the_node_clock_and_the_label_first():
    hdr = header((17, 250), "camera_link")
    assert hdr == {"stamp": {"sec": 17, "nanosec": 250}, "frame_id": "camera_link"}
    msg = classification(_result(), hdr)
    assert msg["header"] is hdr
    assert msg["results"] == [{"class_id": "kitchen", "score": 0.7}, {"class_id": "bedroom", "score": 0.2},
                              {"class_id": "bathroom", "score": 0.1}]


def test_label_info_maps_class_indices_to_names():
    msg = label_info(LABELS, header((1, 0), "base_link"))
    assert msg["class_map"] == [{"class_id": 0, "class_name": "bathroom"}, {"class_id": 1, "class_name": "bedroom"},
                                {"class_id": 2, "class_name": "kitchen"}, {"class_id": 3, "class_name": "unknown"}]
    assert msg["threshold"] == 0.0
    assert LATCHED == {"reliability": "RELIABLE", "durability": "TRANSIENT_LOCAL", "history": "KEEP_LAST", "depth": 1}


def _map() -> NodeMap:
    def node(i, label, x, y, path=0, pose=True):
        return MapNode(node_id=f"n{i}", index=i, path=path, label=label, score=0.9, decision="recognize",
                       pose=Pose(x=x, y=y, yaw=-90.0) if pose else None)
    return NodeMap(robot_id="r", labels=LABELS,
                   nodes=[node(0, "kitchen", 0, 0), node(1, "kitchen", 1, 0), node(2, "bedroom", 1, 2),
                          node(3, "bathroom", 5, 5, path=1), node(4, "bathroom", 6, 5, path=1), node(5, "attic", 0, 0, pose=False)],
                   edges=[Edge(source="n0", target="n1"), Edge(source="n1", target="n2"),
                          Edge(source="n3", target="n4", path=1), Edge(source="n4", target="n5", path=1)])


def test_map_markers_colour_nodes_by_label_and_draw_edges_along_each_path():
    hdr = header((3, 0), "map")
    markers = map_markers(_map(), LABELS, hdr)["markers"]
    assert markers[0]["action"] == DELETEALL                              # dropped nodes vanish
    assert all(m["header"] is hdr for m in markers)
    spheres = [m for m in markers if m["ns"] == "scenepolicy_nodes"]
    assert [m["type"] for m in spheres] == [SPHERE] * 5                      # the node without a pose is left out
    assert [(m["pose"]["position"]["x"], m["pose"]["position"]["y"]) for m in spheres] == [(0, 0), (1, 0), (1, 2), (5, 5), (6, 5)]
    assert [m["id"] for m in spheres] == [0, 1, 2, 3, 4]
    kitchen, bedroom = label_colour("kitchen", LABELS), label_colour("bedroom", LABELS)
    assert [m["color"] for m in spheres[:3]] == [kitchen, kitchen, bedroom] and kitchen != bedroom
    assert kitchen == {"r": PALETTE[2][0], "g": PALETTE[2][1], "b": PALETTE[2][2], "a": 1.0}
    assert label_colour("attic", LABELS) == {"r": 1.0, "g": 1.0, "b": 1.0, "a": 1.0}
    texts = [m for m in markers if m["ns"] == "scenepolicy_labels"]
    assert [m["type"] for m in texts] == [TEXT_VIEW_FACING] * 5 and texts[2]["text"] == "n2: bedroom"
    strips = [m for m in markers if m["ns"] == "scenepolicy_edges"]
    assert [m["type"] for m in strips] == [LINE_STRIP, LINE_STRIP]
    assert [[(p["x"], p["y"]) for p in m["points"]] for m in strips] == [[(0, 0), (1, 0), (1, 2)], [(5, 5), (6, 5)]]


def test_pose_from_a_transform_and_the_odometry_fallback():
    v = types.SimpleNamespace
    theta = 2.5
    pose = pose_from_transform(v(x=1.5, y=-2.0, z=0.3), v(x=0.0, y=0.0, z=math.sin(theta / 2), w=math.cos(theta / 2)))
    assert pose == (1.5, -2.0, pytest.approx(theta))
    tf, odom, logs = [pose], [(9.0, 9.0, 0.0)], []
    source = PoseSource(lambda: tf[0], lambda: odom[0], "map -> base_link", log=logs.append)
    assert source() == pose and not logs
    tf[0] = None
    assert source() == (9.0, 9.0, 0.0) and source() == (9.0, 9.0, 0.0)
    odom[0] = None
    assert source() is None
    tf[0] = pose
    assert source() == pose
    assert logs == ["scenepolicy: no TF map -> base_link: node poses from odometry",
                    "scenepolicy: no TF map -> base_link and no odometry: nodes sent without a pose",
                    "scenepolicy: node poses from TF map -> base_link again"]


def test_image_qos_defaults_to_sensor_data():
    cfg = BridgeConfig()
    assert qos_settings(cfg.image_qos, cfg.image_qos_depth) == {
        "reliability": "BEST_EFFORT", "durability": "VOLATILE", "history": "KEEP_LAST", "depth": 5}
    assert qos_settings("reliable", 2)["reliability"] == "RELIABLE"
    with pytest.raises(BridgeError, match="image_qos='fast': use one of sensor_data, reliable"):
        BridgeConfig(image_qos="fast").check()


def test_api_key_from_a_file_or_the_environment_never_a_parameter(tmp_path):
    assert "api_key" not in {f.name for f in dataclasses.fields(BridgeConfig)}
    key_file = tmp_path / "key"
    key_file.write_text("file-key-0123456789\n")
    env = {"SCENEPOLICY_API_KEY": "env-key-0123456789"}
    assert resolve_api_key(BridgeConfig(), env) == "env-key-0123456789"
    assert resolve_api_key(BridgeConfig(), {}) is None
    assert resolve_api_key(BridgeConfig(api_key_file=str(key_file)), env) == "file-key-0123456789"
    assert resolve_api_key(BridgeConfig(api_key_env="ROBOT_KEY"), {"ROBOT_KEY": "k" * 20}) == "k" * 20
    with pytest.raises(BridgeError, match=r"api_key_file='/nonexistent/key' cannot be read \(No such file"):
        resolve_api_key(BridgeConfig(api_key_file="/nonexistent/key"), env)
    (tmp_path / "empty").write_text("\n")
    with pytest.raises(BridgeError, match="is empty"):
        resolve_api_key(BridgeConfig(api_key_file=str(tmp_path / "empty")), env)


def test_diagnostics_levels():
    s = ServiceStatus()
    assert s.diagnostic("u")[:2] == ("WARN", "service not contacted yet")
    s.reachable, s.last_latency_ms = True, 12.34
    level, message, values = s.diagnostic("u")
    assert (level, message) == ("OK", "service reachable") and values["last_latency_ms"] == "12.3"
    s.reachable, s.last_error = False, "service check failed: connection refused"
    assert s.diagnostic("u")[:2] == ("ERROR", "service unreachable: service check failed: connection refused")


# ----------------------------------------------------------------------------- against real servers

KEY = "robot-key-0123456789abcdef"


@pytest.fixture(scope="module")
def keyed_server(shared_bundle, tmp_path_factory):
    with ServerProcess(shared_bundle, tmp_path_factory.mktemp("logs"), args=("--api-key", KEY)) as s:
        yield s


def _bridge(url, sent, logs, **config):
    return Bridge(BridgeConfig(service_url=url, robot_id="ros-probe", **config), LatestFrame(),
                  CallbackTurner(lambda rad: None), lambda topic, fields: sent.append((topic, fields)),
                  log=logs.append, now=lambda: (99, 1))


def test_probe_with_the_key_from_a_file_publishes_the_class_map(keyed_server, tmp_path):
    key_file = tmp_path / "key"
    key_file.write_text(KEY + "\n")
    sent, logs = [], []
    bridge = _bridge(keyed_server.url, sent, logs, api_key_file=str(key_file), api_key_env="")
    assert bridge.probe() and not logs
    with Client(keyed_server.url, api_key=KEY) as c:
        labels = c.labels()
    assert sent == [("label_info", label_info(labels, header((99, 1), "base_link")))]
    assert bridge.probe() and len(sent) == 1                           # latched: sent once
    assert bridge.status.diagnostic(keyed_server.url)[0] == "OK"


def test_probe_without_the_key_is_refused_and_reported(keyed_server):
    sent, logs = [], []
    bridge = _bridge(keyed_server.url, sent, logs, api_key_env="NO_SUCH_VARIABLE_FOR_THE_KEY")
    assert not bridge.probe() and not sent
    level, message, values = bridge.status.diagnostic(keyed_server.url)
    assert level == "WARN" and message.startswith("service check failed") and values["reachable"] == "yes"
    assert len(logs) == 1 and "\n" not in logs[0]


def test_probe_of_a_service_that_is_not_there_is_an_error():
    from scenepolicy.clients.local_server import free_port
    sent, logs = [], []
    bridge = _bridge(f"http://127.0.0.1:{free_port()}", sent, logs, retries=0, request_timeout_s=1.0)
    assert not bridge.probe() and not sent
    level, message, values = bridge.status.diagnostic("u")
    assert level == "ERROR" and message.startswith("service unreachable: service check failed") and values["reachable"] == "no"


# ----------------------------------------------------------------------------- the live test's environment

def test_the_ros2_environment_is_git_ignored():
    git = requires.tool(shutil.which("git"), "git", "apt-get install git")
    if not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    r = subprocess.run([git, "check-ignore", "-q", ".venv-ros/bin/python"], cwd=ROOT)
    assert r.returncode == 0, ".venv-ros is not git-ignored"


def test_ros2_env_without_sources_says_what_to_do(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "AMENT_PREFIX_PATH"}
    env["ROS2_SRC"] = str(tmp_path / "none")
    if any(Path("/opt/ros").glob("*/setup.bash")):
        pytest.skip("this machine has a ROS 2 installation in /opt/ros, which the script would use")
    r = subprocess.run(["bash", str(ROOT / "scripts" / "ros2_env.sh")], env=env, capture_output=True, text=True)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.strip() == (f"ros2_env.sh: no ROS 2 installation (AMENT_PREFIX_PATH unset, no /opt/ros/<distro>) "
                                f"and no {tmp_path / 'none'}/build-env.sh: source a ROS 2 setup.bash or set ROS2_SRC")

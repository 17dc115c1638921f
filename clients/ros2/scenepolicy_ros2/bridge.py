"""Everything the ROS 2 node does, without ROS: plain Python on the SDK (``scenepolicy_client``),
so the tests run it where rclpy is not installable. ``node.py`` only wires it to rclpy.

Flow of one map node (``Bridge.label_node``): take the first camera frame received after the
trigger (``sensor_msgs/CompressedImage``, JPEG or PNG, or a raw ``sensor_msgs/Image`` encoded to
JPEG once), send it; when the service asks to rotate, turn
in place through a :class:`Turner` (a Nav2 ``Spin`` action, or a configured callback), wait for a
frame captured *after* the turn, send it; optionally turn back; publish the label.
Angles follow REP 103 (radians, counter-clockwise positive); the SDK's ``convention="rep103"``
converts from the service's degrees clockwise-positive.

Messages are built here as plain field dictionaries, in the layout of the ROS message types
(``vision_msgs/Classification``, ``vision_msgs/LabelInfo``, ``visualization_msgs/MarkerArray``,
``std_msgs/String``); the node fills them into the real types with ``rosidl_runtime_py``'s
``set_message_fields``. Stamps come from the node's clock (``now()``: ``(sec, nanosec)``), so
they follow ``use_sim_time``.
"""

from __future__ import annotations

import importlib
import io
import json
import math
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

from scenepolicy_client import REP103, Client, ScenePolicyError, TransportError

__all__ = ["BridgeConfig", "BridgeError", "parse_trigger", "Frame", "LatestFrame", "Turner", "SpinTurner", "CallbackTurner",
           "Bridge", "quaternion_to_yaw", "frame_bytes", "load_callback", "label_message", "spin_time_allowance",
           "resolve_api_key", "qos_settings", "header", "classification", "label_info", "label_colour", "map_markers",
           "pose_from_transform", "PoseSource", "ServiceStatus", "LATCHED", "UNKNOWN", "is_unknown", "RAW_ENCODINGS",
           "check_raw", "raw_to_jpeg", "OnceLog"]


class BridgeError(RuntimeError):
    """A failure of one node's exchange, with a one-line message saying what to fix."""


@dataclass
class BridgeConfig:
    """The node's ROS parameters (same names; config/scenepolicy.yaml lists them all)."""

    service_url: str = "http://127.0.0.1:8000"
    robot_id: str = "robot"
    # the API key never is a ROS parameter (parameters are readable by anyone on the ROS graph):
    api_key_env: str = "SCENEPOLICY_API_KEY"  # environment variable holding the key ("" = none)
    api_key_file: str = ""                    # or a file holding it (wins over the variable)
    image_topic: str = "camera/image_raw/compressed"
    image_transport: str = "compressed"       # "compressed" (sensor_msgs/CompressedImage) or "raw" (sensor_msgs/Image)
    jpeg_quality: int = 90                    # raw frames are encoded to JPEG at this quality before upload
    image_qos: str = "sensor_data"            # "sensor_data" (best effort, what cameras publish) or "reliable"
    image_qos_depth: int = 5
    trigger_topic: str = "scenepolicy/label_node"
    trigger_service: str = "scenepolicy/label"  # std_srvs/Trigger, the same as an empty trigger message
    labels_topic: str = "scenepolicy/labels"  # vision_msgs/Classification
    label_frame_id: str = "base_link"         # header.frame_id of the labels
    label_info_topic: str = "scenepolicy/label_info"   # vision_msgs/LabelInfo, latched
    map_topic: str = "scenepolicy/map"        # visualization_msgs/MarkerArray, latched
    details_topic: str = "scenepolicy/label_details"   # std_msgs/String, JSON of each node ("" = off)
    map_frame: str = "map"                    # poses: TF map_frame -> base_frame (REP 105) ...
    base_frame: str = "base_link"
    tf_timeout_s: float = 0.2
    odom_topic: str = "odom"                  # ... else nav_msgs/Odometry from here ("" = none)
    health_period_s: float = 10.0             # how often the service is asked /readyz (diagnostics)
    turn: str = "spin"                        # "spin" (Nav2 Spin action) or "callback"
    spin_action: str = "spin"
    turn_callback: str = ""                   # "package.module:function", called with radians (REP 103)
    max_angular_speed: float = 0.5            # rad/s, for the Spin time allowance
    turn_back: bool = True
    frame_timeout_s: float = 3.0              # wait for a frame newer than the turn
    settle_s: float = 0.2                     # after a turn, frames older than this are not used
    request_timeout_s: float = 10.0
    retries: int = 3
    unknown_below: float = 0.0                # label a node "unknown" under this confidence (0 = off)

    def check(self) -> "BridgeConfig":
        if self.turn not in ("spin", "callback"):
            raise BridgeError(f"parameter turn={self.turn!r}: use 'spin' (Nav2 Spin action) or 'callback'")
        if self.turn == "callback" and not self.turn_callback:
            raise BridgeError("parameter turn=callback needs turn_callback='package.module:function'")
        if self.max_angular_speed <= 0:
            raise BridgeError(f"parameter max_angular_speed={self.max_angular_speed}: must be > 0 rad/s")
        if self.frame_timeout_s <= 0:
            raise BridgeError(f"parameter frame_timeout_s={self.frame_timeout_s}: must be > 0")
        if self.image_qos not in QOS_PRESETS:
            raise BridgeError(f"parameter image_qos={self.image_qos!r}: use one of {', '.join(QOS_PRESETS)}")
        if self.image_qos_depth < 1:
            raise BridgeError(f"parameter image_qos_depth={self.image_qos_depth}: must be >= 1")
        if self.image_transport not in ("compressed", "raw"):
            raise BridgeError(f"parameter image_transport={self.image_transport!r}: use 'compressed' "
                              "(sensor_msgs/CompressedImage) or 'raw' (sensor_msgs/Image)")
        if not 1 <= self.jpeg_quality <= 95:
            raise BridgeError(f"parameter jpeg_quality={self.jpeg_quality}: must be from 1 to 95")
        if not 0.0 <= self.unknown_below < 1.0:
            raise BridgeError(f"parameter unknown_below={self.unknown_below}: must be from 0 (off) to below 1")
        return self


def resolve_api_key(config: BridgeConfig, environ: Mapping[str, str] = os.environ) -> str | None:
    """The API key: the first line of ``api_key_file`` if set, else the ``api_key_env`` variable, else None."""
    if config.api_key_file:
        try:
            key = Path(config.api_key_file).read_text().strip()
        except OSError as e:
            raise BridgeError(f"api_key_file={config.api_key_file!r} cannot be read ({e.strerror}): "
                              "mount the key file, or set the key in the environment variable "
                              f"{config.api_key_env or 'SCENEPOLICY_API_KEY'}") from None
        if not key:
            raise BridgeError(f"api_key_file={config.api_key_file!r} is empty: write the API key into it")
        return key.splitlines()[0].strip()
    return (environ.get(config.api_key_env) or None) if config.api_key_env else None


# QoS as policy names of rclpy.qos (ReliabilityPolicy, DurabilityPolicy, HistoryPolicy).
# sensor_data is rclpy's qos_profile_sensor_data (SensorDataQoS): a best-effort subscription also
# matches a reliable publisher, a reliable one never matches a best-effort camera.
QOS_PRESETS = {
    "sensor_data": {"reliability": "BEST_EFFORT", "durability": "VOLATILE", "history": "KEEP_LAST"},
    "reliable": {"reliability": "RELIABLE", "durability": "VOLATILE", "history": "KEEP_LAST"},
}
# latched topics (label map, topological map): a subscriber that joins later gets the last message
LATCHED = {"reliability": "RELIABLE", "durability": "TRANSIENT_LOCAL", "history": "KEEP_LAST", "depth": 1}


def qos_settings(preset: str, depth: int) -> dict[str, Any]:
    """The image subscription's QoS (parameters ``image_qos``, ``image_qos_depth``) as policy names."""
    return {**QOS_PRESETS[preset], "depth": int(depth)}


def header(now: tuple[int, int], frame_id: str) -> dict[str, Any]:
    """A ``std_msgs/Header`` stamped with the node's clock (``now``: ``(sec, nanosec)``)."""
    sec, nanosec = now
    return {"stamp": {"sec": int(sec), "nanosec": int(nanosec)}, "frame_id": frame_id}


def is_unknown(result: Any) -> bool:
    """Whether the service labelled the node ``unknown`` (its confidence under ``unknown_below``)."""
    return bool(getattr(result, "unknown", False)) or result.label == UNKNOWN


def classification(result: Any, hdr: dict[str, Any]) -> dict[str, Any]:
    """``vision_msgs/Classification``: the label as the first hypothesis (``class_id``, score),
    then the other classes of ``probs`` by falling probability. A node labelled ``unknown``
    has ``unknown`` first (the answer's score), then every label of the bundle."""
    label = UNKNOWN if is_unknown(result) else result.label
    probs = dict(result.probs or {})
    others = sorted((name for name in probs if name != label), key=lambda name: -probs[name])
    return {"header": hdr, "results": [{"class_id": label, "score": float(result.score)}] +
            [{"class_id": name, "score": float(probs[name])} for name in others]}


# the label of a node the service was not confident enough about (parameter unknown_below); in the
# class map its id is the one after the bundle's labels
UNKNOWN = "unknown"


def label_info(labels: list[str], hdr: dict[str, Any], threshold: float = 0.0) -> dict[str, Any]:
    """``vision_msgs/LabelInfo``: the class map (index in the classifier's order -> name), then
    ``unknown`` with the next id (``len(labels)``); ``threshold`` is ``unknown_below``."""
    names = list(labels) + ([] if UNKNOWN in labels else [UNKNOWN])
    return {"header": hdr, "class_map": [{"class_id": i, "class_name": name} for i, name in enumerate(names)],
            "threshold": float(threshold)}


# colour of a label: by its index in the class map (RViz shows nodes of one label in one colour)
PALETTE = [(0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16), (0.58, 0.4, 0.74),
           (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.5, 0.5, 0.5), (0.74, 0.74, 0.13), (0.09, 0.75, 0.81)]
UNKNOWN_COLOUR = (1.0, 1.0, 1.0)
# visualization_msgs/Marker type and action codes
SPHERE, LINE_STRIP, TEXT_VIEW_FACING = 2, 4, 9
ADD, DELETEALL = 0, 3


def label_colour(label: str, labels: list[str]) -> dict[str, float]:
    """``std_msgs/ColorRGBA`` of a label (white for one outside the class map)."""
    r, g, b = PALETTE[labels.index(label) % len(PALETTE)] if label in labels else UNKNOWN_COLOUR
    return {"r": r, "g": g, "b": b, "a": 1.0}


def map_markers(node_map: Any, labels: list[str], hdr: dict[str, Any]) -> dict[str, Any]:
    """``visualization_msgs/MarkerArray`` of a robot's map (``GET /v1/robots/{id}/map``) in the
    frame of ``hdr``: first a DELETEALL (nodes the service dropped vanish), then per node with a
    pose a sphere coloured by its label and its label as text, and per path a line strip along
    its edges. Node poses are REP 103 (the service's are converted back)."""
    where = {n.node_id: REP103.pose_from_service(n.pose) for n in node_map.nodes if n.pose is not None}
    markers: list[dict[str, Any]] = [{"header": hdr, "ns": "scenepolicy", "id": 0, "action": DELETEALL}]

    def marker(ns: str, ident: int, kind: int, **fields: Any) -> dict[str, Any]:
        return {"header": hdr, "ns": ns, "id": ident, "type": kind, "action": ADD,
                "pose": {"orientation": {"w": 1.0}}, **fields}

    for k, node in enumerate(n for n in node_map.nodes if n.node_id in where):
        x, y, _ = where[node.node_id]
        colour = label_colour(node.label, labels)
        markers.append(marker("scenepolicy_nodes", k, SPHERE, scale={"x": 0.3, "y": 0.3, "z": 0.3}, color=colour,
                              pose={"position": {"x": x, "y": y, "z": 0.15}, "orientation": {"w": 1.0}}))
        markers.append(marker("scenepolicy_labels", k, TEXT_VIEW_FACING, scale={"z": 0.2}, color=colour,
                              text=f"{node.node_id}: {node.label}",
                              pose={"position": {"x": x, "y": y, "z": 0.5}, "orientation": {"w": 1.0}}))
    paths: dict[int, list[dict[str, float]]] = {}
    for edge in node_map.edges:
        if edge.source in where and edge.target in where:
            strip = paths.setdefault(edge.path, [])
            a, b = ({"x": where[n][0], "y": where[n][1], "z": 0.15} for n in (edge.source, edge.target))
            if not strip or strip[-1] != a:
                strip.append(a)
            strip.append(b)
    for path, points in sorted(paths.items()):
        markers.append(marker("scenepolicy_edges", path, LINE_STRIP, scale={"x": 0.05}, points=points,
                              color={"r": 0.2, "g": 0.2, "b": 0.2, "a": 1.0}))
    return {"markers": markers}


def pose_from_transform(translation: Any, rotation: Any) -> tuple[float, float, float]:
    """REP 103 ``(x, y, yaw)`` of a ``geometry_msgs/Transform`` (translation, rotation quaternion)."""
    return (float(translation.x), float(translation.y),
            quaternion_to_yaw(rotation.x, rotation.y, rotation.z, rotation.w))


class PoseSource:
    """The robot's pose for a node: TF ``map_frame -> base_frame`` (``lookup_tf()``: a pose or
    None when the transform is not available), else the latest odometry pose (``odom()``), else
    None. Logs one line whenever the source changes, not once per node."""

    def __init__(self, lookup_tf: Callable[[], tuple[float, float, float] | None],
                 odom: Callable[[], tuple[float, float, float] | None], frames: str, log: Callable[[str], None] = print):
        self.lookup_tf, self.odom, self.frames, self.log = lookup_tf, odom, frames, log
        self.source = "tf"

    def __call__(self) -> tuple[float, float, float] | None:
        pose = self.lookup_tf()
        source = "tf"
        if pose is None:
            pose = self.odom()
            source = "odom" if pose is not None else "none"
        if source != self.source:
            self.log({"tf": f"scenepolicy: node poses from TF {self.frames} again",
                      "odom": f"scenepolicy: no TF {self.frames}: node poses from odometry",
                      "none": f"scenepolicy: no TF {self.frames} and no odometry: nodes sent without a pose"}[source])
            self.source = source
        return pose


@dataclass
class ServiceStatus:
    """What diagnostics report: whether the service answered, the last latency, the last error."""

    reachable: bool | None = None           # None: not asked yet
    last_latency_ms: float | None = None
    last_error: str = ""
    nodes_labelled: int = 0

    def diagnostic(self, url: str) -> tuple[str, str, dict[str, str]]:
        """``(level, message, values)``; level is a name of ``diagnostic_msgs/DiagnosticStatus`` (OK, WARN, ERROR)."""
        values = {"service_url": url, "reachable": {None: "unknown", True: "yes", False: "no"}[self.reachable],
                  "last_latency_ms": "none" if self.last_latency_ms is None else f"{self.last_latency_ms:.1f}",
                  "last_error": self.last_error or "none", "nodes_labelled": str(self.nodes_labelled)}
        if self.reachable is False:
            return "ERROR", f"service unreachable: {self.last_error}", values
        if self.last_error:
            return "WARN", self.last_error, values
        if self.reachable is None:
            return "WARN", "service not contacted yet", values
        return "OK", "service reachable", values


def quaternion_to_yaw(x: float, y: float, z: float, w: float) -> float:
    """Yaw (rotation about z, REP 103: counter-clockwise positive, radians) of a unit quaternion."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


# sensor_msgs/Image encodings read without cv_bridge: bytes per pixel and Pillow's raw mode
RAW_ENCODINGS = {"rgb8": (3, "RGB", "RGB"), "bgr8": (3, "RGB", "BGR"), "mono8": (1, "L", "L"),
                 "rgba8": (4, "RGBA", "RGBA"), "bgra8": (4, "RGBA", "BGRA")}


def check_raw(encoding: str, width: int, height: int, step: int, size: int) -> None:
    """Raise BridgeError unless a ``sensor_msgs/Image`` of these fields can be read (the
    encoding is one of RAW_ENCODINGS; ``step`` holds a row; ``size`` = ``step * height``)."""
    if encoding not in RAW_ENCODINGS:
        raise BridgeError(f"image encoding {encoding!r} is not supported: publish one of {', '.join(RAW_ENCODINGS)} "
                          "(or set image_transport:=compressed for a JPEG/PNG topic)")
    channels = RAW_ENCODINGS[encoding][0]
    if width <= 0 or height <= 0:
        raise BridgeError(f"image of {width}x{height} pixels is empty")
    if step < width * channels:
        raise BridgeError(f"image step {step} is shorter than a row of {width} {encoding} pixels "
                          f"({width * channels} bytes)")
    if size != step * height:
        raise BridgeError(f"image data of {size} bytes does not match step x height = {step} x {height} "
                          f"= {step * height} bytes")


def raw_to_jpeg(encoding: str, width: int, height: int, step: int, data: bytes | bytearray | memoryview,
                quality: int = 90) -> bytes:
    """A ``sensor_msgs/Image`` (8-bit encodings of RAW_ENCODINGS) as JPEG bytes (Pillow; alpha dropped)."""
    from PIL import Image

    check_raw(encoding, width, height, step, len(data))
    _, mode, rawmode = RAW_ENCODINGS[encoding]
    img = Image.frombuffer(mode, (width, height), bytes(data), "raw", rawmode, step, 1)
    if img.mode == "RGBA":
        img = img.convert("RGB")
    out = io.BytesIO()
    img.save(out, format="JPEG", quality=quality)
    return out.getvalue()


class OnceLog:
    """Logs each distinct message once (a bad camera stream would repeat it at every frame)."""

    def __init__(self, log: Callable[[str], None]):
        self.log, self.seen = log, set()

    def __call__(self, message: str) -> None:
        if message not in self.seen:
            self.seen.add(message)
            self.log(message)


def frame_bytes(fmt: str, data: bytes | bytearray | list) -> bytes:
    """The encoded image of a ``sensor_msgs/CompressedImage`` (``format`` e.g. ``jpeg`` or
    ``bgr8; jpeg compressed bgr8``), checked by content: JPEG or PNG, what the service reads."""
    raw = bytes(data)
    if raw[:3] == b"\xff\xd8\xff" or raw[:8] == b"\x89PNG\r\n\x1a\n":
        return raw
    if "compressedDepth" in fmt:
        raise BridgeError(f"image format {fmt!r} is a compressed depth image: subscribe to the colour camera's compressed topic")
    raise BridgeError(f"image of format {fmt!r} ({len(raw)} bytes) is neither JPEG nor PNG: "
                      "publish the camera through image_transport's 'compressed' plugin (jpeg or png)")


class Frame:
    """One camera frame: its image bytes (JPEG or PNG) and when it arrived (``time.monotonic()``).
    A raw frame is encoded on first use, once, so frames the bridge never sends cost no encode."""

    def __init__(self, data: bytes | None, received: float, encode: Callable[[], bytes] | None = None):
        self._data, self._encode, self.received = data, encode, received
        self._lock = threading.Lock()

    @property
    def data(self) -> bytes:
        with self._lock:
            if self._data is None:
                self._data, self._encode = self._encode(), None
            return self._data


class LatestFrame:
    """The newest camera frame, and a wait for one that arrived after a given moment."""

    def __init__(self, clock: Callable[[], float] = time.monotonic):
        self._cond = threading.Condition()
        self._frame: Frame | None = None
        self._clock = clock

    def put(self, fmt: str, data: bytes) -> None:
        """A ``sensor_msgs/CompressedImage`` (``format``, ``data``)."""
        self._keep(Frame(frame_bytes(fmt, data), self._clock()))

    def put_raw(self, encoding: str, width: int, height: int, step: int, data: bytes | bytearray | memoryview,
                quality: int = 90) -> None:
        """A ``sensor_msgs/Image``: checked now (BridgeError), encoded to JPEG when first used."""
        check_raw(encoding, width, height, step, len(data))
        raw = bytes(data)
        self._keep(Frame(None, self._clock(), lambda: raw_to_jpeg(encoding, width, height, step, raw, quality)))

    def _keep(self, frame: Frame) -> None:
        with self._cond:
            self._frame = frame
            self._cond.notify_all()

    def latest(self) -> Frame | None:
        with self._cond:
            return self._frame

    def wait_newer(self, after: float, timeout: float, what: str = "the turn") -> bytes:
        """The first frame received after ``after`` (monotonic seconds), waiting up to ``timeout`` s."""
        deadline = self._clock() + timeout
        with self._cond:
            while self._frame is None or self._frame.received <= after:
                left = deadline - self._clock()
                if left <= 0:
                    seen = "no frame yet" if self._frame is None else f"the newest is {after - self._frame.received:.2f} s too old"
                    raise BridgeError(f"no camera frame newer than {what} within {timeout:g} s ({seen}): "
                                      "check the image topic, or raise frame_timeout_s")
                self._cond.wait(left)
            frame = self._frame
        return frame.data                      # a raw frame's encode, outside the lock the camera needs


class Turner:
    """Turns the robot in place by ``rad`` radians (REP 103: positive = counter-clockwise), blocking."""

    def turn(self, rad: float) -> None:  # pragma: no cover - interface
        raise NotImplementedError


def spin_time_allowance(rad: float, max_angular_speed: float, margin_s: float = 5.0) -> float:
    """Seconds to allow a Nav2 Spin of ``rad``: the turn at ``max_angular_speed`` twice over, plus a margin."""
    return 2.0 * abs(rad) / max_angular_speed + margin_s


class SpinTurner(Turner):
    """Through Nav2's ``Spin`` action (``nav2_msgs/action/Spin``: ``target_yaw`` in radians,
    counter-clockwise positive; ``time_allowance``). ``send_goal(target_yaw, time_allowance_s)``
    is supplied by the ROS shell: it sends the goal, waits for the result and returns
    ``(succeeded, detail)``."""

    def __init__(self, send_goal: Callable[[float, float], tuple[bool, str]], max_angular_speed: float):
        self.send_goal = send_goal
        self.max_angular_speed = max_angular_speed

    def turn(self, rad: float) -> None:
        if abs(rad) < 1e-9:
            return
        ok, detail = self.send_goal(float(rad), spin_time_allowance(rad, self.max_angular_speed))
        if not ok:
            raise BridgeError(f"Nav2 Spin by {math.degrees(rad):+.0f} degrees failed ({detail}): "
                              "check the spin action server (behavior_server) and the costmap around the robot")


class CallbackTurner(Turner):
    """Calls ``fn(rad)`` (radians, counter-clockwise positive) and treats a return as done."""

    def __init__(self, fn: Callable[[float], Any]):
        self.fn = fn

    def turn(self, rad: float) -> None:
        if abs(rad) < 1e-9:
            return
        try:
            self.fn(float(rad))
        except Exception as e:  # a user's callback: report it in one line
            raise BridgeError(f"turn callback failed turning by {rad:+.3f} rad ({type(e).__name__}: {e})") from None


def load_callback(spec: str) -> Callable[[float], Any]:
    """``"package.module:function"`` -> the function (parameter ``turn_callback``)."""
    mod_name, sep, attr = spec.partition(":")
    if not sep or not mod_name or not attr:
        raise BridgeError(f"turn_callback={spec!r}: expected 'package.module:function'")
    try:
        mod = importlib.import_module(mod_name)
    except ImportError as e:
        raise BridgeError(f"turn_callback={spec!r}: cannot import {mod_name} ({e})") from None
    fn = getattr(mod, attr, None)
    if not callable(fn):
        raise BridgeError(f"turn_callback={spec!r}: {mod_name} has no function {attr!r}")
    return fn


def parse_trigger(text: str) -> tuple[str | None, bool]:
    """A trigger message (``std_msgs/String`` on ``trigger_topic``) -> ``(node_id, new_path)``:
    ``""`` (a generated node id), a node id, or JSON ``{"node_id": "n7", "new_path": true}``."""
    text = (text or "").strip()
    if not text.startswith("{"):
        return (text or None), False
    try:
        obj = json.loads(text)
    except ValueError as e:
        raise BridgeError(f"trigger {text[:60]!r} is not valid JSON ({e})") from None
    if not isinstance(obj, dict) or set(obj) - {"node_id", "new_path"}:
        raise BridgeError(f"trigger {text[:60]!r}: expected {{\"node_id\": ..., \"new_path\": true|false}}")
    node_id, new_path = obj.get("node_id"), obj.get("new_path", False)
    if node_id is not None and not isinstance(node_id, str) or not isinstance(new_path, bool):
        raise BridgeError(f"trigger {text[:60]!r}: node_id must be a string and new_path true or false")
    return node_id or None, new_path


def label_message(result: Any, robot_id: str, pose: tuple[float, float, float] | None, stamp: float) -> str:
    """The JSON published on ``details_topic`` (``std_msgs/String``) for a labelled node; ``stamp``
    is the node clock's time in seconds."""
    return json.dumps({
        "robot_id": robot_id, "node_id": result.node_id, "label": result.label, "score": result.score,
        "probs": dict(result.probs or {}), "decision": result.decision, "angle_deg": result.angle_deg,
        "turn_rad": None if result.angle_deg is None else REP103.turn(result.angle_deg),
        "recognized": result.recognized, "unknown": is_unknown(result),
        "pose": None if pose is None else {"x": pose[0], "y": pose[1], "yaw": pose[2]},
        "stamp": stamp,
    }, sort_keys=True)


def _wall_clock() -> tuple[int, int]:
    ns = time.time_ns()
    return ns // 1_000_000_000, ns % 1_000_000_000


@dataclass
class Bridge:
    """One robot's bridge. ``publish(topic, fields)`` sends a message: ``topic`` is one of
    ``labels``, ``label_info``, ``map``, ``details`` (the ``*_topic`` parameters), ``fields`` the
    message as a dict. ``pose()`` returns the robot's REP 103 pose ``(x, y, yaw)`` or None;
    ``now()`` the node's clock as ``(sec, nanosec)``."""

    config: BridgeConfig
    frames: LatestFrame
    turner: Turner
    publish: Callable[[str, dict[str, Any]], None]
    pose: Callable[[], tuple[float, float, float] | None] = lambda: None
    client: Client | None = None
    clock: Callable[[], float] = time.monotonic
    now: Callable[[], tuple[int, int]] = _wall_clock
    log: Callable[[str], None] = print
    environ: Mapping[str, str] = field(default_factory=lambda: os.environ)
    status: ServiceStatus = field(default_factory=ServiceStatus)
    labels: list[str] | None = None          # the service's class map, once it answered
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _labelled_any: bool = False

    def __post_init__(self) -> None:
        self.config.check()
        if self.client is None:
            self.client = Client(self.config.service_url, api_key=resolve_api_key(self.config, self.environ),
                                 timeout=self.config.request_timeout_s, retry=self.config.retries, convention=REP103)
        elif self.client.convention is not REP103:
            raise BridgeError("the bridge's client must use convention='rep103' (ROS turns and poses)")

    def _failed(self, what: str, e: Exception) -> None:
        self.status.last_error = f"{what}: {e}"
        if isinstance(e, ScenePolicyError):           # no answer at all, or an answer (a refusal, an error)
            self.status.reachable = not isinstance(e, TransportError)
        self.log(f"scenepolicy: {self.status.last_error}")

    def probe(self) -> bool:
        """Ask the service whether it is ready (diagnostics); the first answer also fetches the
        class map and publishes it on the latched ``label_info`` topic. True when ready."""
        t0 = time.monotonic()
        try:
            ready = self.client.ready().ready
            if ready and self.labels is None:
                self.labels = self.client.labels()
                self.publish("label_info", label_info(self.labels, header(self.now(), self.config.label_frame_id),
                                                      self.config.unknown_below))
        except ScenePolicyError as e:
            self._failed("service check failed", e)
            return False
        self.status.reachable = True
        self.status.last_latency_ms = (time.monotonic() - t0) * 1e3
        if not ready:
            self.status.last_error = "service not ready (bundle loading or warming up)"
        elif self.status.last_error.startswith(("service check failed", "service not ready")):
            self.status.last_error = ""
        return ready

    def on_trigger(self, text: str, received: float | None = None) -> str | None:
        """A trigger message; ``received``: when it arrived (``clock()``; default now)."""
        try:
            node_id, new_path = parse_trigger(text)
        except BridgeError as e:
            self.log(f"scenepolicy: {e}")
            return None
        return self.label_node(node_id, new_path, received=received)

    def trigger(self, received: float | None = None) -> tuple[bool, str]:
        """The ``std_srvs/Trigger`` service: label the node the robot stands at; ``(success, message)``."""
        text = self.label_node(received=received)
        if text is None:
            return False, self.status.last_error or "node not labelled"
        got = json.loads(text)
        return True, f"node {got['node_id']}: {got['label']} ({got['score']:.2f})"

    def label_node(self, node_id: str | None = None, new_path: bool = False,
                   received: float | None = None) -> str | None:
        """Label the node the robot stands at; returns the node's JSON (as on ``details``), or
        None after a failure (logged in one line; the service's session is unchanged by a failed
        exchange). Publishes the classification, the details and the updated map.
        The initial view is the first frame received after the trigger (``received``, ``clock()``
        seconds; default now), waiting up to ``frame_timeout_s``: a robot publishes its new view
        and the trigger together, and the trigger may overtake the image on the way.
        The first node the bridge labels starts a new path. A node left waiting for its view
        (a turn that failed) is labelled from its initial image when the next one comes
        (``abandon_pending``), so one failed turn does not stall the map."""
        received = self.clock() if received is None else received
        with self._lock:                              # one node at a time per robot
            if self.frames.latest() is None:
                self.status.last_error = f"no camera frame on {self.config.image_topic} yet"
                self.log(f"scenepolicy: {self.status.last_error}: node not labelled")
                return None
            # the initial view: a frame received after the trigger; after a turn, only a frame that
            # arrived at least settle_s after the turn ended (no motion blur, no view from mid-turn)
            not_before = [received]
            waits = ["the trigger"]
            robot_s = [0.0]                            # time spent turning and waiting for frames

            def capture() -> bytes:
                t0 = time.monotonic()
                try:
                    return self.frames.wait_newer(not_before[0], self.config.frame_timeout_s + self.config.settle_s,
                                                  what=waits[0])
                finally:
                    robot_s[0] += time.monotonic() - t0

            def rotate(rad: float) -> None:
                self.status.reachable = True          # the service answered: it asked for this turn
                t0 = time.monotonic()
                try:
                    self.turner.turn(rad)
                finally:
                    robot_s[0] += time.monotonic() - t0
                not_before[0] = self.clock() + self.config.settle_s
                waits[0] = "the turn"

            pose = self.pose()
            t0 = time.monotonic()
            try:
                result = self.client.label_node(self.config.robot_id, capture, rotate, node_id=node_id, pose=pose,
                                                new_path=new_path or not self._labelled_any,
                                                turn_back=self.config.turn_back, abandon_pending=True,
                                                unknown_below=self.config.unknown_below or None)
            except (BridgeError, ScenePolicyError) as e:
                self._failed(f"node {node_id or '(new)'} not labelled", e)
                return None
            self.status.reachable = True
            self.status.last_latency_ms = (time.monotonic() - t0 - robot_s[0]) * 1e3
            self.status.last_error = ""
            self.status.nodes_labelled += 1
            self._labelled_any = True
            now = self.now()
            hdr = header(now, self.config.label_frame_id)
            self.publish("labels", classification(result, hdr))
            text = label_message(result, self.config.robot_id, pose, now[0] + now[1] * 1e-9)
            if self.config.details_topic:
                self.publish("details", {"data": text})
            self._publish_map(now)
            return text

    def _publish_map(self, now: tuple[int, int]) -> None:
        try:
            if self.labels is None:
                self.labels = self.client.labels()
                self.publish("label_info", label_info(self.labels, header(now, self.config.label_frame_id),
                                                      self.config.unknown_below))
            node_map = self.client.map(self.config.robot_id)
        except ScenePolicyError as e:
            self._failed("map not updated", e)
            return
        self.publish("map", map_markers(node_map, self.labels, header(now, self.config.map_frame)))

"""Everything the ROS 2 node does, without ROS: plain Python on the SDK (``scenepolicy_client``),
so the tests run it where rclpy is not installable. ``node.py`` only wires it to rclpy.

Flow of one map node (``Bridge.label_node``): take the newest camera frame
(``sensor_msgs/CompressedImage``, JPEG or PNG), send it; when the service asks to rotate, turn
in place through a :class:`Turner` (a Nav2 ``Spin`` action, or a configured callback), wait for a
frame captured *after* the turn, send it; optionally turn back; publish the label as JSON.
Angles follow REP 103 (radians, counter-clockwise positive); the SDK's ``convention="rep103"``
converts from the service's degrees clockwise-positive.
"""

from __future__ import annotations

import importlib
import json
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

from scenepolicy_client import REP103, Client, ScenePolicyError

__all__ = ["BridgeConfig", "BridgeError", "parse_trigger", "Frame", "LatestFrame", "Turner", "SpinTurner", "CallbackTurner",
           "Bridge", "quaternion_to_yaw", "frame_bytes", "load_callback", "label_message", "spin_time_allowance"]


class BridgeError(RuntimeError):
    """A failure of one node's exchange, with a one-line message saying what to fix."""


@dataclass
class BridgeConfig:
    """The node's ROS parameters (same names)."""

    service_url: str = "http://127.0.0.1:8000"
    robot_id: str = "robot"
    api_key: str = ""
    image_topic: str = "camera/image_raw/compressed"
    trigger_topic: str = "scenepolicy/label_node"
    labels_topic: str = "scenepolicy/labels"
    odom_topic: str = ""                      # nav_msgs/Odometry for node poses; "" = no pose
    turn: str = "spin"                        # "spin" (Nav2 Spin action) or "callback"
    spin_action: str = "spin"
    turn_callback: str = ""                   # "package.module:function", called with radians (REP 103)
    max_angular_speed: float = 0.5            # rad/s, for the Spin time allowance
    turn_back: bool = True
    frame_timeout_s: float = 3.0              # wait for a frame newer than the turn
    settle_s: float = 0.2                     # after a turn, frames older than this are not used
    request_timeout_s: float = 10.0
    retries: int = 3

    def check(self) -> "BridgeConfig":
        if self.turn not in ("spin", "callback"):
            raise BridgeError(f"parameter turn={self.turn!r}: use 'spin' (Nav2 Spin action) or 'callback'")
        if self.turn == "callback" and not self.turn_callback:
            raise BridgeError("parameter turn=callback needs turn_callback='package.module:function'")
        if self.max_angular_speed <= 0:
            raise BridgeError(f"parameter max_angular_speed={self.max_angular_speed}: must be > 0 rad/s")
        if self.frame_timeout_s <= 0:
            raise BridgeError(f"parameter frame_timeout_s={self.frame_timeout_s}: must be > 0")
        return self


def quaternion_to_yaw(x: float, y: float, z: float, w: float) -> float:
    """Yaw (rotation about z, REP 103: counter-clockwise positive, radians) of a unit quaternion."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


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


@dataclass(frozen=True)
class Frame:
    data: bytes
    received: float            # time.monotonic() when the message arrived


class LatestFrame:
    """The newest camera frame, and a wait for one that arrived after a given moment."""

    def __init__(self, clock: Callable[[], float] = time.monotonic):
        self._cond = threading.Condition()
        self._frame: Frame | None = None
        self._clock = clock

    def put(self, fmt: str, data: bytes) -> None:
        frame = Frame(frame_bytes(fmt, data), self._clock())
        with self._cond:
            self._frame = frame
            self._cond.notify_all()

    def latest(self) -> Frame | None:
        with self._cond:
            return self._frame

    def wait_newer(self, after: float, timeout: float) -> bytes:
        """The first frame received after ``after`` (monotonic seconds), waiting up to ``timeout`` s."""
        deadline = self._clock() + timeout
        with self._cond:
            while self._frame is None or self._frame.received <= after:
                left = deadline - self._clock()
                if left <= 0:
                    seen = "no frame yet" if self._frame is None else f"the newest is {after - self._frame.received:.2f} s too old"
                    raise BridgeError(f"no camera frame newer than the turn within {timeout:g} s ({seen}): "
                                      "check the image topic, or raise frame_timeout_s")
                self._cond.wait(left)
            return self._frame.data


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
    """The JSON published on ``labels_topic`` (``std_msgs/String``) for a labelled node."""
    return json.dumps({
        "robot_id": robot_id, "node_id": result.node_id, "label": result.label, "score": result.score,
        "probs": dict(result.probs or {}), "decision": result.decision, "angle_deg": result.angle_deg,
        "turn_rad": None if result.angle_deg is None else REP103.turn(result.angle_deg),
        "recognized": result.recognized,
        "pose": None if pose is None else {"x": pose[0], "y": pose[1], "yaw": pose[2]},
        "stamp": stamp,
    }, sort_keys=True)


@dataclass
class Bridge:
    """One robot's bridge. ``publish(json_text)`` sends a label; ``pose()`` returns the robot's
    REP 103 pose ``(x, y, yaw)`` or None."""

    config: BridgeConfig
    frames: LatestFrame
    turner: Turner
    publish: Callable[[str], None]
    pose: Callable[[], tuple[float, float, float] | None] = lambda: None
    client: Client | None = None
    clock: Callable[[], float] = time.monotonic
    log: Callable[[str], None] = print
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _labelled_any: bool = False

    def __post_init__(self) -> None:
        self.config.check()
        if self.client is None:
            self.client = Client(self.config.service_url, api_key=self.config.api_key or None,
                                 timeout=self.config.request_timeout_s, retry=self.config.retries, convention=REP103)
        elif self.client.convention is not REP103:
            raise BridgeError("the bridge's client must use convention='rep103' (ROS turns and poses)")

    def on_trigger(self, text: str) -> str | None:
        try:
            node_id, new_path = parse_trigger(text)
        except BridgeError as e:
            self.log(f"scenepolicy: {e}")
            return None
        return self.label_node(node_id, new_path)

    def label_node(self, node_id: str | None = None, new_path: bool = False) -> str | None:
        """Label the node the robot stands at; returns the published JSON, or None after a
        failure (logged in one line; the service's session is unchanged by a failed exchange).
        The first node the bridge labels starts a new path. A node left waiting for its view
        (a turn that failed) is labelled from its initial image when the next one comes
        (``abandon_pending``), so one failed turn does not stall the map."""
        with self._lock:                              # one node at a time per robot
            first = self.frames.latest()
            if first is None:
                self.log(f"scenepolicy: no camera frame on {self.config.image_topic} yet: node not labelled")
                return None
            # the initial view is the newest frame; after a turn, only a frame that arrived at
            # least settle_s after the turn ended (no motion blur, no view from mid-turn)
            not_before = [first.received - 1e-9]

            def capture() -> bytes:
                return self.frames.wait_newer(not_before[0], self.config.frame_timeout_s + self.config.settle_s)

            def rotate(rad: float) -> None:
                self.turner.turn(rad)
                not_before[0] = self.clock() + self.config.settle_s

            pose = self.pose()
            try:
                result = self.client.label_node(self.config.robot_id, capture, rotate, node_id=node_id, pose=pose,
                                                new_path=new_path or not self._labelled_any,
                                                turn_back=self.config.turn_back, abandon_pending=True)
            except (BridgeError, ScenePolicyError) as e:
                self.log(f"scenepolicy: node {node_id or '(new)'} not labelled: {e}")
                return None
            self._labelled_any = True
            text = label_message(result, self.config.robot_id, pose, time.time())
            self.publish(text)
            return text

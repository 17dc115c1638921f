"""A simulated robot for the ROS 2 live test (tests/ros2_live.py): the other end of the
scenepolicy node, over real rclpy and DDS. It stands at a node of a walk through a simulated
home (tests/ros2_scene.py) and

- publishes its camera with sensor-data QoS (best effort) at ``fps``: the view it faces as raw
  ``sensor_msgs/Image`` (``camera/image_raw``, rgb8) and as JPEG ``sensor_msgs/CompressedImage``
  (``camera/image_raw/compressed``), stamped from its simulated clock, and a depth camera
  (``camera/depth/image_raw``, 16UC1: an encoding the node does not read);
- runs a Nav2-style ``nav2_msgs/action/Spin`` server (``spin``): a goal turns the robot by
  ``target_yaw`` (REP 103: radians, counter-clockwise positive) in 30-degree views after
  ``turn_s``; while it turns the camera still shows the view it started from, so a frame taken
  during the turn is the wrong one;
- broadcasts TF ``map -> base_link`` and publishes ``nav_msgs/Odometry`` on ``odom`` (each can be
  switched off; odometry reports its pose shifted by ``odom_offset``, so which source a pose came
  from shows);
- publishes ``/clock`` (simulation time from ``clock_start`` s), for a node run with use_sim_time.
"""

from __future__ import annotations

import io
import json
import math
import threading
import time
from pathlib import Path

from builtin_interfaces.msg import Time as TimeMsg
from geometry_msgs.msg import TransformStamped
from nav2_msgs.action import Spin
from nav_msgs.msg import Odometry
from PIL import Image as PILImage
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CompressedImage, Image
from tf2_ros import TransformBroadcaster

VIEWS = 12


def yaw_quaternion(yaw: float) -> tuple[float, float, float, float]:
    return 0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0)


class Scene:
    """scene.json of tests/ros2_scene.py: per node the 12 views (clockwise) and the arrival view."""

    def __init__(self, path: str | Path):
        doc = json.loads(Path(path).read_text())
        self.nodes = doc["nodes"]
        self._jpeg: dict[str, bytes] = {}
        self._rgb: dict[str, tuple[int, int, bytes]] = {}

    def jpeg(self, image: str) -> bytes:
        if image not in self._jpeg:
            self._jpeg[image] = Path(image).read_bytes()
        return self._jpeg[image]

    def rgb(self, image: str) -> tuple[int, int, bytes]:
        if image not in self._rgb:
            img = PILImage.open(io.BytesIO(self.jpeg(image))).convert("RGB")
            self._rgb[image] = (img.width, img.height, img.tobytes())
        return self._rgb[image]

    @staticmethod
    def turned(view: int, target_yaw: float) -> int:
        """The view after a turn by ``target_yaw`` (REP 103): +30 degrees counter-clockwise is one
        view back in the clockwise order."""
        hops = -math.degrees(target_yaw) / 30.0
        if abs(hops - round(hops)) > 1e-3:
            raise ValueError(f"a turn of {math.degrees(target_yaw):.2f} degrees is not a multiple of 30")
        return (view + int(round(hops))) % VIEWS


class SimRobot(Node):
    def __init__(self, scene: Scene, *, fps: float = 10.0, turn_s: float = 0.3, clock_start: float = 1000.0,
                 odom_offset: tuple[float, float] = (100.0, 50.0)):
        super().__init__("sim_robot")
        self.scene, self.turn_s, self.odom_offset = scene, turn_s, odom_offset
        self.lock = threading.Lock()
        self.node: int | None = None       # index into scene.nodes
        self.view = 0
        self.turning = False
        self.goals: list[float] = []       # every Spin goal's target_yaw, in order
        self.publish_tf = True
        self.publish_odom = True
        self.frames_sent = 0
        self._t0 = time.monotonic()
        self._clock_start = clock_start
        group = ReentrantCallbackGroup()
        self.raw_pub = self.create_publisher(Image, "camera/image_raw", qos_profile_sensor_data)
        self.jpeg_pub = self.create_publisher(CompressedImage, "camera/image_raw/compressed", qos_profile_sensor_data)
        # a depth camera: 16-bit frames, an encoding the scenepolicy node does not read
        self.depth_pub = self.create_publisher(Image, "camera/depth/image_raw", qos_profile_sensor_data)
        self.clock_pub = self.create_publisher(Clock, "/clock", 10)
        self.odom_pub = self.create_publisher(Odometry, "odom", 10)
        self.tf = TransformBroadcaster(self)
        self.executor_ = None                 # where the Spin server's node is spun (attach())
        self.spin_node: Node | None = None
        self.create_timer(0.02, self._tick_clock, callback_group=group)
        self.create_timer(1.0 / fps, self._tick_camera, callback_group=group)
        self.create_timer(0.05, self._tick_pose, callback_group=group)

    # --- simulated time ---

    def sim_now(self) -> float:
        return self._clock_start + (time.monotonic() - self._t0)

    def stamp(self) -> TimeMsg:
        t = self.sim_now()
        return TimeMsg(sec=int(t), nanosec=int((t % 1.0) * 1e9))

    def _tick_clock(self) -> None:
        self.clock_pub.publish(Clock(clock=self.stamp()))

    # --- where the robot is ---

    def go_to(self, index: int) -> None:
        """Stand at node ``index`` of the walk, facing its arrival view."""
        with self.lock:
            self.node, self.view = index, self.scene.nodes[index]["view"]

    def facing(self) -> str | None:
        with self.lock:
            return None if self.node is None else self.scene.nodes[self.node]["views"][self.view]

    def pose(self) -> tuple[float, float, float] | None:
        """REP 103 pose in the map: the node's position, the yaw of the view faced now."""
        with self.lock:
            if self.node is None:
                return None
            x, y, _ = self.scene.nodes[self.node]["pose"]
            return x, y, -math.radians(30 * self.view)

    def odom_pose(self) -> tuple[float, float, float] | None:
        pose = self.pose()
        return None if pose is None else (pose[0] + self.odom_offset[0], pose[1] + self.odom_offset[1], pose[2])

    def _tick_camera(self) -> None:
        image = self.facing()
        if image is None:
            return
        stamp = self.stamp()
        width, height, rgb = self.scene.rgb(image)
        raw = Image(width=width, height=height, encoding="rgb8", is_bigendian=0, step=width * 3, data=rgb)
        raw.header.stamp, raw.header.frame_id = stamp, "camera"
        jpeg = CompressedImage(format="jpeg", data=self.scene.jpeg(image))
        jpeg.header.stamp, jpeg.header.frame_id = stamp, "camera"
        depth = Image(width=width, height=height, encoding="16UC1", is_bigendian=0, step=width * 2,
                      data=bytes(width * height * 2))
        depth.header.stamp, depth.header.frame_id = stamp, "camera"
        self.raw_pub.publish(raw)
        self.jpeg_pub.publish(jpeg)
        self.depth_pub.publish(depth)
        self.frames_sent += 1

    def _tick_pose(self) -> None:
        pose = self.pose()
        if pose is None:
            return
        stamp = self.stamp()
        if self.publish_tf:
            t = TransformStamped()
            t.header.stamp, t.header.frame_id, t.child_frame_id = stamp, "map", "base_link"
            t.transform.translation.x, t.transform.translation.y = pose[0], pose[1]
            q = yaw_quaternion(pose[2])
            t.transform.rotation.x, t.transform.rotation.y, t.transform.rotation.z, t.transform.rotation.w = q
            self.tf.sendTransform(t)
        if self.publish_odom:
            x, y, yaw = self.odom_pose()
            o = Odometry()
            o.header.stamp, o.header.frame_id, o.child_frame_id = stamp, "odom", "base_link"
            o.pose.pose.position.x, o.pose.pose.position.y = x, y
            q = yaw_quaternion(yaw)
            o.pose.pose.orientation.x, o.pose.pose.orientation.y, o.pose.pose.orientation.z, o.pose.pose.orientation.w = q
            self.odom_pub.publish(o)

    # --- the Spin action server ---

    def attach(self, executor) -> None:
        """Spin this robot, and its Spin server, in ``executor``."""
        self.executor_ = executor
        executor.add_node(self)
        self.start_spin_server()

    def start_spin_server(self) -> None:
        """The Spin server runs on a node of its own, as Nav2's behavior_server does: it comes and
        goes by adding and removing that node (entities of a node being spun are left alone)."""
        self.spin_node = Node("sim_behavior_server")
        self.spin_server = ActionServer(self.spin_node, Spin, "spin", execute_callback=self._spin,
                     goal_callback=lambda goal: GoalResponse.ACCEPT, cancel_callback=lambda handle: CancelResponse.ACCEPT,
                     callback_group=ReentrantCallbackGroup())
        self.executor_.add_node(self.spin_node)

    def stop_spin_server(self) -> None:
        """Nav2's behavior_server gone: no Spin server on the graph."""
        if self.spin_node is not None:
            self.executor_.remove_node(self.spin_node)
            self.spin_node.destroy_node()
            self.spin_node = None

    def _spin(self, handle) -> Spin.Result:
        yaw = float(handle.request.target_yaw)
        self.goals.append(yaw)
        t0 = time.monotonic()
        with self.lock:
            self.turning = True
        time.sleep(self.turn_s)                       # turning: the camera still shows the old view
        with self.lock:
            self.view = Scene.turned(self.view, yaw)
            self.turning = False
        handle.succeed()
        result = Spin.Result()
        elapsed = time.monotonic() - t0
        result.total_elapsed_time.sec, result.total_elapsed_time.nanosec = int(elapsed), int((elapsed % 1.0) * 1e9)
        return result

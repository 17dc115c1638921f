"""The rclpy shell of the bridge: ROS parameters, subscriptions, the Nav2 Spin action client and
the label publisher. All logic is in ``bridge.py`` (tested without ROS); this file only wires it.
Not runnable on the project's development machines (rclpy is not installable there).

    ros2 run scenepolicy_ros2 scenepolicy_node --ros-args -p service_url:=http://edge-box:8000 \
        -p robot_id:=robot-1 -p image_topic:=/camera/image_raw/compressed
"""

from __future__ import annotations

import dataclasses
import queue
import threading

import rclpy
from nav2_msgs.action import Spin
from nav_msgs.msg import Odometry
from rclpy.action import ActionClient
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import CompressedImage
from std_msgs.msg import String

from scenepolicy_ros2.bridge import (Bridge, BridgeConfig, BridgeError, CallbackTurner, LatestFrame, SpinTurner,
                                     load_callback, quaternion_to_yaw)

_SUCCEEDED = 4  # action_msgs/GoalStatus.STATUS_SUCCEEDED


class ScenePolicyNode(Node):
    def __init__(self) -> None:
        super().__init__("scenepolicy")
        defaults = BridgeConfig()
        values = {f.name: self.declare_parameter(f.name, getattr(defaults, f.name)).value
                  for f in dataclasses.fields(BridgeConfig)}
        self.config = BridgeConfig(**values).check()
        group = ReentrantCallbackGroup()
        self.frames = LatestFrame()
        self._pose = None
        self.create_subscription(CompressedImage, self.config.image_topic, self._on_image, 2, callback_group=group)
        if self.config.odom_topic:
            self.create_subscription(Odometry, self.config.odom_topic, self._on_odom, 10, callback_group=group)
        self.create_subscription(String, self.config.trigger_topic, self._on_trigger, 10, callback_group=group)
        self.labels = self.create_publisher(String, self.config.labels_topic, 10)
        if self.config.turn == "spin":
            self.spin = ActionClient(self, Spin, self.config.spin_action, callback_group=group)
            turner = SpinTurner(self._spin, self.config.max_angular_speed)
        else:
            turner = CallbackTurner(load_callback(self.config.turn_callback))
        self.bridge = Bridge(self.config, self.frames, turner, self._publish, pose=lambda: self._pose,
                             log=lambda m: self.get_logger().warning(m))
        self._work: queue.Queue = queue.Queue()
        threading.Thread(target=self._worker, daemon=True).start()   # label_node blocks (HTTP, turns)

    def _on_image(self, msg: CompressedImage) -> None:
        try:
            self.frames.put(msg.format, msg.data)
        except BridgeError as e:
            self.get_logger().warning(str(e), throttle_duration_sec=10.0)

    def _on_odom(self, msg: Odometry) -> None:
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        self._pose = (p.x, p.y, quaternion_to_yaw(q.x, q.y, q.z, q.w))

    def _on_trigger(self, msg: String) -> None:
        self._work.put(msg.data)

    def _worker(self) -> None:
        while rclpy.ok():
            self.bridge.on_trigger(self._work.get())

    def _publish(self, text: str) -> None:
        self.labels.publish(String(data=text))

    def _spin(self, target_yaw: float, time_allowance_s: float) -> tuple[bool, str]:
        if not self.spin.wait_for_server(timeout_sec=5.0):
            return False, f"no action server '{self.config.spin_action}'"
        goal = Spin.Goal()
        goal.target_yaw = target_yaw
        goal.time_allowance.sec = int(time_allowance_s)
        goal.time_allowance.nanosec = int((time_allowance_s % 1.0) * 1e9)
        handle = self.spin.send_goal_async(goal)
        done = threading.Event()
        handle.add_done_callback(lambda _: done.set())
        if not done.wait(10.0) or not handle.result().accepted:
            return False, "goal not accepted"
        result_future = handle.result().get_result_async()
        finished = threading.Event()
        result_future.add_done_callback(lambda _: finished.set())
        if not finished.wait(time_allowance_s + 5.0):
            return False, f"no result within {time_allowance_s:.0f} s"
        status = result_future.result().status
        return status == _SUCCEEDED, f"status {status}"


def main(args=None) -> None:
    rclpy.init(args=args)
    try:
        node = ScenePolicyNode()
    except BridgeError as e:
        print(f"scenepolicy_node: {e}")
        rclpy.shutdown()
        raise SystemExit(2) from None
    executor = MultiThreadedExecutor()
    executor.add_node(node)
    try:
        executor.spin()
    finally:
        node.destroy_node()
        rclpy.shutdown()


if __name__ == "__main__":
    main()

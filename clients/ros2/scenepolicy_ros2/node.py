"""The rclpy shell of the bridge: ROS parameters, subscriptions, publishers, the Trigger service,
TF, diagnostics and the Nav2 Spin action client. All logic and every message's contents are in
``bridge.py`` (tested without ROS); this file only wires them to rclpy. ``make ros2-test`` runs it
under real rclpy, built with colcon and started by its launch file (tests/ros2_live.py).

    ros2 launch scenepolicy_ros2 scenepolicy.launch.py params_file:=my_robot.yaml
    ros2 run scenepolicy_ros2 scenepolicy_node --ros-args --params-file my_robot.yaml
"""

from __future__ import annotations

import dataclasses
import os
import queue
import signal
import sys
import threading
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticStatus
from diagnostic_updater import Updater
from nav2_msgs.action import Spin
from nav_msgs.msg import Odometry
from rclpy.action import ActionClient
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.duration import Duration
from rclpy.exceptions import NameValidationException, ParameterException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor

try:  # what the executor raises when a signal shut the context down between two of its waits
    from rclpy._rclpy_pybind11 import RCLError
except ImportError:  # another rclpy layout: no such race to tell apart
    class RCLError(Exception):  # type: ignore[no-redef]
        pass
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.time import Time
from rosidl_runtime_py.set_message import set_message_fields
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import String
from std_srvs.srv import Trigger
from tf2_ros import Buffer, TransformException, TransformListener
from vision_msgs.msg import Classification, LabelInfo
from visualization_msgs.msg import MarkerArray

from scenepolicy_ros2.bridge import (LATCHED, Bridge, BridgeConfig, BridgeError, CallbackTurner, LatestFrame, OnceLog,
                                     PoseSource, SpinTurner, load_callback, pose_from_transform, qos_settings,
                                     quaternion_to_yaw)

_SUCCEEDED = 4  # action_msgs/GoalStatus.STATUS_SUCCEEDED
_PROBE = object()  # a work item: ask the service /readyz (diagnostics)
_STOP = object()   # a work item: the node is shutting down
# the diagnostic_updater task; the updater names its status "<node name>: <task>" ("scenepolicy: service")
DIAGNOSTIC_TASK = "service"


def _qos(policies: dict) -> QoSProfile:
    return QoSProfile(depth=policies["depth"], reliability=ReliabilityPolicy[policies["reliability"]],
                      durability=DurabilityPolicy[policies["durability"]], history=HistoryPolicy[policies["history"]])


class ScenePolicyNode(Node):
    def __init__(self) -> None:
        super().__init__("scenepolicy")
        defaults = BridgeConfig()
        values = {f.name: self.declare_parameter(f.name, getattr(defaults, f.name)).value
                  for f in dataclasses.fields(BridgeConfig)}
        self.config = cfg = BridgeConfig(**values).check()
        group = ReentrantCallbackGroup()
        self.frames = LatestFrame()
        self._odom = None
        self._image_problem = OnceLog(self.get_logger().warning)   # a bad stream repeats it at every frame
        image_qos = _qos(qos_settings(cfg.image_qos, cfg.image_qos_depth))
        if cfg.image_transport == "raw":
            self.create_subscription(Image, cfg.image_topic, self._on_raw_image, image_qos, callback_group=group)
        else:
            self.create_subscription(CompressedImage, cfg.image_topic, self._on_image, image_qos, callback_group=group)
        if cfg.odom_topic:
            self.create_subscription(Odometry, cfg.odom_topic, self._on_odom, 10, callback_group=group)
        self.create_subscription(String, cfg.trigger_topic, self._on_trigger, 10, callback_group=group)
        self.create_service(Trigger, cfg.trigger_service, self._on_trigger_service, callback_group=group)
        self.publishers_by_topic = {
            "labels": (Classification, self.create_publisher(Classification, cfg.labels_topic, 10)),
            "label_info": (LabelInfo, self.create_publisher(LabelInfo, cfg.label_info_topic, _qos(LATCHED))),
            "map": (MarkerArray, self.create_publisher(MarkerArray, cfg.map_topic, _qos(LATCHED))),
        }
        if cfg.details_topic:
            self.publishers_by_topic["details"] = (String, self.create_publisher(String, cfg.details_topic, 10))
        self.tf = Buffer()
        self.tf_listener = TransformListener(self.tf, self)
        if cfg.turn == "spin":
            self.spin = ActionClient(self, Spin, cfg.spin_action, callback_group=group)
            turner = SpinTurner(self._spin, cfg.max_angular_speed)
        else:
            turner = CallbackTurner(load_callback(cfg.turn_callback))
        log = self.get_logger().warning
        pose = PoseSource(self._tf_pose, lambda: self._odom, f"{cfg.map_frame} -> {cfg.base_frame}", log=log)
        self.bridge = Bridge(cfg, self.frames, turner, self._publish, pose=pose, log=log,
                             now=lambda: self.get_clock().now().seconds_nanoseconds())
        self.diagnostics = Updater(self)
        self.diagnostics.setHardwareID(cfg.service_url)
        self.diagnostics.add(DIAGNOSTIC_TASK, self._diagnose)
        self._work: queue.Queue = queue.Queue()
        self._work.put(_PROBE)                                       # class map + reachability at start
        self.create_timer(cfg.health_period_s, lambda: self._work.put(_PROBE), callback_group=group)
        # HTTP and turns block: not in callbacks
        self._worker_thread = threading.Thread(target=self._worker, daemon=True)
        self._worker_thread.start()
        self.get_logger().info(f"scenepolicy: labelling frames from {cfg.image_topic} ({cfg.image_transport}) "
                               f"for robot {cfg.robot_id} at {cfg.service_url}")

    def stop(self, timeout: float = 2.0) -> None:
        """Let the worker finish its item and end (it may be waiting on the service or a turn)."""
        self._work.put(_STOP)
        self._worker_thread.join(timeout)

    def _on_image(self, msg: CompressedImage) -> None:
        try:
            self.frames.put(msg.format, msg.data)
        except BridgeError as e:
            self._image_problem(f"scenepolicy: {e}")

    def _on_raw_image(self, msg: Image) -> None:
        try:
            self.frames.put_raw(msg.encoding, msg.width, msg.height, msg.step, msg.data, self.config.jpeg_quality)
        except BridgeError as e:
            self._image_problem(f"scenepolicy: {e}")

    def _on_odom(self, msg: Odometry) -> None:
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        self._odom = (p.x, p.y, quaternion_to_yaw(q.x, q.y, q.z, q.w))

    def _tf_pose(self):
        try:
            t = self.tf.lookup_transform(self.config.map_frame, self.config.base_frame, Time(),
                                         timeout=Duration(seconds=self.config.tf_timeout_s))
        except TransformException:
            return None
        return pose_from_transform(t.transform.translation, t.transform.rotation)

    def _on_trigger(self, msg: String) -> None:
        self._work.put((msg.data, time.monotonic()))    # when it arrived: label a frame received after it

    def _on_trigger_service(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        response.success, response.message = self.bridge.trigger(received=time.monotonic())
        return response

    def _worker(self) -> None:
        while rclpy.ok():
            item = self._work.get()
            if item is _STOP:
                return
            if item is _PROBE:
                self.bridge.probe()
            else:
                self.bridge.on_trigger(*item)

    def _publish(self, topic: str, fields: dict) -> None:
        kind, publisher = self.publishers_by_topic[topic]
        msg = kind()
        set_message_fields(msg, fields)
        publisher.publish(msg)

    def _diagnose(self, stat):
        level, message, values = self.bridge.status.diagnostic(self.config.service_url)
        stat.summary(getattr(DiagnosticStatus, level), message)
        for key, value in values.items():
            stat.add(key, value)
        return stat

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


def _end_with_parent(interval_s: float = 0.5) -> None:
    """End the node, once and cleanly, when the process that started it ends. launch, stopped by
    SIGTERM, exits at once without stopping what it started; without this the node would run on
    as an orphan. The parent is watched (its pid changes when this process is reparented) rather
    than asking the kernel for a signal on its death (PR_SET_PDEATHSIG): that one comes again for
    each thread of a multi-threaded parent as it goes, and one after rclpy has removed its signal
    handlers kills the node by SIGTERM."""
    parent = os.getppid()
    if parent <= 1:                          # started by init (a container's entry point): nothing to follow
        return

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(interval_s)
        try:                                  # its output may have gone with it
            print(f"scenepolicy_node: the process that started it (pid {parent}) ended: shutting down",
                  file=sys.stderr, flush=True)
        except (OSError, ValueError):
            pass
        os.kill(os.getpid(), signal.SIGTERM)   # the same way out as a SIGTERM from outside

    threading.Thread(target=watch, name="scenepolicy-parent-watch", daemon=True).start()


def main(args=None) -> None:
    rclpy.init(args=args)
    _end_with_parent()                       # after rclpy.init: its SIGTERM handler is in place
    node = executor = None
    code, reason = 0, "spin ended"
    try:
        node = ScenePolicyNode()
        executor = MultiThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except BridgeError as e:
        print(f"scenepolicy_node: {e}", file=sys.stderr)
        code = 2
    except ParameterException as e:                   # a parameter of the wrong type
        print(f"scenepolicy_node: {e} (config/scenepolicy.yaml lists every parameter with its type)", file=sys.stderr)
        code = 2
    except NameValidationException as e:              # a topic or service name ROS refuses
        print(f"scenepolicy_node: {e}", file=sys.stderr)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException, RCLError) as e:
        # Ctrl-C (SIGINT) or SIGTERM: a normal way to stop a node, not an error; a second Ctrl-C
        # while shutting down is ignored so that the shutdown finishes. An RCLError with the context
        # still valid is a real failure; with it shut down, it is SIGTERM caught mid-wait.
        if isinstance(e, RCLError) and rclpy.ok():
            raise
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        reason = "ctrl-c" if isinstance(e, KeyboardInterrupt) else "shutdown requested"
    finally:
        if node is not None:
            node.get_logger().info(f"scenepolicy: shutting down ({reason})")
        # the order matters: an rclpy shut down under a spinning executor can abort the process
        if executor is not None:
            executor.shutdown(timeout_sec=2.0)
        if node is not None:
            node.stop()
            node.destroy_node()
        rclpy.try_shutdown()
    if code:
        raise SystemExit(code)


if __name__ == "__main__":
    main()

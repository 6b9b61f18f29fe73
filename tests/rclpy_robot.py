"""A free-running robot on ROS 2's own client library (rclpy, on whichever RMW the environment names:
Fast DDS by default), for the node's tests: every ``--dt`` it publishes ``/joint_states`` with its joints
in an order of its own, its position the newest command on ``/forward_position_controller/commands``
(an ideal position servo), and it counts what the node says on ``/diagnostics`` and ``/baornn/tip``.
It never waits for a command. On SIGINT, SIGTERM or after ``--duration`` it writes its counts as JSON.

    python tests/rclpy_robot.py --out robot.json --names j7,j6,... --start 0,0.5,... --dt 0.02
"""

from __future__ import annotations

import argparse
import json
import signal
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", required=True)
    parser.add_argument("--names", required=True, help="the joints in the model's order, comma-separated")
    parser.add_argument("--start", required=True, help="the start pose in the model's order, comma-separated")
    parser.add_argument("--dt", type=float, default=0.02)
    parser.add_argument("--duration", type=float, default=600.0)
    args = parser.parse_args()
    names = args.names.split(",")
    pose = [float(v) for v in args.start.split(",")]
    order = list(reversed(range(len(names))))  # its own order: the model's reversed

    rclpy.init()
    node = rclpy.create_node("test_robot")
    counts = {"states": 0, "commands": 0, "bad_commands": 0, "diagnostics": 0, "tips": 0, "last_diagnostic": None}

    def on_command(msg: Float64MultiArray) -> None:
        if len(msg.data) != len(pose):
            counts["bad_commands"] += 1
            return
        pose[:] = list(msg.data)  # the servo reaches it within the period
        counts["commands"] += 1

    def on_diagnostics(msg: DiagnosticArray) -> None:
        counts["diagnostics"] += 1
        counts["last_diagnostic"] = {kv.key: kv.value for status in msg.status for kv in status.values}

    def on_tip(_msg: PointStamped) -> None:
        counts["tips"] += 1

    node.create_subscription(Float64MultiArray, "/forward_position_controller/commands", on_command, 10)
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 10)
    node.create_subscription(PointStamped, "/baornn/tip", on_tip, qos_profile_sensor_data)
    publisher = node.create_publisher(JointState, "/joint_states", 10)
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(True))
    started = time.monotonic()
    k = 0
    while not stop and time.monotonic() - started < args.duration:
        k += 1
        while (wait := started + k * args.dt - time.monotonic()) > 0 and not stop:
            rclpy.spin_once(node, timeout_sec=wait)
        msg = JointState()
        msg.header.stamp = node.get_clock().now().to_msg()
        msg.name = [names[i] for i in order]
        msg.position = [pose[i] for i in order]
        publisher.publish(msg)
        counts["states"] += 1
    with open(args.out, "w") as f:
        json.dump(counts, f)
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()

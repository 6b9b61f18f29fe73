"""The node and the sim against a real ROS 2 on its default middleware: Jazzy's rclpy on Fast DDS
(``rmw_fastrtps_cpp``), in processes of their own, on this machine only.

Fast DDS advertises the machine's network addresses, not 127.0.0.1, even under
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``; and a Fast DDS participant held to loopback by a profile,
with no initial peers, never sends to ours: only our probing of 127.0.0.1 finds it, so the probing must
go on for as long as the node runs (Cyclone's defaults stop after 30 s).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("cyclonedds")
pytest.importorskip("rclpy")

from baornn_torch.ros.bus import CYCLONE_NS, FASTDDS_LOOPBACK_PROFILE, LOOPBACK_CONFIG, host_addresses, loopback_config  # noqa: E402

from .conftest import dds_domain

ROBOT = Path(__file__).resolve().parent / "rclpy_robot.py"
NAMES = [f"iiwa_joint_{i}" for i in range(1, 8)]
HOME = [0.0, 0.5, 0.0, -1.2, 0.0, 0.9, 0.0]
#: a Fast DDS profile of the tests' own, as a user holding a ROS 2 system to loopback writes it: UDP on
#: 127.0.0.1 only and no initial peers (its discovery goes to multicast, which Cyclone here never hears)
WHITELIST_ONLY = """<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>udp_lo</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList><address>127.0.0.1</address></interfaceWhiteList>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="lo" is_default_profile="true">
      <rtps>
        <userTransports><transport_id>udp_lo</transport_id></userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
"""


def _domain() -> int:
    """A DDS domain of this test's own (parallel workers must not hear each other)."""
    return dds_domain()


def _node(args: list[str], log: Path):
    env = {k: v for k, v in os.environ.items() if k != "CYCLONEDDS_URI"}  # the shipped configuration
    code = "import sys; from baornn_torch.ros.node import main; sys.argv = ['node', *sys.argv[1:]]; main()"
    return subprocess.Popen([sys.executable, "-c", code, *args], stdout=log.open("w"), stderr=subprocess.STDOUT, env=env)


def _robot(out: Path, domain: int, log: Path, **env):
    """The rclpy robot (tests/rclpy_robot.py) on Fast DDS, at the home pose, free-running at 50 Hz."""
    environment = {k: v for k, v in os.environ.items() if k not in ("RMW_IMPLEMENTATION", "FASTRTPS_DEFAULT_PROFILES_FILE")}
    environment.update(ROS_DOMAIN_ID=str(domain), **env)
    args = ["--out", str(out), "--names", ",".join(NAMES), "--start", ",".join(map(str, HOME)), "--dt", "0.02"]
    return subprocess.Popen([sys.executable, str(ROBOT), *args], stdout=log.open("w"), stderr=subprocess.STDOUT, env=environment)


def _wait_for(path: Path, text: str, timeout: float, process) -> None:
    """Until ``text`` is in the log at ``path`` of ``process`` (which must not end before)."""
    until = time.monotonic() + timeout
    while text not in path.read_text():
        assert time.monotonic() < until and process.poll() is None, f"{text!r} not in {path.name}: {path.read_text()[-2000:]}"
        time.sleep(0.2)


def _stop(process, timeout: float = 30) -> None:
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
    process.wait(timeout=timeout)


def test_the_configuration_adds_this_machines_addresses_for_unicast_only():
    """Cyclone reaches an address Fast DDS advertises only through an interface of its own: each of this
    machine's addresses is one, without multicast, beside loopback; the peers probed stay 127.0.0.1's,
    every second, never pruned."""
    root = ET.fromstring(loopback_config(["192.0.2.7", "10.1.2.3"]))
    ns = {"c": CYCLONE_NS}
    interfaces = root.findall(".//c:Interfaces/c:NetworkInterface", ns)
    assert [(i.get("address"), i.get("multicast")) for i in interfaces] == [
        ("127.0.0.1", None),
        ("192.0.2.7", "false"),
        ("10.1.2.3", "false"),
    ]
    assert root.find(".//c:General/c:AllowMulticast", ns).text == "false"
    assert [(p.get("address"), p.get("PruneDelay")) for p in root.findall(".//c:Peers/c:Peer", ns)] == [("127.0.0.1", "inf")]
    assert root.find(".//c:Discovery/c:SPDPInterval", ns).text == "1s"
    shipped = ET.parse(LOOPBACK_CONFIG).getroot()
    assert shipped.find(".//c:Discovery/c:MaxAutoParticipantIndex", ns).text == "32"  # Fast DDS's localhost range
    assert all(not a.startswith("127.") for a in host_addresses())
    profile = ET.parse(FASTDDS_LOOPBACK_PROFILE).getroot()
    fast = {"f": "http://www.eprosima.com"}
    assert [a.text for a in profile.findall(".//f:interfaceWhiteList/f:address", fast)] == ["127.0.0.1"]
    assert [a.text for a in profile.findall(".//f:initialPeersList//f:address", fast)] == ["127.0.0.1"]


@pytest.mark.slow
@pytest.mark.realtime
def test_the_node_finds_and_commands_a_free_running_rclpy_robot_whoever_starts_first(tmp_path):
    """baornn-ros against a free-running rclpy robot on Fast DDS (its joints in its own order), with an
    rclpy reader of /diagnostics and /baornn/tip in it:

    1. the robot, held to loopback by a whitelist-only profile, starts 40 s after the node (past the 30 s
       in which Cyclone's defaults probe a peer): the node finds it, approaches and tracks;
    2. the robot restarted mid-path, now with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and no profile (its
       locators this machine's network addresses): the node waits, approaches again and finishes;
    3. a second node started while that robot runs finds it too (a node restarted, the robot first)."""
    domain = _domain()
    profile = tmp_path / "whitelist_only.xml"
    profile.write_text(WHITELIST_ONLY)
    node_log = tmp_path / "node.log"
    common = [f"ros.domain_id={domain}", "dt=0.02", "kinematics.compile_tick=false", "plant=kinematic", "plant.feedback=compensate"]
    common.append("logging.tensorboard=false")
    node = _node([*common, "steps=400", "ros.state_timeout=0.3", f"hydra.run.dir={tmp_path / 'node'}"], node_log)
    robots = []
    try:
        _wait_for(node_log, "waiting for joint states", 120, node)
        time.sleep(40.0)
        robots.append(_robot(tmp_path / "robot1.json", domain, tmp_path / "robot1.log", FASTRTPS_DEFAULT_PROFILES_FILE=str(profile)))
        _wait_for(node_log, "approach:", 60, node)
        time.sleep(3.0)
        _stop(robots[0])
        _wait_for(node_log, "no command is sent until states arrive again", 10, node)
        robots.append(_robot(tmp_path / "robot2.json", domain, tmp_path / "robot2.log", ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST"))
        _wait_for(node_log, "joint states are back", 60, node)
        assert node.wait(timeout=120) == 0, node_log.read_text()[-3000:]
        second_log = tmp_path / "node2.log"
        second = _node([*common, "steps=150", f"hydra.run.dir={tmp_path / 'node2'}"], second_log)
        assert second.wait(timeout=120) == 0, second_log.read_text()[-3000:]
    finally:
        for process in (node, *robots):
            _stop(process)
    first, restarted = (json.loads((tmp_path / f"robot{i}.json").read_text()) for i in (1, 2))
    metrics = json.loads((tmp_path / "node" / "metrics.json").read_text())
    again = json.loads((tmp_path / "node2" / "metrics.json").read_text())
    assert metrics["steps_done"] == 400 and len(metrics["state_gaps"]) == 1 and again["steps_done"] == 150
    assert metrics["states_rejected"] == 0 and metrics["incision_violation_steps"] == 0 and again["incision_violation_steps"] == 0
    # every command reached each robot in its own order, and the node's reports reached its rclpy readers
    # (a tip per path step, best effort: the first robot is stopped 3 s into the path, and its
    # one-threaded loop, taking one message a spin, kept 17 of them in a run with the machine loaded)
    for robot, tips in ((first, 10), (restarted, 20)):
        assert robot["commands"] > 50 and robot["bad_commands"] == 0 and robot["tips"] > tips and robot["diagnostics"] >= 2, robot
    assert int(restarted["last_diagnostic"]["step"]) > 0 and float(restarted["last_diagnostic"]["d_perp_mm"]) < 1.0
    # the robot's joints, reversed on the bus, were mapped back by name: the commands start at its home pose
    sent = np.load(tmp_path / "node" / "rollout.npz")["ros_sent_command"]
    assert np.abs(sent[0] - HOME).max() < 0.05


@pytest.mark.slow  # not realtime: it asks for a state and a command to pass, at any pace
def test_the_sim_is_read_and_commanded_by_an_rclpy_node_on_fast_dds(tmp_path):
    """baornn-ros-sim (Cyclone, loopback) and an rclpy controller on Fast DDS under the shipped Fast DDS
    profile (UDP on loopback, unicast discovery): the controller reads the sim's joint states and its
    commands move the sim's arm."""
    domain = _domain()
    env = {k: v for k, v in os.environ.items() if k != "CYCLONEDDS_URI"}
    code = "import sys; from baornn_torch.ros.sim import main; sys.argv = ['sim', *sys.argv[1:]]; main()"
    sim_args = [f"ros.domain_id={domain}", "dt=0.02", "plant=kinematic", "sim.duration_s=60", f"hydra.run.dir={tmp_path / 'sim'}"]
    sim = subprocess.Popen(
        [sys.executable, "-c", code, *sim_args], stdout=(tmp_path / "sim.log").open("w"), stderr=subprocess.STDOUT, env=env
    )
    controller = f"""
import json, sys, time, rclpy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
rclpy.init(); node = rclpy.create_node("test_controller")
seen = []
node.create_subscription(JointState, "/joint_states", lambda m: seen.append(dict(zip(m.name, m.position))), 10)
pub = node.create_publisher(Float64MultiArray, "/forward_position_controller/commands", 10)
target = {HOME!r}; target[0] = 0.05
until = time.monotonic() + 90
while time.monotonic() < until and (not seen or abs(seen[-1]["iiwa_joint_1"] - 0.05) > 1e-9):
    rclpy.spin_once(node, timeout_sec=0.02)
    if seen:
        pub.publish(Float64MultiArray(data=target))
json.dump({{"states": len(seen), "last": seen[-1] if seen else None}}, open(sys.argv[1], "w"))
"""
    environment = {k: v for k, v in os.environ.items() if k != "FASTRTPS_DEFAULT_PROFILES_FILE"}
    environment.update(ROS_DOMAIN_ID=str(domain), FASTRTPS_DEFAULT_PROFILES_FILE=str(FASTDDS_LOOPBACK_PROFILE))
    try:
        done = subprocess.run(
            [sys.executable, "-c", controller, str(tmp_path / "c.json")], env=environment, timeout=150, capture_output=True, text=True
        )
        assert done.returncode == 0, done.stderr[-2000:]
    finally:
        _stop(sim)
    result = json.loads((tmp_path / "c.json").read_text())
    figures = json.loads((tmp_path / "sim" / "sim.json").read_text())
    assert result["states"] > 0 and abs(result["last"]["iiwa_joint_1"] - 0.05) < 1e-9, result
    assert figures["commands"] > 0 and figures["commands_rejected"] == 0

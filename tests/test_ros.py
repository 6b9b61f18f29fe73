"""The ROS 2 node over Cyclone DDS: the message types against ROS 2's ``.msg`` files and the CDR wire
format, joint states mapped by name and bad ones dropped, the loopback-only DDS configuration, and
``baornn-ros`` against ``baornn-ros-sim`` in two processes (the circle tracked as in process; a killed
and restarted sim)."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import struct
import subprocess
import sys
import time
import typing
import xml.etree.ElementTree as ET

import numpy as np
import pytest

cyclonedds = pytest.importorskip("cyclonedds")

from baornn_torch.ros import messages as msgs  # noqa: E402
from baornn_torch.ros.bus import LOOPBACK_CONFIG, dds_config, host_addresses  # noqa: E402
from baornn_torch.ros.link import JointStateFilter  # noqa: E402

from .conftest import dds_domain, make_config  # noqa: E402

#: the fields of each ROS 2 message, in order, as its .msg file gives them (ros2/common_interfaces,
#: ros2/rcl_interfaces): name, ROS type
MSG_FILES = {
    "builtin_interfaces/msg/Time": [("sec", "int32"), ("nanosec", "uint32")],
    "std_msgs/msg/Header": [("stamp", "builtin_interfaces/Time"), ("frame_id", "string")],
    "sensor_msgs/msg/JointState": [
        ("header", "std_msgs/Header"),
        ("name", "string[]"),
        ("position", "float64[]"),
        ("velocity", "float64[]"),
        ("effort", "float64[]"),
    ],
    "std_msgs/msg/MultiArrayDimension": [("label", "string"), ("size", "uint32"), ("stride", "uint32")],
    "std_msgs/msg/MultiArrayLayout": [("dim", "MultiArrayDimension[]"), ("data_offset", "uint32")],
    "std_msgs/msg/Float64MultiArray": [("layout", "MultiArrayLayout"), ("data", "float64[]")],
    "geometry_msgs/msg/Point": [("x", "float64"), ("y", "float64"), ("z", "float64")],
    "geometry_msgs/msg/PointStamped": [("header", "std_msgs/Header"), ("point", "Point")],
    "diagnostic_msgs/msg/KeyValue": [("key", "string"), ("value", "string")],
    "diagnostic_msgs/msg/DiagnosticStatus": [
        ("level", "byte"),
        ("name", "string"),
        ("message", "string"),
        ("hardware_id", "string"),
        ("values", "KeyValue[]"),
    ],
    "diagnostic_msgs/msg/DiagnosticArray": [("header", "std_msgs/Header"), ("status", "DiagnosticStatus[]")],
}
PRIMITIVES = {"int32": "int32", "uint32": "uint32", "float64": "float64", "byte": "byte"}


def _kind(hint) -> str:
    """A field's Python type hint in the .msg file's words."""
    if hint is str:
        return "string"
    origin = typing.get_origin(hint)
    if origin is typing.Annotated:
        base, *meta = typing.get_args(hint)
        text = str(meta[0])
        for primitive in PRIMITIVES:
            if text == primitive:
                return primitive
        inner = getattr(meta[0], "subtype", None)
        if inner is not None:
            return _kind(inner) + "[]"
        return text
    return hint.ROS_NAME.split("/")[-1] if hasattr(hint, "ROS_NAME") else str(hint)


@pytest.mark.parametrize("ros_name", sorted(MSG_FILES))
def test_each_message_has_its_msg_files_fields_in_order_and_ros_2s_dds_name(ros_name):
    cls = msgs.MESSAGES[ros_name]
    package, _, name = ros_name.split("/")
    assert cls.__idl_typename__ == f"{package}::msg::dds_::{name}_"
    hints = typing.get_type_hints(cls, include_extras=True)
    fields = [(f.name, _kind(hints[f.name])) for f in dataclasses.fields(cls)]
    expected = [(field, kind.split("/")[-1]) for field, kind in MSG_FILES[ros_name]]
    assert fields == expected


def test_the_wire_format_is_ros_2s_cdr():
    """Little-endian CDR as ROS 2 writes it: a 4-byte encapsulation header, then the fields aligned to their size."""
    point = msgs.Point(x=1.0, y=-2.0, z=0.5).serialize()
    assert point[:4] == b"\x00\x01\x00\x00" and point[4:] == struct.pack("<3d", 1.0, -2.0, 0.5)
    state = msgs.JointState(
        header=msgs.Header(stamp=msgs.Time(sec=7, nanosec=9), frame_id="w"), name=["a"], position=[2.5], velocity=[], effort=[]
    )
    body = state.serialize()[4:]
    # bytes 0-7 sec, nanosec | 8 frame_id's length 2, "w\0", 2 pad to 16 | 16 one name, its length 2, "a\0", 2 pad |
    # 28 one position, then 32 the float64 (8-aligned from the body's start: no pad) | 40, 44 no velocities, no efforts
    expected = struct.pack("<iI", 7, 9) + struct.pack("<I", 2) + b"w\x00" + b"\x00\x00"
    expected += struct.pack("<I", 1) + struct.pack("<I", 2) + b"a\x00" + b"\x00\x00" + struct.pack("<I", 1)
    expected += struct.pack("<d", 2.5) + struct.pack("<I", 0) + struct.pack("<I", 0)
    assert body == expected
    assert msgs.JointState.deserialize(state.serialize()) == state


def test_ros_names_map_onto_dds_names():
    assert msgs.dds_topic_name("/joint_states") == "rt/joint_states"
    assert msgs.dds_topic_name("/lbr/forward_position_controller/commands") == "rt/lbr/forward_position_controller/commands"
    assert msgs.dds_type_name("std_msgs/msg/Float64MultiArray") == "std_msgs::msg::dds_::Float64MultiArray_"
    assert msgs.Time.of_seconds(12.25) == msgs.Time(sec=12, nanosec=250_000_000)


NAMES = [f"j{i}" for i in range(1, 8)]


def _state(names, positions, stamp=1.0, effort=()):
    sec = int(stamp)
    return msgs.JointState(
        header=msgs.Header(stamp=msgs.Time(sec=sec, nanosec=int(round((stamp - sec) * 1e9)))),
        name=list(names),
        position=list(positions),
        velocity=[],
        effort=list(effort),
    )


class _Clock:
    """The link's clock, advanced only by its waits: a test of timing that no machine's load can change."""

    def __init__(self) -> None:
        self.now = 100.0

    def monotonic(self) -> float:
        return self.now

    def time_ns(self) -> int:
        return int(self.now * 1e9)


class _Bus:
    """A bus whose one reader delivers each queued state at its own time on the clock, and whose waits
    advance the clock to the next delivery or to their end."""

    def __init__(self, clock: _Clock) -> None:
        self.clock, self.queue, self.written = clock, [], []

    def reader(self, *args):
        return self

    def writer(self, *args):
        return self

    def waitset(self, *args):
        return self

    def take(self, n: int) -> list:
        due = [m for t, m in self.queue if t <= self.clock.now][:n]
        self.queue = [(t, m) for t, m in self.queue if t > self.clock.now]
        return due

    def write(self, message, timestamp=None) -> None:
        self.written.append(self.clock.now)

    def wait(self, ns: int) -> None:
        self.clock.now = min([self.clock.now + ns * 1e-9, *[t for t, _ in self.queue if t > self.clock.now]])


def test_a_tick_slower_than_the_state_timeout_is_not_a_lost_stream(monkeypatch):
    """An arm in lockstep answers each command with its next state: a tick of 0.15 s (a loaded machine)
    with ros.state_timeout = 0.1 s waits for that answer; no answer within the timeout after the command is
    a lost stream, and no command is built meanwhile."""
    import torch

    from baornn_torch.ros import link

    clock = _Clock()
    monkeypatch.setattr(link, "time", clock)
    bus = _Bus(clock)
    arm = link.RemoteArm(bus, NAMES, 0.05, torch.zeros(1, dtype=torch.float64), state_timeout=0.1)
    bus.queue.append((clock.now, _state(NAMES, [0.1] * 7)))
    arm.wait_first(1.0)
    clock.now += 0.15  # the tick computed for longer than the timeout
    arm.command(torch.zeros(1, 7, dtype=torch.float64))
    bus.queue.append((clock.now + 0.03, _state(NAMES, [0.2] * 7)))  # the arm's answer, 30 ms after the command
    theta = arm.next_tick()
    assert torch.equal(theta, torch.full((1, 7), 0.2, dtype=torch.float64))
    clock.now += 0.01
    arm.command(theta)
    sent = clock.now
    with pytest.raises(link.StateLost, match=r"state_timeout \(100 ms\)"):  # no answer this time
        arm.next_tick()
    assert sent + 0.1 < clock.now <= sent + 0.1 + 1e-3 and bus.written == pytest.approx([sent - 0.04, sent], abs=1e-9)


def test_commanding_every_second_period_a_tick_starts_on_the_state_that_ends_the_hold(monkeypatch):
    """With ``ros.command_every=2`` the arm holds each command for two of its periods, and the next tick
    starts on the state that closes the second: not on the first, when the node comes to read it late (it
    arrives three quarters of a period past the last tick's) or when the arm's period ran long; the hold's
    end measured mid-hold was 1.5 mm off the port's line."""
    import torch

    from baornn_torch.ros import link

    clock = _Clock()
    monkeypatch.setattr(link, "time", clock)
    bus = _Bus(clock)
    arm = link.RemoteArm(bus, NAMES, 0.05, torch.zeros(1, dtype=torch.float64), state_timeout=0.5, every=2)
    start = clock.now
    bus.queue.append((start, _state(NAMES, [0.0] * 7)))
    arm.wait_first(1.0)
    bus.queue += [(start + 0.05, _state(NAMES, [0.1] * 7)), (start + 0.10, _state(NAMES, [0.2] * 7))]
    clock.now = start + 0.09  # the tick took 90 ms: the first state waits, unread, for 40 ms
    arm.command(torch.zeros(1, 7, dtype=torch.float64))
    theta = arm.next_tick()
    assert theta[0, 0].item() == 0.2 and clock.now == pytest.approx(start + 0.10)
    held = clock.now
    arm.command(theta)
    bus.queue += [(held + 0.09, _state(NAMES, [0.3] * 7)), (held + 0.14, _state(NAMES, [0.4] * 7))]  # a 90 ms period
    theta = arm.next_tick()
    assert theta[0, 0].item() == 0.4 and clock.now == pytest.approx(held + 0.14)
    assert len(bus.written) == 2  # and nothing sent while waiting


def test_after_the_approach_settles_the_first_command_is_due_a_period_after_a_state_that_comes_then(monkeypatch):
    """The approach settles its goal from the first state, 0.74 s at the node's defaults: anchored at that
    state, the first command was counted missed at every start and the next one came late behind it. The
    link now passes over the states queued meanwhile and anchors the schedule at the next to arrive; no
    state within ros.state_timeout is a lost stream (a robot that stopped while the node settled)."""
    import torch

    from baornn_torch.ros import link

    clock = _Clock()
    monkeypatch.setattr(link, "time", clock)
    bus = _Bus(clock)
    arm = link.RemoteArm(bus, NAMES, 0.01, torch.zeros(1, dtype=torch.float64), state_timeout=0.1)
    start = clock.now
    bus.queue += [(start + 0.01 * i, _state(NAMES, [0.01 * i] * 7)) for i in range(80)]
    arm.wait_first(1.0)
    clock.now = start + 0.745  # settling: 74 of the arm's states queue meanwhile
    theta = arm.resync()
    assert theta[0, 0].item() == pytest.approx(0.75) and clock.now == pytest.approx(start + 0.75)
    clock.now += 0.002  # the first command, 2 ms into its period
    arm.command(theta)
    assert arm.missed == 0 and arm.ticks[-1][5] == pytest.approx(start + 0.76)  # its deadline: the next state
    clock.now = start + 1.0  # and once the robot has stopped sending
    with pytest.raises(link.StateLost, match=r"no joint state on /joint_states within 0.1 s"):
        arm.resync()


def test_joint_states_are_mapped_by_name_and_bad_ones_are_named():
    flt = JointStateFilter(NAMES)
    order = [3, 0, 6, 1, 5, 2, 4]  # the bus lists the joints in another order
    positions, efforts, reason = flt.positions(
        _state([NAMES[i] for i in order], [0.1 * (i + 1) for i in order], effort=[10.0 * (i + 1) for i in order])
    )
    assert reason is None
    np.testing.assert_allclose(positions, [0.1 * (i + 1) for i in range(7)], rtol=0, atol=0)
    np.testing.assert_allclose(efforts, [10.0 * (i + 1) for i in range(7)], rtol=0, atol=0)
    cases = {
        "missing joint(s) ['j7']": _state(NAMES[:6], [0.0] * 6, 2.0),
        "unknown joint(s) ['finger']": _state([*NAMES, "finger"], [0.0] * 8, 2.0),
        "7 names but 6 positions": _state(NAMES, [0.0] * 6, 2.0),
        "non-finite position of ['j3']": _state(NAMES, [0, 0, float("nan"), 0, 0, 0, 0], 2.0),
        "a joint named twice": _state([*NAMES[:6], "j1"], [0.0] * 7, 2.0),
        "older than the last one": _state(NAMES, [0.0] * 7, 0.5),
    }
    for expected, message in cases.items():
        positions, _, reason = flt.positions(message)
        assert positions is None and expected in reason, (expected, reason)
    assert JointStateFilter(NAMES, extra_joints="ignore").positions(_state([*NAMES, "finger"], [*range(7), 9.0]))[2] is None


def test_the_shipped_dds_configuration_keeps_every_packet_on_loopback(monkeypatch):
    root = ET.parse(LOOPBACK_CONFIG).getroot()
    ns = {"c": "https://cdds.io/config"}
    interfaces = root.findall(".//c:Interfaces/c:NetworkInterface", ns)
    assert [i.get("address") for i in interfaces] == ["127.0.0.1"]
    assert root.find(".//c:General/c:AllowMulticast", ns).text == "false"
    assert [p.get("address") for p in root.findall(".//c:Discovery/c:Peers/c:Peer", ns)] == ["127.0.0.1"]
    monkeypatch.delenv("CYCLONEDDS_URI", raising=False)
    text = dds_config()  # the shipped file, with this machine's own addresses for unicast: set for Cyclone to read
    assert os.environ["CYCLONEDDS_URI"] == text
    used = ET.fromstring(text)
    assert [i.get("address") for i in used.findall(".//c:Interfaces/c:NetworkInterface", ns)] == ["127.0.0.1", *host_addresses()]
    assert all(i.get("multicast") == "false" for i in used.findall(".//c:Interfaces/c:NetworkInterface", ns)[1:])
    assert used.find(".//c:General/c:AllowMulticast", ns).text == "false"
    monkeypatch.setenv("CYCLONEDDS_URI", "file:///lab/network.xml")
    assert dds_config() == "file:///lab/network.xml"  # a lab's own file is left alone


def test_the_arm_periods_say_which_command_the_arm_had_in_each_period():
    """States every 10 ms (stamps in ns); commands published in between, one late: the period it was meant
    for ran on the command before, the late one was taken up in the next period (ahead of that period's
    own, which the arm only held), and a period with none ran on the newest."""
    from baornn_torch.ros.link import ArmPeriods

    ms = 1_000_000
    arm = ArmPeriods()
    arm.state(0)  # the first state: the arm on its own start pose
    assert arm.take() == [None]
    c1, c2, c3, c4 = (np.full(2, v) for v in (1.0, 2.0, 3.0, 4.0))
    arm.published(4 * ms, c1)  # on time for the period 0-10 ms
    arm.state(10 * ms)
    arm.published(21 * ms, c2)  # computed from the 10 ms state, published after the 20 ms one: late
    arm.state(20 * ms)
    arm.published(24 * ms, c3)  # on time, but behind c2 in the same period
    arm.state(30 * ms)
    arm.state(40 * ms)  # no command in 30-40 ms: the newest one taken, c3, held
    arm.published(45 * ms, c4)
    arm.state(50 * ms)
    periods = arm.take()
    expected = [c1, c1, c2, c3, c4]
    assert len(periods) == len(expected) and all(np.array_equal(p, e) for p, e in zip(periods, expected, strict=True))
    assert arm.held_periods == 2 and arm.take() == []
    assert arm.ran_on == [-1, 0, 0, 1, 2, 3]  # per state, the number of the command its period ran on (-1: the start pose)


def test_a_late_command_is_in_flight_until_the_state_after_it():
    """A command published after the newest state is the one the arm takes up in the open period; placed by
    the next state, it is no longer in flight."""
    from baornn_torch.ros.link import ArmPeriods

    ms = 1_000_000
    arm = ArmPeriods()
    arm.state(0)
    c1, c2, c3 = (np.full(2, v) for v in (1.0, 2.0, 3.0))
    arm.published(4 * ms, c1)
    arm.state(10 * ms)
    assert arm.in_flight() is None  # c1 was placed, in the period 0-10 ms
    arm.state(20 * ms)  # c2, computed from the 10 ms state, not out yet
    arm.published(22 * ms, c2)
    arm.published(27 * ms, c3)
    assert np.array_equal(arm.in_flight(), c2)  # the first one out after the 20 ms state: taken up in 20-30 ms
    arm.state(30 * ms)
    assert arm.in_flight() is None and arm.ran_on[-1] == 1 and np.array_equal(arm.held, c3)


def test_stop_on_signal_raises_on_sigint_even_where_it_was_ignored():
    """A program started in the background by a shell script inherits SIGINT ignored; the node and the sim
    take it back while they run, and give the old handler back after."""
    from baornn_torch.cli import SignalsHeld, StopOnSignal

    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with pytest.raises(KeyboardInterrupt), StopOnSignal(interrupt=True):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(1.0)  # the handler runs here
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
        with StopOnSignal(interrupt=True), SignalsHeld():  # while the results are written, a second Ctrl-C is ignored
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.1)
    finally:
        signal.signal(signal.SIGINT, previous)


def test_an_error_raised_in_unwinding_from_a_signal_is_the_stop():
    """torch's export, interrupted while it traces (the node building its tick), fails in its own cleanup with an
    AssertionError of its dispatch modes' stack: the node counts that as the stop, never as a crash, and
    without a signal an error stays the error it is."""
    from baornn_torch.cli import StopOnSignal
    from baornn_torch.errors import RunInterrupted

    with StopOnSignal(interrupt=True) as signals:
        try:
            try:
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(1.0)  # the handler raises here
            finally:
                raise AssertionError("Trying to pop empty mode stack")  # the library's cleanup, unwinding
        except Exception as exc:
            error = exc
    assert isinstance(error, AssertionError) and signals.received == "SIGINT"
    stop = signals.stop_in(error)
    assert isinstance(stop, KeyboardInterrupt) and stop is error.__context__
    with StopOnSignal(interrupt=True) as quiet:
        failure = ValueError("a real failure")
        assert quiet.stop_in(failure) is failure and quiet.received is None
    with pytest.raises(RunInterrupted), StopOnSignal() as term:
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(1.0)
    cleanup = OSError("a cleanup that failed with the interrupt out of its chain")
    named = term.stop_in(cleanup)
    assert isinstance(named, RunInterrupted) and "SIGTERM" in str(named) and named.__context__ is cleanup


@pytest.mark.slow
@pytest.mark.parametrize(
    "args, said, stage",
    [
        (["kinematics.compile_tick=false"], "waiting for joint states", "waiting for joint states"),
        (
            ["kinematics.compile_tick=true", "kinematics.compile_cache=CACHE"],
            "building the compiled tick",
            "building the controller's tick",
        ),
    ],
    ids=["waiting", "building"],
)
def test_sigint_at_any_moment_stops_the_node_and_writes_how_far_it_got(tmp_path, args, said, stage):
    """SIGINT while the node waits for its first joint state (no robot on the bus), or while it builds its
    compiled tick, to a node started with SIGINT ignored (as a script's background job is): it exits, and
    metrics.json says it did not start and where it stopped."""
    log = tmp_path / "node.log"
    env = {k: v for k, v in os.environ.items() if k != "CYCLONEDDS_URI"}
    code = "import sys; from baornn_torch.ros.node import main; sys.argv = ['node', *sys.argv[1:]]; main()"
    node = subprocess.Popen(
        [
            sys.executable,
            "-c",
            code,
            f"ros.domain_id={_domain()}",
            *(a.replace("CACHE", str(tmp_path / "cache")) for a in args),
            f"hydra.run.dir={tmp_path / 'node'}",
        ],
        stdout=log.open("w"),
        stderr=subprocess.STDOUT,
        env=env,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),
    )
    try:
        _wait_for(log, said, 120)
        time.sleep(1.0)
        node.send_signal(signal.SIGINT)
        assert node.wait(timeout=20) == 0, log.read_text()[-2000:]
    finally:
        if node.poll() is None:
            node.kill()
    metrics = json.loads((tmp_path / "node" / "metrics.json").read_text())
    assert metrics["started"] is False and metrics["stage"] == stage and metrics["steps_done"] == 0
    assert metrics["stopped"] == "KeyboardInterrupt" and f"stopped while {stage}" in log.read_text()


def test_building_ahead_of_time_without_a_compiled_tick_is_refused_in_one_line():
    from baornn_torch.bench.common import compose_config
    from baornn_torch.errors import ConfigError
    from baornn_torch.ros.node import check_ros

    check_ros(compose_config("ros_node", ["ros.build_only=true"]))  # the default compiles its tick
    with pytest.raises(
        ConfigError, match=r"^ros.build_only=true builds the compiled tick, and kinematics.compile_tick=false compiles none"
    ):
        check_ros(compose_config("ros_node", ["ros.build_only=true", "kinematics.compile_tick=false"]))


@pytest.mark.slow
def test_a_tick_built_ahead_of_time_is_loaded_at_the_next_start(tmp_path):
    """``ros.build_only``: the node builds its compiled tick (the paper's cell at a small budget, a small
    graph; that BAORNN+'s layers can be stored is test_model_robot's), compiled ahead of time and stored
    in ``kinematics.compile_cache``, reads and sends nothing, and says so; started again, it builds
    nothing: every graph of the tick comes from that folder."""
    cache, runs = tmp_path / "cache", []
    code = "import sys; from baornn_torch.ros.node import main; sys.argv = ['node', *sys.argv[1:]]; main()"
    small = [
        "controller=baornn",
        "controller.pairs=2",
        "controller.iterations_per_step=1",
        f"kinematics.compile_cache={cache}",
        "ros.build_only=true",
    ]
    for start in ("first", "second"):
        done = subprocess.run(
            [sys.executable, "-c", code, f"ros.domain_id={_domain()}", *small, f"hydra.run.dir={tmp_path / start}"],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert done.returncode == 0, done.stderr[-2000:]
        runs.append((json.loads((tmp_path / start / "metrics.json").read_text()), done.stderr))
    (first, said_first), (second, said_second) = runs
    assert first["build_only"] and first["steps_done"] == 0 and first["tick_build"]["cache"] == str(cache)
    graphs = first["tick_build"]["built"]
    assert graphs >= 2 and first["tick_build"]["unstored"] == 0 and first["tick_build"]["how"] == "built"  # two ticks and the FK check
    assert second["tick_build"]["loaded"] == graphs and second["tick_build"]["built"] == 0 and second["tick_build"]["how"] == "loaded"
    assert "stored in" in said_first and "loaded from the compile cache" in said_second and "nothing was read or sent" in said_second
    # compiled ahead of time (the default's packages), each checked against the eager tick where it was made
    packages = sorted(path.name for path in (cache / "packages").glob("*.pt2"))
    assert len(packages) == graphs and any(name.startswith("BAORNNCell-tick1-") for name in packages), packages
    assert "running eager" not in said_first + said_second and "built again" not in said_second


# -- two processes over loopback DDS ---------------------------------------------------------------------------

#: slow enough for the eager controller on a loaded CI machine (the bench runs it compiled at 10 and 2 ms);
#: the circle takes 10 s either way
COMMON = ["dt=0.05", "steps=200", "kinematics.compile_tick=false", "logging.tensorboard=true"]


def _domain() -> int:
    """A DDS domain of this test's own (parallel workers must not hear each other)."""
    return dds_domain()


def _spawn(program: str, args: list[str], log):
    env = dict(os.environ, CYCLONEDDS_URI="", PYTHONUNBUFFERED="1")
    env.pop("CYCLONEDDS_URI")  # the shipped loopback file
    code = f"import sys; from baornn_torch.ros.{program} import main; sys.argv = ['{program}', *sys.argv[1:]]; main()"
    return subprocess.Popen([sys.executable, "-c", code, *args], stdout=log, stderr=subprocess.STDOUT, env=env)


def _publish_bad_states(domain: int, running) -> None:
    """This process on the bus too: JointStates the node must drop (NaN, an unknown joint, a wrong length),
    written while ``running()`` (the whole run: a burst could be overwritten in the reader's keep-last
    history by the sim's states while a busy node is not taking them)."""
    os.environ.pop("CYCLONEDDS_URI", None)
    from baornn_torch.ros.bus import Bus

    bus = Bus(domain)
    writer = bus.writer("/joint_states", msgs.JointState)
    names = [f"iiwa_joint_{i}" for i in range(1, 8)]
    bad = [
        _state(names, [0.0, float("nan"), 0, 0, 0, 0, 0], stamp=time.time()),
        _state([*names, "gripper"], [0.0] * 8, stamp=time.time()),
        _state(names, [0.0] * 5, stamp=time.time()),
    ]
    until = time.monotonic() + 240
    while running() and time.monotonic() < until:
        for message in bad:
            writer.write(message)
        time.sleep(0.2)


@pytest.mark.slow  # not realtime: in lockstep no deadline is missed (it passed beside two busy processes)
def test_the_node_tracks_the_circle_over_dds_as_the_closed_loop_does_in_process(tmp_path):
    """baornn-ros against baornn-ros-sim (MuJoCo, in lockstep: a busy CI machine's late commands are waited
    for) in two processes: the run directory is written, the circle is followed as the same controller
    follows it in process on the same plant, through the incision, while malformed joint states on the
    same topic are dropped."""
    from baornn_torch.app import run

    domain = _domain()
    sim_log, node_log = (tmp_path / "sim.log").open("w"), (tmp_path / "node.log").open("w")
    # lockstep with a patience no loaded CI worker outlasts: a command later than sim.lockstep_timeout (0.5 s
    # by default) lets the sim hold the last one, and the arm then moves as it would not in process
    sim_args = [f"ros.domain_id={domain}", "dt=0.05", "sim.lockstep=true", "sim.lockstep_timeout=30", "sim.record=true"]
    sim_args.append(f"hydra.run.dir={tmp_path / 'sim'}")
    sim = _spawn("sim", sim_args, sim_log)
    # and a state timeout the sim's answer to a command never outlasts on a loaded machine (a gap would
    # approach the path again from the arm's pose)
    node_args = [f"ros.domain_id={domain}", *COMMON, "ros.state_timeout=1", f"hydra.run.dir={tmp_path / 'node'}"]
    node = _spawn("node", node_args, node_log)
    cfg = make_config(COMMON + ["logging.tensorboard=false", "feasibility.check=off"], "ros_node")
    try:
        # the same controller on the same plant in this process, while the two start (in lockstep, their pace is
        # the sim's waits: nothing this takes from the cores shows in their result)
        local = run(cfg, tmp_path / "in_process")
        _wait_for(tmp_path / "node.log", "joint states arrive", 180)  # the node reads the bus: now the bad ones
        _publish_bad_states(domain, lambda: node.poll() is None)
        assert node.wait(timeout=240) == 0, (tmp_path / "node.log").read_text()[-3000:]
    finally:
        for process in (sim, node):
            process.send_signal(signal.SIGINT)
        # the sim, waiting for a command the ended node will not send (up to sim.lockstep_timeout, 30 s here),
        # stops when told to: it took the 30 s while its wait blocked in DDS, where no signal handler runs
        try:
            sim.wait(timeout=5)
        except subprocess.TimeoutExpired:
            sim.kill()
            raise
    metrics = json.loads((tmp_path / "node" / "metrics.json").read_text())
    arrays = np.load(tmp_path / "node" / "rollout.npz")
    assert (tmp_path / "node" / "tb").is_dir() and (tmp_path / "node" / "config.yaml").is_file()
    assert metrics["steps_done"] == 200 and not metrics["partial"] and not metrics["state_gaps"], metrics["state_gaps"]
    assert metrics["states_rejected"] >= 3 and "dropped a JointState" in (tmp_path / "node.log").read_text()
    # what was received and sent, with stamps: one command per tick, each from a state received before it
    sent, source = arrays["ros_sent_ns"], arrays["ros_tick_state_source_ns"]
    assert len(sent) == metrics["ticks"] == arrays["ros_sent_command"].shape[0] and (sent > source).all()
    assert np.isfinite(arrays["ros_received_position"]).all()
    # once commands flow, a lockstep period waits for its command: none can be misplaced then (before, the
    # sim's periods do not wait, and the node's first command was once delivered after the close of the
    # period it was published in)
    wrong, compared = _misplaced(tmp_path, after_first_command=True)
    assert wrong == 0 and compared >= 200, (wrong, compared)
    assert metrics["incision_violation_steps"] == 0
    # the bus adds no error: the node's approach differs from the run's settling, by less than a micrometre
    assert metrics["tracking_max_mm"] <= 2 * local["tracking_max_mm"] + 1e-3, (metrics, local)
    assert metrics["rcm_max_mm"] <= 2 * local["rcm_max_mm"] + 1e-3


#: the deadlines the stall test's node misses when only the stall delays it: 1 or 2 for the stall (the tick it
#: stopped, and the one after), 2 to spare (the approach's first ticks missed 2 in every run, lockstep too,
#: until the approach's first command was scheduled from a state after its settling)
STALL_MISSES = 4


def _sim_record(tmp_path) -> tuple[dict, dict[int, int]]:
    """The sim's own record (``sim.record``) in ``tmp_path / "sim"``, and each of its states' stamps (its
    period's close) → that period's number."""
    sim = np.load(tmp_path / "sim" / "sim.npz")
    return sim, {int(stamp): i for i, stamp in enumerate(sim["published_ns"])}


def _misplaced(tmp_path, after_first_command: bool = False) -> tuple[int, int]:
    """→ (periods the node placed on another command than the sim ran them on, periods compared): the
    node's ``ros_received_ran_on`` against the sim's own record (``sim.record``), matched by the state's
    stamp, which is the sim's period close; ``after_first_command``: only the periods after the first one
    the sim ran on a command."""
    (sim, period_of), node = _sim_record(tmp_path), np.load(tmp_path / "node" / "rollout.npz")
    first = int(np.flatnonzero(~sim["held"])[0]) if after_first_command else -1
    sent, compared, wrong = node["ros_sent_command"], 0, 0
    for stamp, number in zip(node["ros_received_source_ns"], node["ros_received_ran_on"], strict=True):
        period = period_of.get(int(stamp))
        if period is None or number < 0 or period <= first:  # before the first command: the arm on its own pose
            continue
        compared += 1
        wrong += not np.array_equal(sent[number], sim["command"][period])
    return wrong, compared


def _interrupt(sim, node) -> None:
    """SIGINT to the sim and the node where they still run; the sim waited for."""
    for process in (sim, node):
        if process.poll() is None:
            process.send_signal(signal.SIGINT)
    sim.wait(timeout=30)


def _node_results(tmp_path) -> tuple[dict, dict]:
    """The node's metrics.json and rollout.npz in ``tmp_path / "node"``."""
    return json.loads((tmp_path / "node" / "metrics.json").read_text()), np.load(tmp_path / "node" / "rollout.npz")


def _wait_for(path, text: str, timeout: float) -> None:
    until = time.monotonic() + timeout
    while text not in path.read_text():
        assert time.monotonic() < until, f"{text!r} not in {path.name}: {path.read_text()[-2000:]}"
        time.sleep(0.2)


@pytest.mark.slow
@pytest.mark.realtime
def test_on_a_free_running_sim_a_stalled_node_keeps_the_tool_through_the_port(tmp_path):
    """baornn-ros against baornn-ros-sim free-running (MuJoCo: it never waits; a period without a command
    holds the last), and the node stopped (SIGSTOP) for 0.2 s, four periods, on the path: the arm held its
    command through them, the node's servo model ran them as held (never as though its commands had been
    taken up), and the tool stayed through the port; no command was further from the arm's measured pose
    than a period's θ̇_max·dt and the servo's lag. (Without the periods modelled as held, the tool rang off
    the port's line for ten steps after the stall, 0.1 to 0.7 mm.)"""
    from baornn_torch.kinematics import build_kinematics

    domain, dt = _domain(), 0.05
    node_log = tmp_path / "node.log"
    sim_args = [f"ros.domain_id={domain}", f"dt={dt}", "sim.record=true", f"hydra.run.dir={tmp_path / 'sim'}"]
    sim = _spawn("sim", sim_args, (tmp_path / "sim.log").open("w"))
    # the stall alone is the subject, so the node runs a budget that holds 50 ms on a loaded 2-core machine
    # (the docs' 2 ms budget, P = 8, K = 2: its eager tick 10 ms here, the default's 18 ms; with the default,
    # CI's node missed 40 of 296 deadlines at 30 ms p50 and the stall went untested)
    budget = ["controller.pairs=8", "controller.iterations_per_step=2"]
    node = _spawn(
        "node",
        [f"ros.domain_id={domain}", *COMMON, *budget, "ros.state_timeout=0.5", f"hydra.run.dir={tmp_path / 'node'}"],
        node_log.open("w"),
    )
    try:
        _wait_for(node_log, "approach:", 120)
        time.sleep(2.0 + 3.0)  # through the lead-in (1 s) and 3 s into the path
        node.send_signal(signal.SIGSTOP)
        stopped = time.monotonic()  # the node's tick starts are on the same system-wide clock
        time.sleep(0.2)
        node.send_signal(signal.SIGCONT)
        assert node.wait(timeout=240) == 0, node_log.read_text()[-3000:]
    finally:
        for process in (sim, node):
            if process.poll() is None:
                process.send_signal(signal.SIGCONT)
                process.send_signal(signal.SIGINT)
        sim.wait(timeout=30)
    metrics = json.loads((tmp_path / "node" / "metrics.json").read_text())
    arrays = np.load(tmp_path / "node" / "rollout.npz")
    # the stall alone is the subject: a node that misses deadlines beyond the stall's own is an overloaded
    # node, which this machine cannot rule out (an eager tick 31 to 37 ms p50 at 50 ms on a noisy 2-core
    # day; it then missed 6 to 92 deadlines a run, and 1 run in 6 ended in a safety stop, at 12.4 mm)
    if metrics["missed_deadlines"] > STALL_MISSES:
        pytest.skip(
            f"the node missed {metrics['missed_deadlines']} of {metrics['ticks']} deadlines (cycle {metrics['cycle_p50_ms']:.0f} ms p50, "
            f"{metrics['cycle_p99_ms']:.0f} ms p99 at {dt * 1e3:g} ms): this machine cannot hold the period, the stall is not tested alone"
        )
    assert metrics["steps_done"] == 200 and not metrics["state_gaps"]  # the stall is shorter than ros.state_timeout
    # the node's account of the arm's periods is the sim's own, but for a command published in the instant
    # before a period closed and delivered after it (none in 10 runs at 50 ms, 3 of 275 once at 100 ms;
    # before the sim stamped its states with the period's close, 2 to 18 of about 200 a run)
    wrong, compared = _misplaced(tmp_path)
    assert wrong <= compared // 50 and compared >= 200, (wrong, compared)
    # held through the stall, the arm runs on past its last command, which leads the servo's lag and is not
    # a pose through the port; the first commands after it lead the arm from rest, themselves 2 mm off the
    # port's line, and on a loaded machine more ticks are late around it: d⊥ peaks over the stall and its
    # recovery, the higher the longer the machine delays the node (0.32 to 2.0 mm here, 3.1 mm once in CI
    # with two workers, 3.7 mm with four busy processes beside the test). What the node promises is the
    # incision, and the port's line again once its ticks are on time
    assert metrics["incision_violation_steps"] == 0 and metrics["rcm_max_mm"] < 5.0, metrics
    # the stall's periods were run again on the command the arm held
    assert metrics["reconciled_periods"] >= 3 and metrics["periods_held"] >= 3
    # the first tick begun after the stall (not the first state stamped after it: the states the sim wrote while
    # the node was stopped come in as the transport delivers them, and the first tick after may run on one that
    # is not the newest; in CI two of four were there, the others came 20 ms later and were caught up mid-tick)
    state_ns, started = arrays["ros_tick_state_source_ns"], arrays["ros_tick_start_s"]
    after = np.flatnonzero(started > stopped)[0]
    assert started[after] - started[after - 1] >= 0.2  # the stall fell between two ticks of the path
    # on the port's line before the stall, and from 2.5 s after it to the path's end (the ticks before the
    # path's are the approach's), where the ticks are on time: a tick begun over a tenth of a period late, or
    # sent past its deadline, leaves its command and the next off the line for a step or two (in a CI run
    # whose node ran 18 ms ticks p50, two such ticks after the stall, 0.50 mm each), inside the incision (above)
    d_perp = arrays["d_perp"][:, 0] * 1e3
    first_path_tick = len(state_ns) - len(d_perp)
    stall = after - first_path_tick
    late = np.union1d(np.flatnonzero(np.diff(started) > 1.1 * dt) + 1, np.flatnonzero(arrays["ros_sent_s"] > arrays["ros_sent_deadline_s"]))
    on_time = np.ones(len(d_perp), dtype=bool)
    for tick in late[late > after] - first_path_tick:
        on_time[max(tick, 0) : tick + 3] = False
    recovered = np.arange(len(d_perp)) >= stall + 50
    assert 10 < stall < 150 and d_perp[: stall - 1].max() < 0.01, (stall, d_perp)
    assert (recovered & on_time).sum() >= 0.8 * recovered.sum() and d_perp[recovered & on_time].max() < 0.01, (stall, late, d_perp)
    kin = build_kinematics("urdf/iiwa14.urdf", tool_length=0.3)
    reach = kin.velocity_limit.numpy() * dt
    command, received = arrays["ros_sent_command"], arrays["ros_received_position"]
    measured = received[np.searchsorted(arrays["ros_received_source_ns"], state_ns)]
    assert (np.abs(command - measured) <= reach + 0.01).all()  # within a period's reach (and the servo's lag) of the arm


@pytest.mark.parametrize("every", ["0", "-2"])  # not a whole number: the schema's one line, as for any int key
def test_commanding_every_n_periods_takes_a_whole_number(every):
    from baornn_torch.bench.common import compose_config
    from baornn_torch.errors import ConfigError
    from baornn_torch.ros.node import check_ros, control_config

    cfg = compose_config("ros_node", ["ros.command_every=3", "dt=0.002", "steps=5000"])
    check_ros(cfg)
    control = control_config(cfg)  # the same path, sampled every third period of the arm's
    assert control.dt == pytest.approx(0.006) and control.steps == 1667 and cfg.dt == 0.002
    with pytest.raises(ConfigError, match=rf"^ros.command_every must be a whole number of the arm's periods >= 1, got {every}"):
        check_ros(compose_config("ros_node", [f"ros.command_every={every}"]))


@pytest.mark.slow
@pytest.mark.realtime
def test_a_node_commanding_every_second_period_keeps_the_tool_on_the_ports_line(tmp_path):
    """A node slower than its arm commands every n-th of the arm's periods (``ros.command_every``), and the
    free-running arm holds each command through the periods between: the node ticks on every second state,
    its account of which command the arm ran on is the sim's own, and with its servo model holding each
    command for two periods the tool is on the port's line at the end of each hold. (With the servo
    compensation learning as fast as for one period, the commands rang up to the velocity clamp within ten
    commands, d⊥ 154 mm; with the compensation off, a command taken up a period late left the next
    measurement mid-hold, 0.3 to 1.5 mm off the line.)"""
    from baornn_torch.kinematics import build_kinematics

    domain, dt = _domain(), 0.05
    node_log = tmp_path / "node.log"
    sim_args = [f"ros.domain_id={domain}", f"dt={dt}", "sim.record=true", f"hydra.run.dir={tmp_path / 'sim'}"]
    sim = _spawn("sim", sim_args, (tmp_path / "sim.log").open("w"))
    budget = ["controller.pairs=8", "controller.iterations_per_step=2"]  # the stall test's: its eager tick holds 50 ms here
    # the sim shares the two cores with the node: on a loaded machine its periods ran to 210 ms (the arm's
    # own stall; a lost stream is the killed-sim test's)
    args = [f"ros.domain_id={domain}", f"dt={dt}", "steps=200", "ros.command_every=2", "ros.state_timeout=0.5"]
    args += ["kinematics.compile_tick=false", *budget]
    node = _spawn("node", [*args, "logging.tensorboard=false", f"hydra.run.dir={tmp_path / 'node'}"], node_log.open("w"))
    try:
        assert node.wait(timeout=240) == 0, node_log.read_text()[-3000:]
    finally:
        _interrupt(sim, node)
    metrics, arrays = _node_results(tmp_path)
    assert "every 100 ms (2 of the arm's 50 ms periods" in node_log.read_text()
    assert metrics["steps_done"] == 100 and not metrics["partial"] and not metrics["state_gaps"]  # 10 s of path, a command per 100 ms
    state_ns = arrays["ros_tick_state_source_ns"]
    assert np.median(np.diff(state_ns)) * 1e-9 == pytest.approx(2 * dt, rel=0.05)  # a tick on every second state
    wrong, compared = _misplaced(tmp_path)
    assert compared >= 200 and metrics["periods_held"] >= 0.4 * compared  # the arm held each command through the period between
    assert metrics["incision_violation_steps"] == 0 and metrics["rcm_max_mm"] < 5.0, metrics
    # and at every state the arm sent, mid-hold too (1.2 mm here, the servos' transient at 1.9 mm a command)
    assert metrics["states_on_path"] >= 2 * 99 and metrics["incision_violation_states"] == 0, metrics
    # (the ticks' states are among them: their d⊥ computed one at a time, the others' in one batch)
    assert metrics["rcm_max_mm"] <= metrics["rcm_max_every_state_mm"] + 1e-9 and metrics["rcm_max_every_state_mm"] < 5.0, metrics
    approach = metrics["approach"][0]
    assert approach["tracking_error_mm"] < 0.1 and approach["d_perp_mm"] < 0.1, approach  # the path's start reached
    # on the port's line where each command was taken up in its own state's period (it then held through the
    # next, and the next tick's state ends its hold); a command that arrived a period late leaves that state
    # mid-hold, the joints' servos partway and unequally to it, and the two steps after it: the step placed on
    # what the arm had, and the compensation's level, which learned half the late step's error and halves it
    # again at each command (1.5 mm a step late, 0.07 mm two commands on, 0.01 mm three). Late by the sim's own
    # record (the period each command first ran in), not by the node's clock: sent 0.2 to 1.4 ms before its
    # period closed, a command still reached the sim after it.
    d_perp = arrays["d_perp"][:, 0] * 1e3
    first_path_tick = len(state_ns) - len(d_perp)
    sim, period_of = _sim_record(tmp_path)
    late = []
    for stamp, sent in zip(state_ns, arrays["ros_sent_command"], strict=True):
        period = period_of.get(int(stamp))
        ran = np.flatnonzero((sim["command"] == sent).all(axis=1))  # the periods the arm ran on the tick's command
        after = ran[ran > period] if period is not None else ran[:0]
        late.append(len(after) == 0 or after[0] != period + 1)  # not first run in the period after the tick's state
    on_time = np.ones(len(d_perp), dtype=bool)
    for tick in np.flatnonzero(late) - first_path_tick:
        on_time[max(tick, 0) : max(tick + 3, 0)] = False
    # each command within one of the arm's periods' θ̇_max·dt (and the servo's lag) of the arm's pose: the
    # servo takes a command's step within one of its own periods
    reach = build_kinematics("urdf/iiwa14.urdf", tool_length=0.3).velocity_limit.numpy() * dt
    command, received = arrays["ros_sent_command"], arrays["ros_received_position"]
    measured = received[np.searchsorted(arrays["ros_received_source_ns"], state_ns)]
    assert (np.abs(command - measured) <= reach + 0.01).all()
    if on_time.sum() < 0.7 * len(d_perp):  # a tick in ten late: a node whose tick outlasts the arm's period on a loaded machine
        pytest.skip(
            f"{len(d_perp) - on_time.sum()} of {len(d_perp)} path steps followed a command taken up a period late (cycle "
            f"{metrics['cycle_p50_ms']:.0f} ms p50 at {dt * 1e3:g} ms): the port's line at the holds' ends is not tested alone"
        )
    # the node's account of the arm's periods is the sim's own, but for a command sent in the instant before its
    # period closed and delivered after it: more of them the longer a loaded machine takes to deliver (9 to 15 of
    # about 200 beside two busy processes, where most ticks were late and the test skips)
    assert wrong <= compared // 50, (wrong, compared)
    over = np.flatnonzero(on_time & (d_perp >= 0.05))
    assert not len(over), (
        f"path steps {over.tolist()} at {d_perp[over]} mm; late ticks at steps {(np.flatnonzero(late) - first_path_tick).tolist()}"
    )


@pytest.mark.slow
@pytest.mark.realtime
def test_a_killed_sim_stops_the_commands_and_a_restarted_one_is_approached_without_a_jump(tmp_path):
    """The sim killed mid-path: the node sends nothing once its newest state is older than
    ros.state_timeout, and says so; the sim restarted at its home pose: the node approaches the path
    again from there within the command limits and finishes the path."""
    from baornn_torch.kinematics import build_kinematics

    domain, timeout, dt = _domain(), 0.3, 0.05
    sim_args = [f"ros.domain_id={domain}", f"dt={dt}", "sim.lockstep=true", f"hydra.run.dir={tmp_path / 'sim'}"]
    node_log_path = tmp_path / "node.log"
    sim = _spawn("sim", sim_args, (tmp_path / "sim1.log").open("w"))
    node = _spawn(
        "node",
        [f"ros.domain_id={domain}", *COMMON, "steps=300", f"ros.state_timeout={timeout}", f"hydra.run.dir={tmp_path / 'node'}"],
        node_log_path.open("w"),
    )
    try:
        _wait_for(node_log_path, "approach:", 120)
        time.sleep(4.0)
        sim.kill()  # no goodbye on the bus
        killed = time.time_ns()
        sim.wait(timeout=10)
        _wait_for(node_log_path, "no command is sent until states arrive again", 10)
        time.sleep(1.0)
        sim = _spawn("sim", sim_args, (tmp_path / "sim2.log").open("w"))
        _wait_for(node_log_path, "joint states are back", 60)
        assert node.wait(timeout=240) == 0, node_log_path.read_text()[-3000:]
    finally:
        _interrupt(sim, node)
    metrics, arrays = _node_results(tmp_path)
    assert metrics["steps_done"] == 300 and len(metrics["state_gaps"]) == 1
    assert metrics["state_gaps"][0]["approach"]["mode"] == "joint_space"  # the restarted sim's arm is at home, the tool out
    sent_ns, command = arrays["ros_sent_ns"], arrays["ros_sent_command"]
    received_ns = arrays["ros_received_source_ns"]
    last_state = received_ns[received_ns < killed].max()
    during = sent_ns[(sent_ns > last_state) & (sent_ns < received_ns[received_ns > killed].min())]
    # after the last state of the killed sim, commands go on at most until that state is ros.state_timeout old
    assert len(during) and (during - last_state).max() <= (timeout + dt) * 1e9
    # no command moves a joint further from the last one than θ̇_max·dt allows (the command limits), nor, the
    # first after the gap, from the pose the restarted arm reported
    kin = build_kinematics("urdf/iiwa14.urdf", tool_length=0.3)
    reach = kin.velocity_limit.numpy() * dt + 1e-9
    state = arrays["ros_tick_state_source_ns"]
    after = np.flatnonzero(state > killed)[0]
    steps = np.abs(np.diff(command, axis=0))
    steps[after - 1] = 0.0  # across the gap the arm was elsewhere: measured against its reported pose below
    assert (steps <= reach).all()
    first_pose = arrays["ros_received_position"][np.flatnonzero(received_ns > killed)[0]]
    assert (np.abs(command[after] - first_pose) <= reach + 0.01).all()  # within one period's reach (and the command margin)
    assert metrics["incision_violation_steps"] == 0


@pytest.mark.slow
@pytest.mark.realtime
def test_a_streamed_reference_is_followed_and_points_out_of_reach_are_dropped(tmp_path):
    """ros.reference=topic: the tip follows the newest point on /baornn/tip_reference (a slow circle
    streamed by this process); a point beyond the tool's reach from the port and a NaN one are dropped
    with a line each, and the node keeps running. Then the circle jumps 5 cm at once (a teleoperator's
    clutch): the point followed goes after it at ros.max_tip_speed, and the tool stays through the port."""
    os.environ.pop("CYCLONEDDS_URI", None)
    from baornn_torch.ros.bus import Bus

    domain, dt = _domain(), 0.05
    node_log = tmp_path / "node.log"
    sim = _spawn(
        "sim",
        [f"ros.domain_id={domain}", f"dt={dt}", "sim.lockstep=true", f"hydra.run.dir={tmp_path / 'sim'}"],
        (tmp_path / "sim.log").open("w"),
    )
    node = _spawn(
        "node",
        [f"ros.domain_id={domain}", *COMMON, "steps=180", "ros.reference=topic", f"hydra.run.dir={tmp_path / 'node'}"],
        node_log.open("w"),
    )
    port = np.array([0.55, 0.0, 0.35])
    center = port + np.array([0.0, 0.0, -0.10])  # the default circle's centre, 10 cm inside
    jump = np.array([0.0, 0.05, 0.0])
    bus = Bus(domain)
    writer = bus.writer("/baornn/tip_reference", msgs.PointStamped, "sensor_data")

    def point(p, stamp):
        return msgs.PointStamped(
            header=msgs.Header(stamp=msgs.Time.of_seconds(stamp), frame_id="world"),
            point=msgs.Point(x=float(p[0]), y=float(p[1]), z=float(p[2])),
        )

    started, approached = time.monotonic(), None
    bad = {1.0: port + np.array([0.0, 0.0, -0.5]), 2.5: [float("nan"), 0.0, 0.0]}  # 0.5 m in: beyond the 0.3 m tool
    try:
        while node.poll() is None and time.monotonic() - started < 240:
            t = time.monotonic() - started
            if approached is None and "approach:" in node_log.read_text():
                approached = t
            moving = 0.0 if approached is None else t - approached  # still until the node has arrived, as a tracker at rest
            shift = jump if moving > 3.5 else 0.0  # 3.5 s into the path the circle's centre jumps 5 cm
            target = center + shift + 0.01 * np.array([np.cos(0.3 * moving), np.sin(0.3 * moving), 0.0])  # 3 mm/s on a 1 cm circle
            writer.write(point(target, time.time()))
            for after in [a for a in bad if approached is not None and t > approached + a]:  # a second apart: a line each
                writer.write(point(bad.pop(after), time.time()))
            time.sleep(dt / 2)
        assert node.wait(timeout=30) == 0, node_log.read_text()[-3000:]
    finally:
        for process in (sim, node):
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
        sim.wait(timeout=30)
    metrics = json.loads((tmp_path / "node" / "metrics.json").read_text())
    log = node_log.read_text()
    assert not bad and metrics["steps_done"] == 180 and metrics["trajectory"] == "topic"
    assert metrics["reference_points_rejected"] >= 2 and "out of reach" in log and "non-finite point" in log
    reference = np.load(tmp_path / "node" / "rollout.npz")["reference"][:, 0]
    before = np.linalg.norm(reference - center, axis=-1) < 0.0101  # on the first circle: a streamed point, none of the bad ones
    after = np.linalg.norm(reference - center - jump, axis=-1) < 0.0101  # on the jumped one, caught up
    first_jumped = np.flatnonzero(~before)[0]
    assert before[:first_jumped].all() and after[-20:].all()
    # the point followed goes from one circle to the other at no more than max_tip_speed (0.05 m/s) · dt, along the jump
    moves = np.linalg.norm(np.diff(reference, axis=0), axis=-1)
    assert moves.max() <= 0.05 * dt + 1e-12 and metrics["reference_speed_limited_steps"] >= 15
    assert metrics["reference_largest_lag_mm"] > 40
    assert metrics["rcm_max_mm"] <= 1.0 and metrics["incision_violation_steps"] == 0
    tracking = np.load(tmp_path / "node" / "rollout.npz")["tracking_error"][:first_jumped, 0]
    assert tracking.max() < 1e-4  # on the circle, before the jump


@pytest.mark.slow
def test_the_benchmarks_ros_section_writes_its_rows_at_tiny_sizes(tmp_path):
    """``baornn-bench --tiny --sections ros``: a row for each transport, the bus's timing beside the run's
    figures, the in-process row without any."""
    out = tmp_path / "ros.json"
    proc = subprocess.run(
        [sys.executable, "-m", "baornn_torch.bench.cli", "--tiny", "--sections", "ros", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = json.loads(out.read_text())["ros"]
    assert [r["transport"] for r in rows] == ["dds, free-running sim", "dds, lockstep sim", "in-process"]
    assert all("error" not in r and r["steps_done"] == r["steps"] for r in rows)
    assert rows[0]["ticks"] > rows[0]["steps"] and rows[0]["cycle_p50_ms"] > 0 and rows[2]["ticks"] is None

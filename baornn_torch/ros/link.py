"""The arm on a ROS 2 bus as a :class:`~baornn_torch.plant.Plant`: joint states in, position commands out.

The closed loop (:class:`~baornn_torch.rollout.closed_loop.ClosedLoop`) drives it exactly as it drives the
MuJoCo plant: ``measure()``, ``command(θ)``, ``advance()``. Here ``advance()`` is the wait for the next
tick: it returns when a joint state newer than the last one used has arrived and the tick is due, so each
command is computed from a fresh state the moment it comes in (at most once per ``dt``, on the monotonic
clock). A command published more than ``dt`` after its tick started misses its deadline. A state older
than ``state_timeout`` raises :class:`StateLost`: no command is built from it.

Joint states are mapped by joint *name* (:class:`JointStateFilter`), never by order; each malformed
message is one log line and is dropped.
"""

from __future__ import annotations

import math
import time

import numpy as np
import torch

from ..errors import BAORNNError
from ..plant import Plant
from .bus import RateLimitedLog, wait_for_data
from .messages import Float64MultiArray, JointState, MultiArrayDimension, MultiArrayLayout


class StateLost(BAORNNError):
    """No joint state for longer than ``ros.state_timeout``: the node stops commanding until states return."""


class JointStateFilter:
    """A JointState's positions in the robot's joint order, or None (with the reason) where the message is
    unusable: a joint missing, an unknown name (unless ``extra_joints="ignore"``), a duplicate, lengths that
    do not match, a NaN or infinite position, or a stamp older than the last accepted one."""

    def __init__(self, joint_names: list[str], extra_joints: str = "reject") -> None:
        self.joint_names = list(joint_names)
        self.extra_joints = extra_joints
        self.last_stamp = -math.inf

    def positions(self, msg: JointState) -> tuple[np.ndarray | None, np.ndarray | None, str | None]:
        """→ (positions (m,), efforts (m,) or None, None) for a good message, (None, None, reason) otherwise."""
        names = list(msg.name)
        if len(msg.position) != len(names):
            return None, None, f"{len(names)} names but {len(msg.position)} positions"
        for field in ("velocity", "effort"):
            values = getattr(msg, field)
            if len(values) not in (0, len(names)):
                return None, None, f"{len(names)} names but {len(values)} {field} values (0 or {len(names)} allowed)"
        if len(set(names)) != len(names):
            return None, None, f"a joint named twice in {names}"
        index = {name: i for i, name in enumerate(names)}
        missing = [name for name in self.joint_names if name not in index]
        if missing:
            return None, None, f"missing joint(s) {missing} (expected {self.joint_names}; set ros.joint_names to the robot's)"
        unknown = [name for name in names if name not in set(self.joint_names)]
        if unknown and self.extra_joints != "ignore":
            return None, None, f"unknown joint(s) {unknown} (expected {self.joint_names}; ros.extra_joints=ignore skips them)"
        order = [index[name] for name in self.joint_names]
        positions = np.asarray(msg.position, dtype=np.float64)[order]
        if not np.isfinite(positions).all():
            bad = [self.joint_names[i] for i in np.flatnonzero(~np.isfinite(positions))]
            return None, None, f"non-finite position of {bad}"
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        if stamp < self.last_stamp:
            return None, None, f"stamp {stamp:.6f} s is older than the last one, {self.last_stamp:.6f} s"
        self.last_stamp = stamp
        efforts = np.asarray(msg.effort, dtype=np.float64)[order] if len(msg.effort) else None
        return positions, efforts, None


class ArmPeriods:
    """Which command the arm had in each of its periods, from the timing of its states and of the commands.

    A free-running arm does not wait: each joint state ends one of its periods, and a command counts in the
    period it arrives in. The arm follows the first command that arrived in a period (it takes it up at
    once, as ``baornn-ros-sim`` does) and holds its newest command through a period in which none arrived.
    So a command published after the state that closed its period was late: that period ran on the
    previous command, and the late one was taken up in the next. Stamps are DDS source timestamps (the
    sender's clock: the arm's for a state, this node's for a command, one clock on one machine; in a lab, a
    synchronised one), or arrival times where a state carries none.
    """

    def __init__(self) -> None:
        self.pending: list[tuple[int, np.ndarray, int]] = []  # (publication stamp [ns], command, its number) not yet placed
        self.held: np.ndarray | None = None  # the newest command the arm has taken up (None: its own start pose)
        self.held_number = -1  # its number among the commands sent (-1: the start pose)
        self.closed: list[np.ndarray | None] = []  # per period closed since the last take(): the command it ran on
        self.ran_on: list[int] = []  # per period closed, the number of the command it ran on (-1: the start pose)
        self.held_periods = 0  # periods in which no command arrived (the arm held), once commands flow
        self.sent = 0  # commands published so far

    def published(self, stamp_ns: int, command: np.ndarray) -> None:
        """A command left at ``stamp_ns``, meant for the period open now."""
        self.pending.append((stamp_ns, command, self.sent))
        self.sent += 1

    def state(self, stamp_ns: int) -> None:
        """A joint state stamped ``stamp_ns`` closed one of the arm's periods: the commands published before it
        arrived in that period (the first is the one followed, the newest the one held from then on)."""
        arrived = [entry for entry in self.pending if entry[0] < stamp_ns]
        self.pending = [entry for entry in self.pending if entry[0] >= stamp_ns]  # published after it: in the period it opens
        if arrived:
            followed, number = arrived[0][1], arrived[0][2]
            self.held, self.held_number = arrived[-1][1], arrived[-1][2]
        else:
            followed, number = self.held, self.held_number
            if self.held is not None:
                self.held_periods += 1
        self.closed.append(followed)
        self.ran_on.append(number)

    def in_flight(self) -> np.ndarray | None:
        """The command the arm takes up in the period open now: the first one published after the newest
        state closed its period (a late one, still on its way), or None (the next one sent is it)."""
        return self.pending[0][1] if self.pending else None

    def take(self) -> list[np.ndarray | None]:
        """The commands the arm ran on in each period closed since the last call, oldest first."""
        closed, self.closed = self.closed, []
        return closed


class RemoteArm(Plant):
    """The robot behind ``/joint_states`` and a forward position controller's command topic.

    Args:
        bus: the :class:`~baornn_torch.ros.bus.Bus`.
        joint_names: the robot's joints as the bus names them, in the robot model's order.
        dt: the arm's period [s].
        every: the arm's periods per command (``ros.command_every``): a tick starts on every ``every``-th state,
            and its command is due before the state after them.
        like: a tensor whose dtype and device the joints take.
        state_topic, command_topic: the ROS topics.
        state_timeout: [s] the oldest state a command may be built from.
        torque_limit: [N m] per joint, for the efforts' share of it (where the states carry efforts).
        state_qos: the QoS profile the state reader asks for (``default`` or ``sensor_data``).
        extra_joints: ``reject`` or ``ignore`` names the robot model does not have.
    """

    name = "ros"

    def __init__(
        self,
        bus,
        joint_names: list[str],
        dt: float,
        like: torch.Tensor,
        state_topic: str = "/joint_states",
        command_topic: str = "/forward_position_controller/commands",
        state_timeout: float = 0.1,
        torque_limit=None,
        state_qos: str = "default",
        extra_joints: str = "reject",
        program: str = "baornn-ros",
        every: int = 1,
    ) -> None:
        self.bus, self.dt, self.like, self.every = bus, float(dt), like, int(every)
        self.joint_names = list(joint_names)
        self.state_topic, self.command_topic = state_topic, command_topic
        self.state_timeout = float(state_timeout)
        m = len(self.joint_names)
        self.torque_limit = torque_limit if torque_limit is not None else [math.inf] * m
        self.filter = JointStateFilter(self.joint_names, extra_joints)
        self.reader = bus.reader(state_topic, JointState, state_qos)
        self.writer = bus.writer(command_topic, Float64MultiArray, "default")
        self.waitset = bus.waitset(self.reader)
        self.log = RateLimitedLog(program, time.monotonic)
        self.layout = MultiArrayLayout(dim=[MultiArrayDimension(label="joints", size=m, stride=m)], data_offset=0)
        self.period = 0
        self.newest: np.ndarray | None = None  # (m,) the newest good state
        self.newest_effort: np.ndarray | None = None
        self.arrival = -math.inf  # monotonic time the newest good state was taken
        self.source_ns = 0  # its DDS source timestamp (the sender's clock) [ns]
        self.fresh = False  # a good state has arrived since the last tick took one
        self.states_since_tick = 0  # good states since the last tick took one: the arm's periods closed since
        self.scheduled = -math.inf  # the monotonic time the coming tick is due
        self.tick_started = -math.inf
        self.used_arrival, self.used_source_ns = -math.inf, 0
        self.last_sent: np.ndarray | None = None
        self.sent_at = -math.inf  # monotonic time the last command went out
        self.rejected = 0
        self.received: list[tuple] = []  # (arrival monotonic, header stamp, source ns, positions)
        self.ticks: list[tuple] = []  # (tick start, state arrival, state source ns, publish monotonic, publish ns, deadline, command)
        self.missed = 0  # commands published after their period's deadline
        self.arm = ArmPeriods()  # what the arm ran on, period by period
        self.after_send: list = []  # called after each command is out (the node's reports: off the state-to-command path)

    # -- the bus ---------------------------------------------------------------------------------------------
    def poll(self) -> None:
        """Take every joint state waiting on the reader; keep the newest good one."""
        for msg in self.reader.take(64):
            if not isinstance(msg, JointState):  # an instance's state change (a writer gone), not data
                continue
            now = time.monotonic()
            positions, efforts, reason = self.filter.positions(msg)
            if positions is None:
                self.rejected += 1
                self.log("bad_state", f"dropped a JointState on {self.state_topic}: {reason}")
                continue
            source = int(getattr(getattr(msg, "sample_info", None), "source_timestamp", 0) or 0)
            self.newest, self.newest_effort, self.arrival, self.source_ns, self.fresh = positions, efforts, now, source, True
            self.states_since_tick += 1
            stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            self.received.append((now, stamp, source, positions))
            self.arm.state(source if source > 0 else int(now * 1e9))

    def _wait(self, until: float) -> None:
        remaining = until - time.monotonic()
        if remaining > 0:
            wait_for_data(self.waitset, remaining)

    def wait_first(self, timeout: float | None = None, stop=None) -> torch.Tensor:
        """Wait for a good joint state (forever with ``timeout`` None, or until ``stop()`` is true) → it as
        (1, m); the tick schedule is anchored at its arrival."""
        started = time.monotonic()
        self.fresh = False
        while True:
            self.poll()
            if self.fresh:
                break
            if stop is not None and stop():
                raise KeyboardInterrupt
            if timeout is not None and time.monotonic() - started > timeout:
                raise StateLost(
                    f"no joint state on {self.state_topic} within {timeout:g} s (is the robot's joint_state_broadcaster running?)"
                )
            self._wait(time.monotonic() + 0.05)
        self.scheduled = self.arrival
        return self._take_tick()

    def resync(self) -> torch.Tensor:
        """After work between ticks that outlasts a period (the approach's settling): the states queued
        meanwhile passed over, the schedule anchored at the next state to arrive → it (1, m). Raises
        :class:`StateLost` after ``state_timeout`` without one. (Anchored at the state before the work,
        the first command was counted missed at every start, and the next one late behind it.)"""
        self.poll()
        return self.wait_first(self.state_timeout)

    def _take_tick(self) -> torch.Tensor:
        self.tick_started = time.monotonic()
        self.used_arrival, self.used_source_ns, self.fresh = self.arrival, self.source_ns, False
        self.states_since_tick = 0
        return self.current()

    def current(self) -> torch.Tensor:
        """The newest good joint state as (1, m), in the robot's order."""
        return torch.as_tensor(self.newest, dtype=self.like.dtype, device=self.like.device).unsqueeze(0)

    def next_tick(self) -> torch.Tensor:
        """Wait for the next tick's state → that state (1, m). The arm's states are the clock: a fresh state
        that arrived at least three quarters of a period after the last one used (with ``every``, of the
        last of its periods) starts the tick at once (so states faster than ``dt`` give one tick per ``dt``),
        once ``every`` states have come since the last tick's (each closes one of the arm's periods), and the
        tick's period is counted from that state's arrival, not from when the node came to look.
        Raises :class:`StateLost` after ``state_timeout`` without one."""
        spacing = (self.every - 0.25) * self.dt
        earliest = self.used_arrival + spacing
        while True:
            self.poll()
            now = time.monotonic()
            # the arm's clock where the states carry it: after a stall, states queued in the reader all
            # "arrive" at once when the node looks, but their source stamps are a period apart
            spaced = self.arrival >= earliest or self.source_ns - self.used_source_ns >= spacing * 1e9 > 0
            # and with ``every``, each command held for that many of the arm's periods: that many states, as the
            # servo model holds it (by time alone, a node that read a state late, or an arm whose period ran
            # long, ticked one period after the last and measured the arm mid-hold, 1.5 mm off the port's line)
            if self.fresh and spaced and self.states_since_tick >= self.every:
                break
            # the wait counts from the newest state or the last command, whichever is later: an arm that waits
            # for commands (a simulator's lockstep) sends its next state only after this tick's command, and a
            # tick slower than the timeout is not a lost stream (a free-running arm's states queue meanwhile)
            waiting_since = max(self.arrival, self.sent_at)
            if now - waiting_since > self.state_timeout:
                raise StateLost(
                    f"the newest joint state on {self.state_topic} is {(now - self.arrival) * 1e3:.0f} ms old, and none came "
                    f"within ros.state_timeout ({self.state_timeout * 1e3:g} ms) of it and of the last command: no command is "
                    "sent until states arrive again"
                )
            # until the tick's earliest start, then until the timeout: a state's arrival wakes the wait set
            self._wait(min(earliest if now < earliest else math.inf, waiting_since + self.state_timeout + 1e-4))
        self.scheduled = self.arrival
        return self._take_tick()

    # -- the Plant interface -----------------------------------------------------------------------------
    @property
    def compensation_defaults(self) -> tuple[float, float]:
        """The servo compensation's (τ [s], drift window [s]) where the arm has no servo model: those of a
        stiff position servo, as the project's own."""
        return 0.015, 0.2

    def reset(self, theta: torch.Tensor) -> None:
        """A real arm cannot be put anywhere: the node approaches its start instead (see the node)."""

    def measure(self) -> torch.Tensor:
        """The newest good joint state (1, m), as taken at this tick."""
        return self.current()

    def command(self, theta: torch.Tensor) -> None:
        """Publish the command (1, m) in the robot's joint order, and time it."""
        values = theta[0].detach().cpu().double().numpy()
        message = Float64MultiArray(layout=self.layout, data=values.tolist())
        # stamped before the write, as its DDS source timestamp: a command the arm took up in a period is
        # then always stamped before that period's close (stamped after, a node descheduled between the write
        # and the stamp placed it in the next period)
        published_ns = time.time_ns()
        self.writer.write(message, timestamp=published_ns)
        published = self.sent_at = time.monotonic()
        self.arm.published(published_ns if self.used_source_ns > 0 else int(published * 1e9), values)
        deadline = self.scheduled + self.every * self.dt
        if published > deadline:
            self.missed += 1
        self.last_sent = values
        self.ticks.append((self.tick_started, self.used_arrival, self.used_source_ns, published, published_ns, deadline, values))
        for hook in self.after_send:
            hook()

    def advance(self) -> dict[str, torch.Tensor]:
        """The wait for the next tick's state → the arm's joints at the end of this period (that state), its
        efforts where the states carry them (else NaN), and the gap between the command and the arm."""
        theta = self.next_tick()
        self.period += 1
        m = theta.shape[-1]
        like = dict(dtype=theta.dtype, device=theta.device)
        effort = self.newest_effort
        torque = torch.full((1, m), math.nan, **like) if effort is None else torch.as_tensor(np.abs(effort), **like).unsqueeze(0)
        limit = torch.as_tensor(self.torque_limit, **like)
        sent = theta if self.last_sent is None else torch.as_tensor(self.last_sent, **like).unsqueeze(0)
        return {
            "theta": theta,
            "torque": torque,
            "torque_fraction": (torque / limit).amax(-1),
            "servo_lag": (sent - theta).abs(),
            **self._placed(like),
        }

    def _placed(self, like: dict) -> dict:
        """The arm's periods closed since the last call, each with the command it ran on, and the command in flight."""
        periods = [None if c is None else torch.as_tensor(c, **like).unsqueeze(0) for c in self.arm.take()]
        in_flight = self.arm.in_flight()
        return {"periods": periods, "in_flight": None if in_flight is None else torch.as_tensor(in_flight, **like).unsqueeze(0)}

    def catch_up(self) -> dict | None:
        """The states that came in while the tick was computed, taken (the next tick starts from the newest),
        and the periods they closed: a command computed for longer than a period is inverted for the period
        it will be taken up in, not the one its state began (on this 2-core machine at 50 ms, a node whose
        cycle reached the period ran one period off the arm and rang the tool off the port's line, to a
        safety stop at 11.7 mm)."""
        self.poll()
        if not self.arm.closed:
            return None
        return self._placed({"dtype": self.like.dtype, "device": self.like.device})

    def summary(self) -> dict:
        """metrics.json's figures of the bus: ticks, missed deadlines, states dropped, the cycle and the latency."""
        sources = np.array([r[2] for r in self.received], dtype=np.int64)
        figures = tick_figures(self.ticks, self.dt, sources, self.every)
        arm = {"periods_held": self.arm.held_periods}
        return figures | arm | {"states_received": len(self.received), "states_rejected": self.rejected}

    def records(self) -> dict[str, np.ndarray]:
        """What was received and sent, with their stamps, for rollout.npz."""
        m = len(self.joint_names)
        received = self.received
        ticks = self.ticks
        return {
            "ros_received_arrival_s": np.array([r[0] for r in received], dtype=np.float64),
            "ros_received_stamp_s": np.array([r[1] for r in received], dtype=np.float64),
            "ros_received_source_ns": np.array([r[2] for r in received], dtype=np.int64),
            "ros_received_position": np.array([r[3] for r in received], dtype=np.float64).reshape(-1, m),
            # per state, the command its period ran on as the node placed it (its row in ros_sent_command; -1: the start pose)
            "ros_received_ran_on": np.array(self.arm.ran_on, dtype=np.int64),
            "ros_tick_start_s": np.array([t[0] for t in ticks], dtype=np.float64),
            "ros_tick_state_arrival_s": np.array([t[1] for t in ticks], dtype=np.float64),
            "ros_tick_state_source_ns": np.array([t[2] for t in ticks], dtype=np.int64),
            "ros_sent_s": np.array([t[3] for t in ticks], dtype=np.float64),
            "ros_sent_ns": np.array([t[4] for t in ticks], dtype=np.int64),
            "ros_sent_deadline_s": np.array([t[5] for t in ticks], dtype=np.float64),
            "ros_sent_command": np.array([t[6] for t in ticks], dtype=np.float64).reshape(-1, m),
        }


def tick_figures(ticks: list[tuple], dt: float, sources: np.ndarray | None = None, every: int = 1) -> dict:
    """The bus loop's timing from its ticks: the cycle (the node's own work, from taking the state to
    publishing its command), the latency (from the state's DDS source timestamp, the sender's write, to the
    command's publication, on the same machine's clock), its excess over the cycle, and the missed deadlines.

    A deadline is the arm's next state (with ``every``, the state the next tick is due on): a command
    published after the state that closed the period it was computed for reached the arm a period late.
    With the states' source timestamps (``sources``, every state received) that is read off the arm's own
    clock; without them, a command published more than ``every · dt`` after its state arrived counts as
    missed."""
    if not ticks:
        return {"ticks": 0, "missed_deadlines": 0}
    start, arrival, source, published, published_ns, deadline = (np.array([t[i] for t in ticks]) for i in range(6))
    cycle = (published - start) * 1e3
    missed = published > deadline
    if sources is not None and len(sources) and (source > 0).all():
        ordered = np.sort(sources)
        following = np.searchsorted(ordered, source, side="right") + every - 1  # each tick's state: the arm's next due
        has_next = following < len(ordered)
        next_state = np.where(has_next, ordered[np.minimum(following, len(ordered) - 1)], np.iinfo(np.int64).max)
        missed = published_ns >= next_state
    figures = {
        "ticks": len(ticks),
        "missed_deadlines": int(missed.sum()),
        "missed_deadline_fraction": float(missed.mean()),
        "cycle_p50_ms": float(np.percentile(cycle, 50)),
        "cycle_p99_ms": float(np.percentile(cycle, 99)),
        "cycle_max_ms": float(cycle.max()),
    }
    if (source > 0).all():
        latency = (published_ns - source) * 1e-6
        excess = latency - cycle
        figures.update(
            latency_p50_ms=float(np.percentile(latency, 50)),
            latency_p99_ms=float(np.percentile(latency, 99)),
            latency_beyond_cycle_p50_ms=float(np.percentile(excess, 50)),
            latency_beyond_cycle_p99_ms=float(np.percentile(excess, 99)),
        )
    return figures

"""``baornn-ros``: the project's controller as a ROS 2 node, commanding a robot through its forward
position controller over Cyclone DDS.

``run_node(cfg)`` is a plain function of an OmegaConf config (conf/ros_node.yaml: the ``baornn`` groups and
``ros``); ``main`` is the thin Hydra entry point. The experiment is built as ``baornn`` builds it
(:func:`~baornn_torch.experiment.build_experiment`), with the arm on the bus
(:class:`~baornn_torch.ros.link.RemoteArm`) as the plant in its closed loop: the command limits, the
safety monitor and the divergence guard act on every command of the path as they do around the MuJoCo
plant. The node

1. waits for the first joint state, and approaches the path's start from wherever the arm is (through
   the port by a straight tip path where the tool is in it, else in joint space to the settled pose);
2. runs the path (or the streamed reference) at ``dt``, one command per fresh joint state;
3. on a state older than ``ros.state_timeout``, sends nothing, says so, waits for states, approaches the
   path again from the arm's pose and goes on from the step it stopped at;
4. on SIGINT or SIGTERM (or at the path's end) stops sending and writes its run directory.
"""

from __future__ import annotations

import gc
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from ..cli import StopOnSignal, hydra_entry
from ..errors import ConfigError, RunInterrupted, require
from ..experiment import build_experiment, preflight
from ..io import hydra_output_dir, write_json, write_npz
from ..layers import kappa_admissible
from ..logging import TensorBoardObserver, to_numpy
from ..metrics import compute_metrics, plant_metrics, zone_metrics
from ..objective import evaluate
from ..rollout import Observer, Recorder
from ..rollout.records import SettleReport
from ..rollout.settle import settle
from .bus import Bus, RateLimitedLog, check_topic
from .link import RemoteArm, StateLost
from .messages import DiagnosticArray, DiagnosticStatus, Header, KeyValue, Point, PointStamped, Time

PROGRAM = "baornn-ros"
REFERENCES = ("trajectory", "topic")
PORTS = ("scene", "topic")
EXTRA_JOINTS = ("reject", "ignore")


def say(line: str) -> None:
    """One line on stderr, prefixed with the program's name."""
    print(f"{PROGRAM}: {line}", file=sys.stderr, flush=True)


def joint_names(cfg: DictConfig, model_names: list[str]) -> list[str]:
    """``ros.joint_names`` (the bus's names, in the model's order), by default the model's own."""
    names = cfg.ros.joint_names
    if names is None:
        return list(model_names)
    names = [str(n) for n in names]
    require(
        len(names) == len(model_names) and len(set(names)) == len(names),
        ConfigError,
        f"ros.joint_names must name each of the robot's {len(model_names)} joints once, in its order {model_names}; got {names}",
    )
    return names


def check_ros(cfg: DictConfig) -> None:
    """Every ``ros.*`` value one this node can use; one line naming a bad one."""
    ros = cfg.ros
    require(ros.reference in REFERENCES, ConfigError, f"ros.reference must be one of {list(REFERENCES)}, got {ros.reference!r}")
    require(ros.port in PORTS, ConfigError, f"ros.port must be one of {list(PORTS)}, got {ros.port!r}")
    require(
        ros.extra_joints in EXTRA_JOINTS, ConfigError, f"ros.extra_joints must be one of {list(EXTRA_JOINTS)}, got {ros.extra_joints!r}"
    )
    for key in ("state_topic", "command_topic", "reference_topic", "port_topic", "tip_topic", "foot_topic", "status_topic"):
        check_topic(ros[key], f"ros.{key}")
    require(cfg.dt is not None and cfg.dt > 0, ConfigError, f"the node runs at dt: set dt (seconds per control step), got {cfg.dt!r}")
    for key in ("state_timeout", "approach_speed", "approach_joint_fraction"):
        value = ros[key]
        require(math.isfinite(value) and value > 0, ConfigError, f"ros.{key} must be > 0, got {value!r}")
    require(
        ros.approach_joint_fraction <= 1,
        ConfigError,
        f"ros.approach_joint_fraction must be <= 1 (of θ̇_max), got {ros.approach_joint_fraction}",
    )
    require(int(ros.status_every) >= 1, ConfigError, f"ros.status_every must be >= 1 tick, got {ros.status_every}")
    require(int(cfg.trials) == 1, ConfigError, f"a robot is one trial: trials must be 1, got {cfg.trials}")
    require(
        not cfg.checkpoint_every and not cfg.get("resume"),
        ConfigError,
        "a node on a real arm cannot resume a checkpoint: checkpoint_every=0, no resume",
    )


def point_stamped(point: torch.Tensor, frame_id: str) -> PointStamped:
    """``point`` (3,) as a PointStamped in ``frame_id``, stamped now."""
    x, y, z = (float(v) for v in point.reshape(3))
    return PointStamped(header=Header(stamp=Time.of_seconds(time.time()), frame_id=frame_id), point=Point(x=x, y=y, z=z))


class PointStream:
    """A point streamed on a PointStamped topic (the tip reference or the port), checked: a non-finite
    point, one in another frame, an older stamp, or one out of the tool's reach from the port is one log
    line and is dropped."""

    def __init__(self, bus, topic: str, what: str, frame_id: str, check, log) -> None:
        self.reader = bus.reader(topic, PointStamped, "sensor_data")
        self.topic, self.what, self.frame_id, self.check, self.log = topic, what, frame_id, check, log
        self.newest: np.ndarray | None = None
        self.last_stamp = -math.inf
        self.received = 0
        self.rejected = 0

    def poll(self) -> None:
        """Take every point waiting; keep the newest good one, drop (with a line) the others."""
        for msg in self.reader.take(64):
            if not isinstance(msg, PointStamped):
                continue
            point = np.array([msg.point.x, msg.point.y, msg.point.z], dtype=np.float64)
            stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            reason = None
            if not np.isfinite(point).all():
                reason = f"non-finite point {point.tolist()}"
            elif msg.header.frame_id not in ("", self.frame_id):
                reason = f"frame {msg.header.frame_id!r}, not ros.frame_id {self.frame_id!r}"
            elif stamp < self.last_stamp:
                reason = f"stamp {stamp:.6f} s is older than the last one, {self.last_stamp:.6f} s"
            else:
                reason = self.check(point)
            if reason is not None:
                self.rejected += 1
                self.log(self.topic, f"dropped a {self.what} on {self.topic}: {reason}")
                continue
            self.newest, self.last_stamp = point, stamp
            self.received += 1


class StreamedPath:
    """The recorder's x_r (and P_rcm) filled from the topics before each step reads them (the closed loop's
    ``stream`` hook): from step k on, every entry is the newest point, so the look-ahead reads it too."""

    def __init__(self, reference: PointStream | None, port: PointStream | None) -> None:
        self.reference, self.port = reference, port

    def fill(self, recorder: Recorder, k: int) -> None:
        """Write the newest streamed points into the recorder's buffers from step ``k`` on."""
        buffers = recorder.buffers
        for stream, name in ((self.reference, "reference"), (self.port, "rcm_point")):
            if stream is None:
                continue
            stream.poll()
            buffers[name][k:] = torch.as_tensor(stream.newest, dtype=buffers[name].dtype, device=buffers[name].device)

    def wait_first(self, stop) -> None:
        """Wait (saying so once) until each stream has given a good point."""
        for stream in (self.reference, self.port):
            if stream is None:
                continue
            said = False
            while stream.newest is None:
                stream.poll()
                if stop():
                    raise KeyboardInterrupt
                if not said:
                    say(f"waiting for the first {stream.what} on {stream.topic}")
                    said = True
                time.sleep(0.01)


class BusReport(Observer):
    """Each recorded step on the bus: the measured tip and the foot of the perpendicular from P_rcm to the
    tool (PointStamped, sensor data), and every ``every`` steps a DiagnosticArray with d⊥, the tracking
    error, the safety flags and the cycle time."""

    def __init__(self, bus, cfg: DictConfig, recorder: Recorder, link: RemoteArm, safety) -> None:
        ros = cfg.ros
        self.tip = bus.writer(ros.tip_topic, PointStamped, "sensor_data")
        self.foot = bus.writer(ros.foot_topic, PointStamped, "sensor_data")
        self.status = bus.writer(ros.status_topic, DiagnosticArray, "default")
        self.frame_id, self.every = ros.frame_id, int(ros.status_every)
        self.recorder, self.link, self.safety = recorder, link, safety

    def on_step(self, record) -> None:
        """Publish the step's tip and foot, and every ``every`` steps the status."""
        k = record.step
        flange = self.recorder.buffers["flange"][k, 0]
        tip = record.tip[0]
        kappa = float(record.kappa[0])
        self.tip.write(point_stamped(tip, self.frame_id))
        self.foot.write(point_stamped(flange + kappa * (tip - flange), self.frame_id))
        if k % self.every:
            return
        flags = 0 if record.flags is None else int(record.flags[0])
        level = DiagnosticStatus.OK if flags == 0 else DiagnosticStatus.WARN
        message = "tracking" if flags == 0 else self.safety.describe(record.flags[:1], flags)
        ticks = self.link.ticks
        cycle_ms = (ticks[-1][3] - ticks[-1][0]) * 1e3 if ticks else math.nan
        values = {
            "step": str(k),
            "d_perp_mm": f"{float(record.d_perp[0]) * 1e3:.6f}",
            "tracking_error_mm": f"{float(record.tracking_error[0]) * 1e3:.6f}",
            "safety_flags": str(flags),
            "cycle_ms": f"{cycle_ms:.4f}",
            "missed_deadlines": str(self.link.missed),
        }
        status = DiagnosticStatus(
            level=level,
            name="baornn_ros: controller",
            message=message,
            hardware_id="baornn",
            values=[KeyValue(key=key, value=value) for key, value in values.items()],
        )
        self.status.write(DiagnosticArray(header=Header(stamp=Time.of_seconds(time.time()), frame_id=self.frame_id), status=[status]))


class AfterSend(Observer):
    """Observers run once the next command is out (TensorBoard, the bus reports): their work never stands
    between a joint state and its command."""

    def __init__(self, link: RemoteArm, observers: list[Observer]) -> None:
        self.observers, self.pending = observers, []
        link.after_send.append(self.flush)

    def on_step(self, record) -> None:
        """Keep the step's record until the next command is out."""
        self.pending.append(record)

    def on_settled(self, report) -> None:
        """Pass the start's report on."""
        for observer in self.observers:
            observer.on_settled(report)

    def flush(self) -> None:
        """Run the observers on the records kept (after a command is sent)."""
        pending, self.pending = self.pending, []
        for record in pending:
            for observer in self.observers:
                observer.on_step(record)

    def on_end(self, rollout) -> None:
        """Run what is kept, then end each observer."""
        self.flush()
        for observer in self.observers:
            observer.on_end(rollout)


def _smoothstep(n: int, like: torch.Tensor) -> torch.Tensor:
    s = torch.arange(1, n + 1, dtype=like.dtype, device=like.device) / n
    return s * s * (3 - 2 * s)  # C¹ from rest to rest, peak speed 1.5 × the mean


def _quintic(n: int, like: torch.Tensor) -> torch.Tensor:
    s = torch.arange(1, n + 1, dtype=like.dtype, device=like.device) / n
    return s**3 * (10 - 15 * s + 6 * s * s)  # C² from rest to rest, peak speed 1.875 × the mean


def approach(network, recorder: Recorder, link: RemoteArm, target: torch.Tensor, port: torch.Tensor, cfg: DictConfig):
    """Bring the tool from where the arm is to ``target`` (1, 3) with ``port`` (1, 3), within the command
    limits → (the controller's state there, a record of the approach).

    The tool already through the port (d⊥ within the incision radius, the port between flange and tip):
    the controller follows a straight tip path at ``ros.approach_speed``, the RCM kept. Otherwise: the
    settled pose (the settle phase's, from the arm's pose) is reached in joint space on a quintic, the peak
    joint speed ``ros.approach_joint_fraction`` of θ̇_max."""
    loop, cell, dt = network.closed_loop, network.cell, network.dt
    kin = cell.kinematics
    started = time.monotonic()
    theta = link.measure()
    loop.restart(theta)
    flange, tip = kin.tool_points(theta)
    geom = evaluate(flange, tip, target, port, 0.0)
    d_perp = float(geom.d_perp_sq.sqrt()[0])
    through = d_perp <= cfg.scene.incision_radius and bool(kappa_admissible(geom.kappa)[0])
    if through:
        distance = float(torch.linalg.vector_norm(target - tip))
        ticks = max(1, math.ceil(1.5 * distance / (cfg.ros.approach_speed * dt)))
        points = tip + _smoothstep(ticks, tip)[:, None, None] * (target - tip)  # (n, 1, 3)
        recorder.lead_in = points
        recorder.lead_in_port = port.expand(ticks, 1, 3)
        state = cell.initial_state(theta, tip)
        state = network.run_steps(state, recorder, 0, ticks, record=False)
        how = f"the tip {distance * 1e3:.1f} mm along a straight path through the port"
    else:
        settled, _ = settle(network.settle_cell, theta, target, network.settle_options)
        goal = settled.theta
        delta = goal - theta
        speed = cfg.ros.approach_joint_fraction * kin.velocity_limit
        ticks = max(1, math.ceil(float((1.875 * delta.abs() / (speed * dt)).max())))
        for s in _quintic(ticks, theta):
            pose = theta + s * delta
            command = loop.commands(pose, link.measure(), None, count=False)
            loop.commands.commit(command.sent)
            link.command(command.sent)
            link.advance()
        state = cell.initial_state(link.measure(), target)
        how = f"in joint space (the tool was {d_perp * 1e3:.1f} mm off the port's line, or not through it), largest joint move {float(delta.abs().max()):.3f} rad"
    seconds = time.monotonic() - started
    flange, tip = kin.tool_points(link.measure())
    geom = evaluate(flange, tip, target, port, 0.0)
    record = {
        "mode": "through_port" if through else "joint_space",
        "ticks": ticks,
        "seconds": seconds,
        "tracking_error_mm": float(geom.tracking_sq.sqrt()[0]) * 1e3,
        "d_perp_mm": float(geom.d_perp_sq.sqrt()[0]) * 1e3,
    }
    say(
        f"approach: {seconds:.2f} s ({ticks} ticks), {how}; at the start the tip is {record['tracking_error_mm']:.3f} mm "
        f"from it, d⊥ {record['d_perp_mm']:.3f} mm"
    )
    return state, record, geom


def warm_up(network, experiment, steps: int = 3) -> None:
    """A few control steps at the home pose, none sent, before the arm is commanded: a compiled tick
    (``kinematics.compile_tick``) is built here, not in the middle of the path."""
    started = time.monotonic()
    cell = network.cell
    directions = getattr(cell, "directions", None)
    drawn = None if directions is None else directions.get_state()  # the run draws the stream it would have
    with torch.inference_mode():  # inference tensors, contiguous, as the loop's are: a compiled tick guards on both
        target = experiment.start.expand(1, 3).clone()
        state = cell.initial_state(experiment.home[:1].clone(), target)
        for _ in range(steps):
            state, _ = network.step(state, target)
        if network.closed_loop is not None and network.closed_loop.tool_points is not None:
            network.closed_loop.tool_points(state.theta.clone())
    if drawn is not None:
        directions.set_state(drawn)
    seconds = time.monotonic() - started
    if seconds > 1:
        say(f"the controller's tick was built in {seconds:.1f} s, before the arm is commanded")


def run_node(cfg: DictConfig, output_dir: str | Path | None = None, stop=lambda: False) -> dict:
    """Run the node until the path's end, SIGINT or SIGTERM, then write metrics.json, rollout.npz and tb/
    into ``output_dir`` (default: Hydra's run directory). ``stop``: polled while waiting for the bus."""
    torch.set_num_threads(1)  # a real-time loop: one thread, no spinning workers fighting the other process for the cores
    check_ros(cfg)
    output_dir = Path(output_dir) if output_dir is not None else hydra_output_dir()
    output_dir.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    bus = Bus(int(cfg.ros.domain_id))
    # the arm's model first (its joint names and limits), then the link, then the experiment around it
    from ..experiment import experiment_kinematics

    model = experiment_kinematics(cfg)
    names = joint_names(cfg, model.joint_names)
    like = model.lower
    link = RemoteArm(
        bus,
        names,
        cfg.dt,
        like,
        state_topic=cfg.ros.state_topic,
        command_topic=cfg.ros.command_topic,
        state_timeout=cfg.ros.state_timeout,
        torque_limit=limits if len(limits := list(cfg.plant.torque_limit)) == len(names) else None,  # the iiwa's defaults fit no other arm
        state_qos=cfg.ros.state_qos,
        extra_joints=cfg.ros.extra_joints,
    )
    experiment = build_experiment(cfg, plant=link)
    kinematics, network = experiment.kinematics, experiment.network
    streaming = cfg.ros.reference == "topic"
    feasibility = None if streaming else preflight(cfg, experiment)
    if feasibility is not None and not feasibility["feasible"] and cfg.feasibility.check == "refuse":
        write_json(output_dir / "metrics.json", {"refused": True, "feasibility": feasibility})
        raise ConfigError(f"{feasibility['reason']} (feasibility.check=warn runs it anyway)")
    OmegaConf.save(cfg, output_dir / "config.yaml", resolve=True)
    if cfg.kinematics.get("compile_tick"):  # the loop's own FK checks compiled too (a few of them each tick)
        network.closed_loop.tool_points = torch.compile(kinematics.tool_points, fullgraph=True, dynamic=False)
    warm_up(network, experiment)
    gc.freeze()  # what exists now is never collected: a full collection in the loop would cost a tick
    log = RateLimitedLog(PROGRAM, time.monotonic)
    stream = _streams(bus, cfg, experiment, log)
    network.closed_loop.stream = stream
    recorder = Recorder()
    reference = experiment.reference
    port_steps = None if experiment.port is None else experiment.port.steps
    recorder.moving_port = port_steps is not None or cfg.ros.port == "topic"
    tensorboard = (
        TensorBoardObserver(output_dir / "tb", cfg.logging.histogram_every, cfg.logging.scalar_every) if cfg.logging.tensorboard else None
    )
    reports = AfterSend(link, [o for o in (tensorboard, BusReport(bus, cfg, recorder, link, network.safety)) if o is not None])
    link.after_send.append(lambda: gc.collect(0))  # the young objects, off the state-to-command path; no full collection
    observers = [reports]
    steps = reference.shape[0]
    gaps, approaches, error = [], [], None
    say(f"DDS domain {bus.domain_id}, configuration {bus.config}; waiting for joint states on {cfg.ros.state_topic} ({', '.join(names)})")
    gc.disable()
    try:
        with StopOnSignal(), torch.inference_mode():
            recorder.buffers = network.allocate(
                reference, kinematics.n_joints, experiment.rcm_point[None] if port_steps is None else port_steps
            )
            link.wait_first(cfg.ros.start_timeout, stop)
            say(f"joint states arrive; commanding {cfg.ros.command_topic} every {cfg.dt * 1e3:g} ms")
            if stream is not None:
                stream.wait_first(stop)
                stream.fill(recorder, 0)
            k, state = 0, None
            while k < steps:
                try:
                    if state is None and k == 0 and not approaches:
                        state = _start(network, recorder, link, experiment, cfg, approaches)
                    elif state is None:  # states came back: from the arm's pose to where the path stopped
                        target, port = recorder.buffers["reference"][k], recorder.buffers["rcm_point"][k]
                        state, record, _ = approach(network, recorder, link, target, port, cfg)
                        state = network.cell.initial_state(state.theta, target)
                        if recorder.theta_settled is None:  # the states were lost in the first approach: the path starts here
                            recorder.theta_settled = state.theta.clone()
                        gaps[-1]["approach"] = record
                    state = network.closed_loop.run_steps(network, state, recorder, k, steps, observers, True)
                    k = steps
                except StateLost as lost:
                    k, state = recorder.steps_done, None
                    lost_at = time.monotonic()
                    say(f"warning: {lost} (path step {k})")
                    link.wait_first(None, stop)
                    back = time.monotonic() - lost_at
                    say(f"joint states are back after {back:.2f} s: approaching path step {k} from the arm's pose")
                    gaps.append({"step": k, "without_states_s": back})
    except (KeyboardInterrupt, Exception) as exc:  # stop sending; keep what was done
        error = exc
    finally:
        gc.enable()
    rollout = recorder.rollout() if recorder.settle is not None else None
    if rollout is not None:
        reports.on_end(rollout)
    metrics = _write(cfg, output_dir, recorder, network, kinematics, link, started, error, feasibility, approaches, gaps, stream)
    if tensorboard is not None:
        tensorboard.close()
    if error is not None and not isinstance(error, (KeyboardInterrupt, RunInterrupted)):
        raise error
    if error is not None:
        say(f"stopped ({error or 'SIGINT'}); no more commands; results in {output_dir}")
    return metrics


def _streams(bus, cfg: DictConfig, experiment, log) -> StreamedPath | None:
    """The streamed reference and port, where ``ros.reference`` or ``ros.port`` is ``topic``."""
    ros, reach = cfg.ros, float(cfg.scene.tip_length)
    port0 = experiment.rcm_point.detach().cpu().double().numpy()
    port_stream = None
    if ros.port == "topic":
        port_stream = PointStream(
            bus, ros.port_topic, "port (P_rcm)", ros.frame_id,
            lambda p: None if np.linalg.norm(p - port0) <= cfg.scene.incision_radius * 20 else
            f"{np.linalg.norm(p - port0) * 1e3:.1f} mm from scene.rcm_point, more than 20 incision radii",
            log,
        )  # fmt: skip

    def within_reach(point):
        port = port0 if port_stream is None or port_stream.newest is None else port_stream.newest
        distance = float(np.linalg.norm(point - port))
        return None if distance < reach else f"{distance * 1e3:.1f} mm from the port, beyond the tool's {reach * 1e3:g} mm (out of reach)"

    reference = (
        PointStream(bus, ros.reference_topic, "tip reference", ros.frame_id, within_reach, log) if ros.reference == "topic" else None
    )
    return None if reference is None and port_stream is None else StreamedPath(reference, port_stream)


def _start(network, recorder: Recorder, link: RemoteArm, experiment, cfg: DictConfig, approaches: list):
    """The approach to the path's start (its lead-in's first point), then the lead-in, unrecorded → the
    controller's state at x_r(0)."""
    buffers = recorder.buffers
    streaming = cfg.ros.reference == "topic"
    lead_in = None if streaming else experiment.lead_in
    start = buffers["reference"][0] if streaming else experiment.start.expand(1, 3)
    target = start if lead_in is None else lead_in[0]
    port = buffers["rcm_point"][0]
    if experiment.port is not None and experiment.port.lead_in is not None and lead_in is not None:
        port = experiment.port.lead_in[0]
    state, record, geom = approach(network, recorder, link, target, port, cfg)
    approaches.append(record)
    recorder.settle = SettleReport(
        settled=torch.ones(1, dtype=torch.bool),
        iterations=torch.tensor([record["ticks"]]),
        restarts=torch.zeros(1, dtype=torch.long),
        tracking_error=geom.tracking_sq.sqrt(),
        d_perp=geom.d_perp_sq.sqrt(),
        kappa=geom.kappa,
    )
    state = network.cell.initial_state(state.theta, target)
    if lead_in is not None:
        recorder.lead_in = torch.cat([lead_in[1:], start.unsqueeze(0)])
        if experiment.port is not None:
            recorder.lead_in_port = torch.cat([experiment.port.lead_in[1:], experiment.rcm_point.expand(1, 1, 3)])
        state = network.run_steps(state, recorder, 0, recorder.lead_in.shape[0], record=False)
    recorder.theta_settled = state.theta.clone()
    recorder.state = state
    return state


def _write(cfg, output_dir: Path, recorder, network, kinematics, link, started, error, feasibility, approaches, gaps, stream) -> dict:
    """metrics.json and rollout.npz (what was received and sent, with their stamps, beside the rollout)."""
    rollout = recorder.rollout() if recorder.settle is not None else None
    metrics = {"node": PROGRAM, "approach": approaches, "state_gaps": gaps, **link.summary()}
    if rollout is not None and rollout.steps_done > 0:
        metrics.update(
            compute_metrics(rollout, cfg.scene.incision_radius, kinematics.lower, kinematics.upper, kinematics.velocity_limit, cfg.dt)
        )
        metrics.update(plant_metrics(rollout, link, kinematics, cfg.dt, cfg.plant.feedback, network.loop_wall_s, network.closed_loop))
        metrics.update(zone_metrics(rollout, network.keep_out, kinematics))
        metrics.update(network.cell.summary(rollout))
    if stream is not None:
        for name, part in (("reference", stream.reference), ("port", stream.port)):
            if part is not None:
                metrics[f"{name}_points_received"], metrics[f"{name}_points_rejected"] = part.received, part.rejected
    steps_done = 0 if rollout is None else rollout.steps_done
    metrics.update(
        controller=cfg.controller.name,
        trajectory=cfg.trajectory.kind if cfg.ros.reference == "trajectory" else "topic",
        steps_done=steps_done,
        partial=steps_done < int(cfg.steps),
        wall_s=time.perf_counter() - started,
    )
    if feasibility is not None:
        metrics["feasibility"] = feasibility
    if error is not None:
        metrics["stopped"] = f"{type(error).__name__}: {error}" if str(error) else type(error).__name__
    arrays = link.records()
    if rollout is not None:
        arrays = to_numpy(rollout) | arrays
    write_npz(output_dir / "rollout.npz", arrays)
    write_json(output_dir / "metrics.json", metrics)
    return metrics


def main() -> None:
    """The ``baornn-ros`` console script: a Hydra app over conf/ros_node.yaml."""
    hydra_entry(PROGRAM, "ros_node", _run_and_report)


def _run_and_report(cfg: DictConfig) -> float | None:
    metrics = run_node(cfg)
    if "tracking_max_mm" in metrics:
        print(
            f"tracking rms {metrics['tracking_rms_mm']:.4f} mm, max {metrics['tracking_max_mm']:.4f} mm | "
            f"rcm max {metrics['rcm_max_mm']:.4f} mm | incision violations {metrics['incision_violation_steps']} | "
            f"{metrics['ticks']} ticks, {metrics['missed_deadlines']} missed deadlines, cycle p99 {metrics.get('cycle_p99_ms', math.nan):.3f} ms"
        )
        return metrics["tracking_rms_mm"]
    return None

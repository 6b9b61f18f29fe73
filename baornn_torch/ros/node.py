"""``baornn-ros``: the project's controller as a ROS 2 node, commanding a robot through its forward
position controller over Cyclone DDS.

``run_node(cfg)`` is a plain function of an OmegaConf config (conf/ros_node.yaml: the ``baornn`` groups and
``ros``); ``main`` is the thin Hydra entry point. The experiment is built as ``baornn`` builds it
(:func:`~baornn_torch.experiment.build_experiment`), with the arm on the bus
(:class:`~baornn_torch.ros.link.RemoteArm`) as the plant in its closed loop: the command limits, the
safety monitor and the divergence guard act on every command of the path as they do around the MuJoCo
plant. The node

1. builds the bus, the arm on it and the experiment, and the controller's tick (:func:`build_node`);
2. waits for the first joint state, and approaches the path's start from wherever the arm is
   (:mod:`.approach`);
3. runs the path (or the streamed reference, :mod:`.streams`) at ``dt``, one command per fresh joint
   state (or per ``ros.command_every`` of the arm's periods, :func:`control_config`), its reports on the
   bus after each command (:mod:`.reports`);
4. on a state older than ``ros.state_timeout``, sends nothing, says so, waits for states, approaches the
   path again from the arm's pose and goes on from the step it stopped at;
5. on SIGINT or SIGTERM, at any of these moments, or at the path's end, stops sending and writes its run
   directory.
"""

from __future__ import annotations

import gc
import math
import sys
import time
from pathlib import Path
from typing import NamedTuple

import torch
from omegaconf import DictConfig, OmegaConf

from ..cli import SignalsHeld, StopOnSignal, exit_at_once, hydra_entry
from ..compiled import Build, measured_build, use_compile_cache
from ..errors import ConfigError, RunInterrupted, require
from ..experiment import build_experiment, experiment_kinematics, preflight
from ..io import hydra_output_dir, write_json, write_npz
from ..logging import TensorBoardObserver, to_numpy
from ..metrics import compute_metrics, plant_metrics, zone_metrics
from ..rollout import Recorder
from .approach import approach, start_path
from .bus import Bus, RateLimitedLog, check_topic
from .link import RemoteArm, StateLost
from .reports import BusReport, Reports, every_state_figures
from .streams import StreamedPath, streams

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
    for key in ("state_timeout", "approach_speed", "approach_joint_fraction", "max_tip_speed"):
        value = ros[key]
        require(math.isfinite(value) and value > 0, ConfigError, f"ros.{key} must be > 0, got {value!r}")
    require(
        ros.approach_joint_fraction <= 1,
        ConfigError,
        f"ros.approach_joint_fraction must be <= 1 (of θ̇_max), got {ros.approach_joint_fraction}",
    )
    require(int(ros.status_every) >= 1, ConfigError, f"ros.status_every must be >= 1 tick, got {ros.status_every}")
    every = command_every(cfg)
    require(every >= 1, ConfigError, f"ros.command_every must be a whole number of the arm's periods >= 1, got {every!r}")
    require(int(cfg.trials) == 1, ConfigError, f"a robot is one trial: trials must be 1, got {cfg.trials}")
    require(
        not ros.build_only or cfg.kinematics.get("compile_tick"),
        ConfigError,
        "ros.build_only=true builds the compiled tick, and kinematics.compile_tick=false compiles none: set it true, or run without ros.build_only",
    )
    require(
        not cfg.checkpoint_every and not cfg.get("resume"),
        ConfigError,
        "a node on a real arm cannot resume a checkpoint: checkpoint_every=0, no resume",
    )


def command_every(cfg: DictConfig) -> int:
    """``ros.command_every``: the arm's periods per command (an int by the schema; 1 where a config has none)."""
    return int(cfg.ros.get("command_every", 1))


def control_config(cfg: DictConfig) -> DictConfig:
    """The experiment's config: ``cfg`` itself, or, for a node that commands every ``n = ros.command_every``
    of the arm's periods (``dt``, the arm's), the path sampled every n·dt over the same duration (``steps``
    over n). The servo law and the command limits stay the arm's (:func:`held_commands`)."""
    every = command_every(cfg)
    if every == 1:
        return cfg
    control = cfg.copy()
    control.dt = every * float(cfg.dt)
    if control.steps is not None:
        control.steps = max(1, math.ceil(int(cfg.steps) / every))
    return control


def held_commands(experiment, every: int) -> None:
    """A node commanding every ``every`` of the arm's periods: its servo law (the model's, at the command's
    period) runs those periods one by one and holds each command through them, and the compensation's
    level learns more slowly (:meth:`~baornn_torch.plant.command.ServoCompensation.held`). The command limits are already the arm's
    (θ̇_max per period of :class:`RemoteArm`'s): the servo takes a command's step within one of its own
    periods, so a command moves at most θ̇_max·dt from the last."""
    commands = experiment.network.closed_loop.commands
    if commands.law is not None:
        commands.law = commands.law.held(every)
    if commands.compensation is not None:
        commands.compensation = commands.compensation.held()


def warm_up(network, experiment, steps: int = 3) -> Build:
    """A few control steps at the home pose, none sent, before the arm is commanded: a compiled tick
    (``kinematics.compile_tick``) is built here, or loaded from the compile cache, not in the middle of
    the path → how (:class:`~baornn_torch.compiled.Build`)."""
    cell = network.cell
    directions = getattr(cell, "directions", None)
    drawn = None if directions is None else directions.get_state()  # the run draws the stream it would have

    def first_steps() -> None:
        with torch.inference_mode():  # inference tensors, contiguous, as the loop's are: a compiled tick guards on both
            target = experiment.start.expand(1, 3).clone()
            state = cell.initial_state(experiment.home[:1].clone(), target)
            for _ in range(steps):  # the first tick has no previous pose, the next ones do: two graphs
                state, _ = network.step(state, target)
            if network.closed_loop is not None and network.closed_loop.tool_points is not None:
                network.closed_loop.tool_points(state.theta.clone())

    build = measured_build(first_steps)
    if drawn is not None:
        directions.set_state(drawn)
    return build


def say_build(build: Build, cache: Path) -> None:
    """One line: whether the tick was built or loaded, how long it took, and where it is stored."""
    graphs = build.built + build.loaded + build.unstored
    if not graphs:
        return
    if build.verb == "loaded":
        say(f"the controller's tick was loaded from the compile cache in {build.seconds:.1f} s ({graphs} graphs, {cache})")
        return
    stored = (
        f"stored in {cache}: the next start loads it" if not build.unstored else f"{build.unstored} of its {graphs} graphs cannot be stored"
    )
    say(f"the controller's tick was built in {build.seconds:.1f} s ({build.loaded} of {graphs} graphs from the cache), {stored}")


class NodeParts(NamedTuple):
    """What the node builds before it reads the bus (:func:`build_node`)."""

    bus: Bus
    link: RemoteArm
    experiment: object  # the Experiment, the arm on the bus its plant
    feasibility: dict | None
    stream: StreamedPath | None
    recorder: Recorder
    tensorboard: TensorBoardObserver | None
    reports: Reports


def build_node(cfg: DictConfig, output_dir: Path, progress: dict) -> NodeParts:
    """The bus, the arm on it, the experiment around it, the controller's tick built (``progress["stage"]``
    says which of these it is at, for a stop in the middle)."""
    progress["stage"] = "starting DDS"
    bus = Bus(int(cfg.ros.domain_id))
    progress["stage"] = "building the experiment"
    model = experiment_kinematics(cfg)  # the arm's model first (its joint names and limits), then the link
    names = joint_names(cfg, model.joint_names)
    every = command_every(cfg)
    link = RemoteArm(
        bus,
        names,
        cfg.dt,
        model.lower,
        state_topic=cfg.ros.state_topic,
        command_topic=cfg.ros.command_topic,
        state_timeout=cfg.ros.state_timeout,
        torque_limit=limits if len(limits := list(cfg.plant.torque_limit)) == len(names) else None,  # the iiwa's defaults fit no other arm
        state_qos=cfg.ros.state_qos,
        extra_joints=cfg.ros.extra_joints,
        every=every,
    )
    control = control_config(cfg)
    experiment = build_experiment(control, plant=link)
    if every > 1:
        held_commands(experiment, every)
    network = experiment.network
    progress["stage"] = "checking the path's feasibility"
    feasibility = None if cfg.ros.reference == "topic" else preflight(control, experiment)
    if feasibility is not None and not feasibility["feasible"] and cfg.feasibility.check == "refuse":
        write_json(output_dir / "metrics.json", {"refused": True, "feasibility": feasibility})
        raise ConfigError(f"{feasibility['reason']} (feasibility.check=warn runs it anyway)")
    OmegaConf.save(cfg, output_dir / "config.yaml", resolve=True)
    progress["stage"] = "building the controller's tick"
    if cfg.kinematics.get("compile_tick"):  # the tick and the loop's own FK checks (the experiment compiles both)
        say("building the compiled tick (kinematics.compile_tick) before the arm is commanded")
    build = warm_up(network, experiment)
    if cfg.kinematics.get("compile_tick"):
        cache = use_compile_cache(None)  # the folder in use (kinematics.compile_cache, set when the tick was made)
        say_build(build, cache)
        progress["tick_build"] = {**build._asdict(), "how": build.verb, "cache": str(cache)}
    gc.freeze()  # what exists now is never collected: a full collection in the loop would cost a tick
    stream = streams(bus, control, experiment, RateLimitedLog(PROGRAM, time.monotonic))
    network.closed_loop.stream = stream
    recorder = Recorder()
    recorder.moving_port = (experiment.port is not None and experiment.port.steps is not None) or cfg.ros.port == "topic"
    tensorboard = (
        TensorBoardObserver(output_dir / "tb", cfg.logging.histogram_every, cfg.logging.scalar_every) if cfg.logging.tensorboard else None
    )
    reports = Reports([o for o in (tensorboard, BusReport(bus, cfg, recorder, link, network.safety)) if o is not None])
    network.closed_loop.defer_records = True  # each step's record, these reports with it, once the next command is out
    link.after_send.append(lambda: gc.collect(0))  # the young objects, off the state-to-command path; no full collection
    return NodeParts(bus, link, experiment, feasibility, stream, recorder, tensorboard, reports)


def run_node(cfg: DictConfig, output_dir: str | Path | None = None, stop=lambda: False) -> dict:
    """Run the node until the path's end, SIGINT or SIGTERM, then write metrics.json, rollout.npz and tb/
    into ``output_dir`` (default: Hydra's run directory). ``stop``: polled while waiting for the bus.

    A stop at any moment (SIGINT, SIGTERM, also while the tick is built or the node waits for its first
    joint state) ends it within a second, and metrics.json says how far it got: ``stage``, and
    ``started`` (whether a path step ran)."""
    torch.set_num_threads(1)  # a real-time loop: one thread, no spinning workers fighting the other process for the cores
    check_ros(cfg)
    output_dir = Path(output_dir) if output_dir is not None else hydra_output_dir()
    output_dir.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    progress = {"stage": "starting"}
    with StopOnSignal(interrupt=True) as signals:
        try:
            parts = build_node(cfg, output_dir, progress)
        except (KeyboardInterrupt, Exception) as error:
            exc = signals.stop_in(error)
            if not isinstance(exc, (KeyboardInterrupt, RunInterrupted)):
                raise
            with SignalsHeld():
                metrics = {"node": PROGRAM, "started": False, "stage": progress["stage"], "steps_done": 0, "partial": True}
                metrics.update(stopped=_stopped(exc), wall_s=time.perf_counter() - started)
                write_json(output_dir / "metrics.json", metrics)
            say(f"stopped while {progress['stage']} ({_stopped(exc)}); nothing was sent; metrics in {output_dir}")
            return metrics
        if cfg.ros.build_only:
            return _built_only(parts, output_dir, progress, started)
        return _run(cfg, parts, output_dir, progress, started, stop, signals)


def _built_only(parts: NodeParts, output_dir: Path, progress: dict, started: float) -> dict:
    """``ros.build_only``: the tick is built (and stored), nothing is read or sent; metrics.json says how."""
    metrics = {"node": PROGRAM, "build_only": True, "started": False, "stage": "built", **_built(progress)}
    metrics.update(steps_done=0, wall_s=time.perf_counter() - started)
    write_json(output_dir / "metrics.json", metrics)
    say(f"built in {metrics['wall_s']:.1f} s (ros.build_only): nothing was read or sent; metrics in {output_dir}")
    return metrics


def _built(progress: dict) -> dict:
    """metrics.json's ``tick_build``, where a compiled tick was built or loaded."""
    return {"tick_build": progress["tick_build"]} if "tick_build" in progress else {}


def _stopped(error: BaseException) -> str:
    return f"{type(error).__name__}: {error}" if str(error) else type(error).__name__


def _run(cfg: DictConfig, parts: NodeParts, output_dir: Path, progress: dict, started: float, stop, signals: StopOnSignal) -> dict:
    """The node on the bus: the first joint state, the approach, the path (again from the arm's pose after
    states were lost), until its end or a stop; then its results written."""
    bus, link, experiment, feasibility, stream, recorder, tensorboard, reports = parts
    kinematics, network = experiment.kinematics, experiment.network
    reference = experiment.reference
    port_steps = None if experiment.port is None else experiment.port.steps
    observers = [reports]
    steps = reference.shape[0]
    gaps, approaches, error = [], [], None
    progress["stage"] = "waiting for joint states"
    say(
        f"DDS domain {bus.domain_id}, configuration {bus.config}; waiting for joint states on {cfg.ros.state_topic} "
        f"({', '.join(link.joint_names)})"
    )
    gc.disable()
    try:
        with torch.inference_mode():
            recorder.buffers = network.allocate(
                reference, kinematics.n_joints, experiment.rcm_point[None] if port_steps is None else port_steps
            )
            link.wait_first(cfg.ros.start_timeout, stop)
            every = f" ({link.every} of the arm's {cfg.dt * 1e3:g} ms periods, the arm holding each)" if link.every > 1 else ""
            say(f"joint states arrive; commanding {cfg.ros.command_topic} every {network.dt * 1e3:g} ms{every}")
            if stream is not None:
                progress["stage"] = "waiting for the first streamed point"
                stream.wait_first(stop, say)
                stream.fill(recorder, 0)
            k, state = 0, None
            while k < steps:
                try:
                    progress["stage"] = "approaching the path"
                    if state is None and k == 0 and not approaches:
                        state = start_path(network, recorder, link, experiment, cfg, approaches, say)
                    elif state is None:  # states came back: from the arm's pose to where the path stopped
                        target, port = recorder.buffers["reference"][k], recorder.buffers["rcm_point"][k]
                        state, record, _ = approach(network, recorder, link, target, port, cfg)
                        say(record["line"])
                        state = network.cell.initial_state(state.theta, target)
                        if recorder.theta_settled is None:  # the states were lost in the first approach: the path starts here
                            recorder.theta_settled = state.theta.clone()
                        gaps[-1]["approach"] = record
                    progress["stage"] = "on the path"
                    state = network.closed_loop.run_steps(network, state, recorder, k, steps, observers, True)
                    k = steps
                    progress["stage"] = "at the path's end"
                except StateLost as lost:
                    k, state = recorder.steps_done, None
                    progress["stage"] = "waiting for joint states to return"
                    lost_at = time.monotonic()
                    say(f"warning: {lost} (path step {k})")
                    link.wait_first(None, stop)
                    back = time.monotonic() - lost_at
                    say(f"joint states are back after {back:.2f} s: approaching path step {k} from the arm's pose")
                    gaps.append({"step": k, "without_states_s": back})
    except (KeyboardInterrupt, Exception) as exc:  # stop sending; keep what was done
        error = signals.stop_in(exc)
    finally:
        gc.enable()
    with SignalsHeld():
        rollout = recorder.rollout() if recorder.settle is not None else None
        if rollout is not None:
            reports.on_end(rollout)
        metrics = _write(
            cfg, output_dir, rollout, network, kinematics, link, started, error, feasibility, approaches, gaps, stream, progress
        )
        if tensorboard is not None:
            tensorboard.close()
    if error is not None and not isinstance(error, (KeyboardInterrupt, RunInterrupted)):
        raise error
    if error is not None:
        say(f"stopped while {progress['stage']} ({_stopped(error)}); no more commands; results in {output_dir}")
    return metrics


def _write(
    cfg, output_dir: Path, rollout, network, kinematics, link, started, error, feasibility, approaches, gaps, stream, progress: dict
) -> dict:
    """metrics.json, with how far the node got (whether a path step ran, the stage it ended in), and
    rollout.npz (what was received and sent, with their stamps, beside the rollout)."""
    metrics = {"node": PROGRAM, "approach": approaches, "state_gaps": gaps, **link.summary()}
    if rollout is not None and rollout.steps_done > 0:
        metrics.update(
            compute_metrics(rollout, cfg.scene.incision_radius, kinematics.lower, kinematics.upper, kinematics.velocity_limit, network.dt)
        )
        metrics.update(plant_metrics(rollout, link, kinematics, network.dt, cfg.plant.feedback, network.loop_wall_s, network.closed_loop))
        metrics.update(zone_metrics(rollout, network.keep_out, kinematics))
        if not gaps:  # an approach after a gap sends ticks between the path's: its steps are not one run of ticks
            metrics.update(every_state_figures(link, rollout, kinematics, cfg.scene.incision_radius))
        metrics.update(network.cell.summary(rollout))
    if stream is not None:
        metrics.update(stream.summary())
    steps_done = 0 if rollout is None else rollout.steps_done
    metrics.update(
        controller=cfg.controller.name,
        trajectory=cfg.trajectory.kind if cfg.ros.reference == "trajectory" else "topic",
        steps_done=steps_done,
        partial=rollout is None or steps_done < rollout.theta.shape[0],
        wall_s=time.perf_counter() - started,
    )
    if feasibility is not None:
        metrics["feasibility"] = feasibility
    if error is not None:
        metrics["stopped"] = _stopped(error)
    arrays = link.records()
    if rollout is not None:
        arrays = to_numpy(rollout) | arrays
    write_npz(output_dir / "rollout.npz", arrays)
    metrics = {"node": PROGRAM, "started": steps_done > 0, "stage": progress["stage"], **_built(progress), **metrics}
    write_json(output_dir / "metrics.json", metrics)
    return metrics


def main() -> None:
    """The ``baornn-ros`` console script: a Hydra app over conf/ros_node.yaml."""
    exit_at_once(lambda: hydra_entry(PROGRAM, "ros_node", _run_and_report))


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

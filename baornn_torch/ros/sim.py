"""``baornn-ros-sim``: the project's plant (MuJoCo, or the kinematic one) as a ROS 2 robot in its own process.

It behaves as a ros2_control robot with a joint state broadcaster and a forward position controller: every
``dt`` on the monotonic clock it publishes ``/joint_states`` (the plant's encoder reading, its efforts the
period's peak torque), and the newest command on ``/forward_position_controller/commands`` is the
position the servo follows over the next period. A command that arrives within the period is applied at
once (the plant advances one period), and the state is published at the period's end; with no new
command the last one is held, as a forward controller holds its last command. With ``sim.lockstep``,
once commands flow each period waits for its command (as a simulator in lockstep with its controller
does; a robot never waits), so that the node's results do not depend on how busy the machine is.
``plant.faults`` inject their events, their times counted from the sim's start.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig

from ..cli import StopOnSignal, exit_at_once, hydra_entry
from ..errors import ConfigError, RunInterrupted, finite_vector, require
from ..experiment import build_experiment
from ..io import hydra_output_dir, write_json, write_npz
from ..plant import KinematicPlant
from ..rollout.settle import settle
from .bus import Bus, RateLimitedLog, check_topic, wait_for_data
from .messages import Float64MultiArray, Header, JointState, Time
from .node import joint_names

PROGRAM = "baornn-ros-sim"
STARTS = ("home", "path_start")


def say(line: str) -> None:
    """One line on stderr, prefixed with the program's name."""
    print(f"{PROGRAM}: {line}", file=sys.stderr, flush=True)


def start_pose(cfg: DictConfig, experiment) -> torch.Tensor:
    """The joints the simulated arm starts at (1, m): ``sim.start_pose``, the home pose, or settled at the
    path's start (its lead-in's first point) with the tool through the port."""
    kin, home = experiment.kinematics, experiment.home[:1]
    if cfg.sim.start_pose is not None:
        pose = torch.tensor(finite_vector("sim.start_pose", cfg.sim.start_pose, size=kin.n_joints), dtype=home.dtype, device=home.device)
        require(
            bool(kin.within_limits(pose[None])[0]), ConfigError, f"sim.start_pose {list(cfg.sim.start_pose)} is outside the joint limits"
        )
        return pose[None]
    require(cfg.sim.start in STARTS, ConfigError, f"sim.start must be one of {list(STARTS)}, got {cfg.sim.start!r}")
    if cfg.sim.start == "home":
        return home.clone()
    target = experiment.start.expand(1, 3) if experiment.lead_in is None else experiment.lead_in[0, :1]
    network = experiment.network
    state, _ = settle(network.settle_cell, home, target, network.settle_options)
    return state.theta


def run_sim(cfg: DictConfig, output_dir: str | Path | None = None, stop=lambda: False) -> dict:
    """Publish joint states and follow commands until SIGINT, SIGTERM, ``stop()`` or ``sim.duration_s`` →
    its figures (also written to sim.json in ``output_dir``)."""
    require(cfg.dt is not None and cfg.dt > 0, ConfigError, f"the sim publishes every dt: set dt (seconds per period), got {cfg.dt!r}")
    for key in ("state_topic", "command_topic"):
        check_topic(cfg.ros[key], f"ros.{key}")
    duration = cfg.sim.duration_s
    require(
        duration is None or (math.isfinite(duration) and duration > 0),
        ConfigError,
        f"sim.duration_s must be > 0 s or null, got {duration!r}",
    )
    torch.set_num_threads(1)  # a real-time loop: one thread, no spinning workers fighting the other process for the cores
    output_dir = Path(output_dir) if output_dir is not None else hydra_output_dir()
    bus = Bus(int(cfg.ros.domain_id))
    experiment = build_experiment(cfg)
    kin = experiment.kinematics
    plant = experiment.network.plant or KinematicPlant()
    names = joint_names(cfg, kin.joint_names)
    m, dt = kin.n_joints, float(cfg.dt)
    theta = start_pose(cfg, experiment)
    plant.reset(theta)
    plant.origin = plant.period  # fault times count from the sim's start
    held = theta.clone()
    plant.command(held)
    writer = bus.writer(cfg.ros.state_topic, JointState, cfg.ros.state_qos)
    reader = bus.reader(cfg.ros.command_topic, Float64MultiArray, "default")
    waitset = bus.waitset(reader)
    log = RateLimitedLog(PROGRAM, time.monotonic)
    effort = [0.0] * m if bool(cfg.sim.publish_effort) and plant.name != "kinematic" else []
    figures = {"periods": 0, "commands": 0, "commands_rejected": 0, "periods_held": 0, "periods_waited": 0, "late_publications": 0}
    lockstep, commanding, record = bool(cfg.sim.lockstep), False, bool(cfg.sim.record)
    require(
        math.isfinite(cfg.sim.lockstep_timeout) and cfg.sim.lockstep_timeout > 0,
        ConfigError,
        f"sim.lockstep_timeout must be > 0 s, got {cfg.sim.lockstep_timeout!r}",
    )

    applied, periods = held, []  # sim.record: what the period ran on; per period (published [ns], command run on, held, waited)

    def publish(reading: torch.Tensor, torque, closed_ns: int) -> None:
        """The state at the end of a period, stamped (its header and its DDS source timestamp) with the moment
        the period closed: the sim's last look for a command. The period's physics runs after a look (a held
        period's after the last), and a command arriving meanwhile is the next period's: stamped at the write
        instead, the state said that command came in time (on this 2-core machine at 50 ms, 2 to 18 of about
        200 periods placed wrong by the node, each followed by the tool ringing off the port's line)."""
        position = reading[0].detach().cpu().double().tolist()
        stamp = Time(sec=closed_ns // 1_000_000_000, nanosec=closed_ns % 1_000_000_000)
        efforts = effort if not effort or torque is None else torque[0].detach().cpu().double().tolist()
        message = JointState(header=Header(stamp=stamp, frame_id=""), name=names, position=position, velocity=[], effort=efforts)
        writer.write(message, timestamp=closed_ns)

    def newest_command():
        newest = None
        for msg in reader.take(64):
            if not isinstance(msg, Float64MultiArray):
                continue
            values = np.asarray(msg.data, dtype=np.float64)
            if values.shape != (m,) or not np.isfinite(values).all():
                figures["commands_rejected"] += 1
                log(
                    "bad_command",
                    f"dropped a command on {cfg.ros.command_topic}: {values.size} values{'' if values.size != m else ' with NaN'} (expected {m} finite, the joints {names} in order)",
                )
                continue
            newest = values
        return newest

    say(
        f"{plant.name} plant, {', '.join(names)}; publishing {cfg.ros.state_topic} every {dt * 1e3:g} ms, following {cfg.ros.command_topic} "
        f"(DDS domain {bus.domain_id}, {bus.config})"
    )
    started = time.monotonic()
    anchor, k = started, 0
    publish(plant.measure(), None, time.time_ns())
    try:
        with StopOnSignal(interrupt=True):
            while not stop() and (duration is None or time.monotonic() - started < duration):
                deadline = anchor + (k + 1) * dt
                # lockstep: once commands flow, the period waits for its command (at most lockstep_timeout)
                patience = deadline + (cfg.sim.lockstep_timeout if lockstep and commanding else 0.0)
                advanced, out = False, None
                while True:
                    looked_ns = time.time_ns()  # the period closes at its last look: a command after it is the next one's
                    command = newest_command()
                    if command is not None:
                        figures["commands"] += 1
                        held = torch.as_tensor(command, dtype=theta.dtype, device=theta.device).unsqueeze(0)
                        if not advanced:  # the command for this period: apply it now, publish at the period's end
                            applied, taken = held, time.monotonic()
                            plant.command(held)
                            out, advanced = plant.advance(), True
                    now = time.monotonic()
                    if now >= deadline and (advanced or now >= patience):
                        break
                    wait_for_data(waitset, (deadline if now < deadline else patience) - now)
                closed_ns = looked_ns
                commanding = advanced
                waited = lockstep and advanced and taken > deadline  # its command came after its end: it waited
                figures["periods_waited"] += waited
                if lockstep and now > deadline:  # the clock goes on from the period's end
                    anchor, k = now - (k + 1) * dt, k
                if not advanced:
                    figures["periods_held"] += 1
                    plant.command(held)
                    out = plant.advance()
                if record:
                    periods.append((closed_ns, applied if advanced else held, not advanced, waited))
                publish(plant.measure(), out.get("torque"), closed_ns)
                k += 1
                figures["periods"] += 1
                if not lockstep and time.monotonic() > deadline + dt:  # a period behind: start the schedule again from now
                    figures["late_publications"] += 1
                    anchor, k = time.monotonic(), 0
    except (KeyboardInterrupt, RunInterrupted):
        pass
    figures["wall_s"] = time.monotonic() - started
    say(f"stopped after {figures['wall_s']:.1f} s: {figures['commands']} commands, {figures['periods_held']} periods held")
    output_dir.mkdir(parents=True, exist_ok=True)
    write_json(output_dir / "sim.json", figures)
    if record:
        write_npz(output_dir / "sim.npz", period_records(periods, m))
    return figures


def period_records(periods: list[tuple], m: int) -> dict[str, np.ndarray]:
    """sim.npz's arrays (``sim.record``), one row per period: ``published_ns`` (the wall clock just before its
    state was written), ``command`` (m, what the arm ran on), ``held`` (no command arrived in it) and
    ``waited`` (lockstep: it waited past its end for its command)."""
    return {
        "published_ns": np.array([p[0] for p in periods], dtype=np.int64),
        "command": np.array([p[1][0].detach().cpu().double().numpy() for p in periods], dtype=np.float64).reshape(-1, m),
        "held": np.array([p[2] for p in periods], dtype=bool),
        "waited": np.array([p[3] for p in periods], dtype=bool),
    }


def main() -> None:
    """The ``baornn-ros-sim`` console script: a Hydra app over conf/ros_sim.yaml."""
    exit_at_once(lambda: hydra_entry(PROGRAM, "ros_sim", lambda cfg: run_sim(cfg) and None))

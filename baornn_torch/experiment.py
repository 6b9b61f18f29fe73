"""One way to build an experiment: robot, scene, trajectory, controller and plant from a config.

:func:`build_experiment` validates an OmegaConf config (the ``baornn`` app's, which ``baornn-ros``,
``baornn-ros-sim`` and ``baornn-plan`` share) and builds the :class:`Experiment` a run needs;
:func:`preflight` checks that its path can be followed before the arm is sent along it. Every app
imports this module; it imports none of them.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import NamedTuple

import torch
from omegaconf import DictConfig, OmegaConf

from . import presets
from .compiled import TICK_INDUCTOR_OPTIONS, use_compile_cache
from .controllers import build_controller
from .errors import ConfigError, finite_vector, require
from .kinematics import Kinematics, build_kinematics
from .packaged import PACKAGES, PackagedGraph
from .planning import ReachOptions
from .planning.feasibility import check_path
from .plant import ServoCompensation, make_plant
from .plant.monitor import FaultMonitor
from .recorded import from_file
from .rollout import RCMWeightSchedule, SafetyMonitor, SettleOptions, UnrolledNetwork
from .scene import PATH_FRAMES, PortMotion, PortPath, port_path
from .trajectories import LEAD_IN_PROFILES, Spiral, make_trajectory

DTYPES = {"float32": torch.float32, "float64": torch.float64}
#: plant.feedback: how the measured joints close the loop around a physics plant
FEEDBACK = ("compensate", "rebase", "invert", "none")
#: feasibility.check: what an unreachable path does to a run
FEASIBILITY_CHECKS = ("refuse", "warn", "off")
#: scene.keep_out_mode: the zones enter the controller's g and settling (avoid), or are only measured (measure)
KEEP_OUT_MODES = ("avoid", "measure")


class Experiment(NamedTuple):
    """Everything a run needs, built and validated from the config."""

    kinematics: Kinematics
    network: UnrolledNetwork
    home: torch.Tensor  # (B, m)
    reference: torch.Tensor  # (T, B, 3)
    start: torch.Tensor  # (3,) x_r(0)
    rcm_point: torch.Tensor  # (3,)
    lead_in: torch.Tensor | None  # (L, B, 3)
    port: PortPath | None = None  # P_rcm(t) at the steps and the lead-in points, when the port moves


def experiment_kinematics(cfg: DictConfig, backend: str | None = None) -> Kinematics:
    """The arm and tool of ``cfg`` (robot, scene.tip_length, dtype, device), on ``backend`` (default: cfg.kinematics.backend)."""
    robot = cfg.robot
    velocity = robot.get("velocity_limit")
    return build_kinematics(
        robot_model(robot),
        end_link=robot.end_link,
        tool_length=cfg.scene.tip_length,
        tool_axis=tuple(finite_vector("robot.tool_axis", robot.tool_axis)),
        backend=backend or cfg.kinematics.backend,
        dtype=DTYPES[cfg.dtype],
        device=torch.device(cfg.device),
        velocity_limit=None if velocity is None else finite_vector("robot.velocity_limit", velocity, size=None),
    )


def recorded_path(cfg: DictConfig):
    """``trajectory=file``: the recording ``trajectory.path`` as a :class:`~baornn_torch.recorded.Recorded`
    path, read and checked (one line for each problem), its span the recording's duration until the run's
    length is known."""
    traj = cfg.trajectory
    require(
        cfg.dt is not None,
        ConfigError,
        "trajectory=file replays a recording in seconds: set dt (seconds per control step), e.g. dt=0.01",
    )
    rcm_point = finite_vector("scene.rcm_point", cfg.scene.rcm_point)
    offset = traj.get("offset")
    return from_file(
        traj.path,
        columns=_plain(traj.get("columns")),
        time_column=_plain(traj.get("time_column")),
        rate=traj.get("rate"),
        units=traj.get("units", "m"),
        frame=traj.get("frame", "port"),
        rotation=_plain(traj.get("rotation")),
        offset=None if offset is None else finite_vector("trajectory.offset", offset),
        rcm_point=rcm_point,
        smooth=traj.get("smooth"),
    )


def robot_model(robot) -> str:
    """The file the robot's kinematics come from: ``robot.mjcf`` where given, else ``robot.urdf``."""
    path = robot.get("mjcf") or robot.get("urdf")
    require(path is not None, ConfigError, f"robot {robot.get('name')!r} names no model: give robot.urdf=<file> or robot.mjcf=<file>")
    return str(path)


def _numerics(cfg: DictConfig) -> dict:
    """The run's tensors' ``dtype`` and ``device`` as keywords."""
    return {"dtype": DTYPES[cfg.dtype], "device": torch.device(cfg.device)}


def check_numerics(cfg: DictConfig) -> None:
    """``cfg.dtype`` and ``cfg.device`` are ones this machine can run (both apps' configs have them)."""
    require(cfg.dtype in DTYPES, ConfigError, f"dtype must be one of {sorted(DTYPES)}, got {cfg.dtype!r}")
    require(cfg.device == "cpu" or cfg.device.startswith("cuda"), ConfigError, f"device must be cpu or cuda[:N], got {cfg.device!r}")
    if cfg.device.startswith("cuda"):
        require(torch.cuda.is_available(), ConfigError, f"device={cfg.device} was asked for, but no CUDA device is available")


class Robot(NamedTuple):
    """Step 1: the arm and its tool, and the trials' start pose."""

    kinematics: Kinematics
    home: torch.Tensor  # (m,)


class Scene(NamedTuple):
    """Step 2: the port and what stands around it."""

    rcm_point: torch.Tensor  # (3,) P_rcm at rest
    incision_radius: float
    motion: PortMotion  # how the port moves (breathing, drift), or stands still
    keep_out: object | None  # the zones measured in every run (a KeepOut), or None
    avoided: object | None  # the zones the controller's g and settling avoid (keep_out, or None under measure)


class TipPath(NamedTuple):
    """Step 3: the tip's path x_r(t), at the control steps."""

    trajectory: object  # a Trajectory (a built-in path or a recording)
    reference: torch.Tensor  # (T, B, 3)
    start: torch.Tensor  # (3,) x_r(0)


class ControllerParts(NamedTuple):
    """Step 4: the controller and what brings the arm to the path's start."""

    cell: object  # a Controller (the paper's cell, BAORNN+, a Jacobian or QP peer)
    settle_cell: object  # the settling cell that inserts the tool from the home pose
    settle_options: SettleOptions
    rcm_schedule: RCMWeightSchedule | None  # adaptive Λ, or None (constant)


class PlantParts(NamedTuple):
    """Step 5: the plant in the loop and how its measurement closes it (all None: the kinematic plant)."""

    plant: object | None  # the Plant commanded (MuJoCo, or the arm on a bus)
    model: object | None  # the configured plant, the model of an arm on a bus (its servo law)
    monitor: FaultMonitor | None
    compensation: ServoCompensation | None
    servo_law: object | None  # the servo law inverted (plant.feedback=invert), or None


def build_experiment(cfg: DictConfig, plant=None) -> Experiment:
    """Validate ``cfg`` and build the :class:`Experiment`, in the steps the docs' "what a run builds" names:
    the run's length, the robot, the scene and its port, the trajectory, the controller, the plant and its
    feedback, the loop, and the lead-in with the port's path. With ``steps=null`` and a recorded path
    (``trajectory=file``), ``cfg.steps`` is set to the recording's duration over ``dt`` first, so the run's
    saved config says how long it ran.

    ``plant``: the plant in the loop instead of the configured one (``baornn-ros``: the arm on the bus,
    :class:`~baornn_torch.ros.link.RemoteArm`). The configured plant is then the model of that arm: its
    servo law (``plant.feedback=invert``) and its compensation defaults; it holds no start pose and runs no
    fault monitor (the arm's faults are its own)."""
    check_numerics(cfg)
    recorded = run_length(cfg)
    robot = build_robot(cfg)
    scene = build_scene(cfg, robot.kinematics)
    path = build_path(cfg, scene, recorded)
    controller = build_controller_parts(cfg, robot.kinematics, scene)
    parts = build_plant(cfg, robot, scene, link=plant)
    network = build_loop(cfg, controller, parts, scene)
    lead_in, port, reference = build_lead_in(cfg, path, scene, parts)
    home = robot.home.expand(int(cfg.trials), -1).clone()
    return Experiment(robot.kinematics, network, home, reference, path.start, scene.rcm_point, lead_in, port)


def run_length(cfg: DictConfig):
    """The run's steps and trials, checked; ``steps=null`` takes a recording's duration → the recorded
    path (``trajectory=file``, read and checked here, since its duration sets the length), or None."""
    recorded = recorded_path(cfg) if cfg.trajectory.kind == "file" else None
    if cfg.steps is None:
        require(recorded is not None, ConfigError, "steps=null takes the run's length from a recording: it needs trajectory=file")
        cfg.steps = max(1, round(recorded.recording.duration / cfg.dt))
    if recorded is not None:
        recorded.span = int(cfg.steps) * cfg.dt  # step k is k·dt seconds into the recording
    require(int(cfg.steps) >= 1, ConfigError, f"steps must be >= 1, got {cfg.steps}")
    require(int(cfg.trials) >= 1, ConfigError, f"trials must be >= 1, got {cfg.trials}")
    return recorded


def build_robot(cfg: DictConfig) -> Robot:
    """Step 1, the robot: the arm's kinematics with the tool (``robot``, ``scene.tip_length``) and the home
    pose (``scene.home`` where given, else ``robot.home``), inside the joint limits."""
    tip_length = cfg.scene.tip_length
    require(math.isfinite(tip_length) and tip_length > 0, ConfigError, f"scene.tip_length must be a finite length > 0 m, got {tip_length}")
    kinematics = experiment_kinematics(cfg)
    require(
        cfg.dt is None or bool(torch.isfinite(kinematics.velocity_limit).all()),
        ConfigError,
        f"{robot_model(cfg.robot)} gives no joint velocity limits (an MJCF has none) and dt={cfg.dt} enforces them: "
        f"give robot.velocity_limit=[...] (rad/s, one per joint, {kinematics.n_joints} values)",
    )
    home_values = finite_vector("home pose", cfg.scene.home if cfg.scene.home is not None else cfg.robot.home, size=None)
    require(
        len(home_values) == kinematics.n_joints,
        ConfigError,
        f"home pose has {len(home_values)} joints, {cfg.robot.name} has {kinematics.n_joints}",
    )
    home = torch.tensor(home_values, **_numerics(cfg))
    require(
        bool(kinematics.within_limits(home[None])[0]),
        ConfigError,
        f"home pose {home_values} is outside the joint limits [{kinematics.lower.tolist()}, {kinematics.upper.tolist()}]",
    )
    return Robot(kinematics, home)


def build_scene(cfg: DictConfig, kinematics: Kinematics) -> Scene:
    """Step 2, the scene and its port: P_rcm and the incision, the port's motion (``scene.port_motion``),
    the frame the path is given in, and the keep-out zones (avoided, or only measured)."""
    scene = cfg.scene
    radius = scene.incision_radius
    require(math.isfinite(radius) and radius > 0, ConfigError, f"scene.incision_radius must be a finite radius > 0 m, got {radius}")
    rcm_point = torch.tensor(finite_vector("scene.rcm_point", scene.rcm_point), **_numerics(cfg))
    motion = _port_motion(scene)
    require(
        not motion.moves or cfg.dt is not None,
        ConfigError,
        f"scene.port_motion.kind={motion.kind} moves the port in seconds: set dt (seconds per control step), e.g. dt=0.01",
    )
    require(scene.path_frame in PATH_FRAMES, ConfigError, f"scene.path_frame must be one of {list(PATH_FRAMES)}, got {scene.path_frame!r}")
    keep_out = _keep_out(cfg, kinematics)
    mode = scene.get("keep_out_mode", "avoid")
    require(mode in KEEP_OUT_MODES, ConfigError, f"scene.keep_out_mode must be one of {list(KEEP_OUT_MODES)}, got {mode!r}")
    avoided = keep_out if mode == "avoid" else None  # measure: the zones are only measured (an ablation)
    return Scene(rcm_point, float(radius), motion, keep_out, avoided)


def trajectory_params(traj_cfg) -> dict:
    """The keyword arguments of the built-in path ``trajectory.kind`` from its config group."""
    if traj_cfg.kind == "circle":
        return dict(
            center_offset=tuple(traj_cfg.center_offset),
            radius=traj_cfg.radius,
            axis_a=tuple(traj_cfg.axis_a),
            axis_b=tuple(traj_cfg.axis_b),
        )
    if traj_cfg.kind == "line":
        return dict(start_offset=tuple(traj_cfg.start_offset), end_offset=tuple(traj_cfg.end_offset))
    if traj_cfg.kind == "spiral":
        return dict(
            radius=traj_cfg.radius,
            turns=traj_cfg.turns,
            depth_start=traj_cfg.depth_start,
            depth_end=traj_cfg.depth_end,
            axis_a=tuple(traj_cfg.axis_a),
            axis_b=tuple(traj_cfg.axis_b),
        )
    if traj_cfg.kind == "hold":
        return dict(offset=tuple(traj_cfg.offset))
    return {}


def build_path(cfg: DictConfig, scene: Scene, recorded=None) -> TipPath:
    """Step 3, the trajectory: the recording (``trajectory=file``) or the built-in path, sampled at the
    control steps for every trial, and its start x_r(0). A spiral deeper than the tool is refused."""
    traj_cfg = cfg.trajectory
    trajectory = recorded if recorded is not None else make_trajectory(traj_cfg.kind, **trajectory_params(traj_cfg))
    if isinstance(trajectory, Spiral):
        tip_length = cfg.scene.tip_length
        require(
            trajectory.farthest() < tip_length,
            ConfigError,
            f"trajectory: the spiral reaches {trajectory.farthest():.4g} m from the port (depth up to "
            f"{max(trajectory.depth_start, trajectory.depth_end):g} m, radius {trajectory.radius:g} m), beyond the tool "
            f"(scene.tip_length {tip_length:g} m): the tip could not get there through the incision",
        )
    steps, trials = int(cfg.steps), int(cfg.trials)
    reference = trajectory.reference(scene.rcm_point, steps).unsqueeze(1).expand(-1, trials, 3).contiguous()
    return TipPath(trajectory, reference, trajectory.start(scene.rcm_point))


def build_controller_parts(cfg: DictConfig, kinematics: Kinematics, scene: Scene) -> ControllerParts:
    """Step 4, the controller (``controller``, compiled as ``kinematics.compile`` and ``compile_tick`` ask),
    the settling cell and its options (``settle``), and adaptive Λ (``controller.rcm_weight_schedule``)."""
    controller = cfg.controller
    require(
        math.isfinite(controller.rcm_weight) and controller.rcm_weight >= 0,
        ConfigError,
        f"controller.rcm_weight (Λ) must be finite and >= 0, got {controller.rcm_weight}",
    )
    seed = int(cfg.seed)
    cell = build_controller(
        controller, kinematics, scene.rcm_point, seed=seed, keep_out=scene.avoided, incision_radius=scene.incision_radius
    )
    if cfg.kinematics.compile or cfg.kinematics.get("compile_tick"):
        use_compile_cache(cfg.kinematics.get("compile_cache"))
    if cfg.kinematics.compile:
        cell.compile()
    if cfg.kinematics.get("compile_tick"):
        require(
            hasattr(cell, "compile_tick"),
            ConfigError,
            f"kinematics.compile_tick=true compiles a controller's tick (BAORNN's, BAORNN+'s, rcm_jacobian's, jmpi's); controller={controller.name} has none: set kinematics.compile_tick=false",
        )
        cell.compile_tick(int(controller.iterations_per_step), package=tick_packages(cfg))
    settle = cfg.settle
    settle_cell = presets.settling(
        kinematics, scene.rcm_point, rcm_weight=settle.rcm_weight, pairs=settle.pairs, seed=seed + 10_000, keep_out=scene.avoided
    )
    options = SettleOptions(
        tracking_tolerance=settle.tracking_tolerance,
        rcm_tolerance=settle.rcm_tolerance,
        max_iterations=settle.max_iterations,
        check_every=settle.check_every,
        seed=seed,
        cache=settle.get("cache") or None,  # None: $BAORNN_SETTLE_CACHE if set (rollout.settle)
    )
    return ControllerParts(cell, settle_cell, options, _rcm_schedule(cfg, cell, scene.incision_radius))


def _rcm_schedule(cfg: DictConfig, cell, incision_radius: float) -> RCMWeightSchedule | None:
    """Adaptive Λ (``controller.rcm_weight_schedule=adaptive``), its start set on the cell; None: constant."""
    controller = cfg.controller
    require(
        controller.rcm_weight_schedule in ("constant", "adaptive"),
        ConfigError,
        f"controller.rcm_weight_schedule must be constant or adaptive, got {controller.rcm_weight_schedule!r}",
    )
    if controller.rcm_weight_schedule != "adaptive":
        return None
    initial = min(max(float(controller.rcm_weight), controller.rcm_weight_min), controller.rcm_weight_max)
    schedule = RCMWeightSchedule(incision_radius, initial=initial, minimum=controller.rcm_weight_min, maximum=controller.rcm_weight_max)
    require(cell.adapts_rcm_weight, ConfigError, "adaptive Λ (rcm_weight_schedule=adaptive) needs a BAORNN-family controller")
    cell.set_rcm_weight(torch.full((int(cfg.trials),), initial, **_numerics(cfg)))
    return schedule


def build_plant(cfg: DictConfig, robot: Robot, scene: Scene, link=None) -> PlantParts:
    """Step 5, the plant and its feedback: the configured plant (``plant.name``; None for the exact
    kinematic one), or the arm on a bus ``link`` with the configured plant as its model; the fault monitor
    (``plant.monitor``, not for a link); and how the measurement closes the loop (``plant.feedback``)."""
    plant_cfg, kinematics = cfg.plant, robot.kinematics
    model = make_plant(
        plant_cfg.name,
        kinematics=kinematics,
        urdf=robot_model(cfg.robot),
        end_frame=plant_cfg.end_frame or kinematics.end_link,
        rcm_point=scene.rcm_point,
        incision_radius=scene.incision_radius,
        dt=cfg.dt,
        model=plant_cfg.model,
        timestep=plant_cfg.timestep,
        tool_mass=plant_cfg.tool_mass,
        payload_error=plant_cfg.payload_error,
        kp=plant_cfg.kp,
        kd=plant_cfg.kd,
        ki=plant_cfg.ki,
        torque_limit=plant_cfg.torque_limit,
        sensor_noise=plant_cfg.sensor_noise,
        latency_cycles=plant_cfg.latency_cycles,
        seed=int(cfg.seed),
        contacts=bool(plant_cfg.contacts),
        faults=_faults(plant_cfg),
        servo=plant_cfg.get("servo", "auto"),
        joint_map=_plain(plant_cfg.get("joint_map")),
        home=robot.home.tolist(),
    )
    plant = link if link is not None else model
    monitor = None
    if plant is not None:
        require(
            math.isfinite(plant_cfg.hold_s) and plant_cfg.hold_s >= 0, ConfigError, f"plant.hold_s must be >= 0 s, got {plant_cfg.hold_s!r}"
        )
        watch = plant_cfg.get("monitor") or {}
        if watch.get("enabled", True) and link is None:
            monitor = FaultMonitor(plant, **{key: value for key, value in watch.items() if key != "enabled"})
    compensation, servo_law = _feedback(cfg, plant, model)
    return PlantParts(plant, model, monitor, compensation, servo_law)


def _feedback(cfg: DictConfig, plant, model) -> tuple[ServoCompensation | None, object | None]:
    """``plant.feedback`` → (the servo compensation, the servo law to invert), each None where not used."""
    plant_cfg = cfg.plant
    require(plant_cfg.feedback in FEEDBACK, ConfigError, f"plant.feedback must be one of {list(FEEDBACK)}, got {plant_cfg.feedback!r}")
    compensation = None
    if plant is not None and plant_cfg.feedback != "none":
        tau, window = (model or plant).compensation_defaults
        tau = tau if plant_cfg.compensation_tau is None else plant_cfg.compensation_tau
        window = window if plant_cfg.compensation_window_s is None else plant_cfg.compensation_window_s
        compensation = ServoCompensation.for_period(cfg.dt, tau, window, plant_cfg.latency_cycles, plant_cfg.compensation_max_offset)
    servo_law = None
    if plant is not None and plant_cfg.feedback == "invert":  # each command the servo law's inverse of the pose wanted
        require(
            model is not None,
            ConfigError,
            "plant.feedback=invert inverts a model of the arm's servo: give one (plant=mujoco) or close the loop with "
            "plant.feedback=compensate",
        )
        servo_law = model.servo_law()
    return compensation, servo_law


def build_loop(cfg: DictConfig, controller: ControllerParts, parts: PlantParts, scene: Scene) -> UnrolledNetwork:
    """Step 6, the loop: the controller unrolled over the control steps (``controller.iterations_per_step``),
    with the safety monitor (``safety``), closed around the plant where there is one."""
    safety = cfg.safety
    monitor = SafetyMonitor(
        scene.incision_radius,
        safety.on_violation,
        safety.limit_margin,
        safety.lost_tracking,
        safety.divergence_rad,
        safety.divergence_periods,
        safety.get("on_divergence", "warn"),  # a run saved before the stop existed ran on
    )
    plant_cfg, plant = cfg.plant, parts.plant
    local = plant is not None and plant is parts.model  # the configured plant itself, not an arm on a bus
    network = UnrolledNetwork(
        controller.cell,
        cfg.controller.iterations_per_step,
        settle_cell=controller.settle_cell,
        settle_options=controller.settle_options,
        dt=cfg.dt,
        rcm_schedule=controller.rcm_schedule,
        safety=monitor,
        plant=plant,
        rebase=plant_cfg.feedback == "rebase",
        compensation=parts.compensation,
        hold_steps=round(plant_cfg.hold_s / cfg.dt) if local else 0,
        command_margin=plant_cfg.command_margin,
        keep_out=scene.keep_out,
        monitor=parts.monitor,
        servo_law=parts.servo_law,
    )
    if network.closed_loop is not None and cfg.kinematics.get("compile_tick"):  # its FK checks (a few each step) too
        network.closed_loop.tool_points = compiled_tool_points(cfg, controller.cell.kinematics)
    return network


def compiled_tool_points(cfg: DictConfig, kinematics: Kinematics):
    """The closed loop's FK check (flange and tip) compiled as the tick is: ahead of time
    (``kinematics.tick_package``, in the compile cache's packages) or by ``torch.compile``."""
    folder = tick_packages(cfg)
    if folder is not None:
        return PackagedGraph(kinematics.tool_points, kinematics, "tool_points", folder, dict(TICK_INDUCTOR_OPTIONS))
    return torch.compile(kinematics.tool_points, fullgraph=True, dynamic=False)


def tick_packages(cfg: DictConfig) -> Path | None:
    """Where the pieces compiled ahead of time are stored (``kinematics.tick_package``): the compile cache's
    ``packages`` folder (None without)."""
    return use_compile_cache(None) / PACKAGES if cfg.kinematics.get("tick_package") else None


def build_lead_in(
    cfg: DictConfig, path: TipPath, scene: Scene, parts: PlantParts
) -> tuple[torch.Tensor | None, PortPath | None, torch.Tensor]:
    """Step 7, the lead-in and the port's path → (the lead-in's points (L, B, 3) or None, the port's path
    or None, the reference). The arm starts in motion along ``controller.lead_in_steps`` points before the
    path (at least ``plant.lead_in_s`` on a physics plant); a moving port is sampled at the steps and the
    lead-in, and a path in the body frame (``scene.path_frame=body``) moves with it."""
    controller, plant_cfg = cfg.controller, cfg.plant
    lead_steps = int(controller.lead_in_steps)
    require(lead_steps >= 0, ConfigError, f"controller.lead_in_steps must be >= 0, got {lead_steps}")
    if parts.plant is not None:
        # a servo lags a command that starts at full speed from rest: every controller gets a lead-in of
        # at least plant.lead_in_s on a physics plant
        require(
            math.isfinite(plant_cfg.lead_in_s) and plant_cfg.lead_in_s >= 0,
            ConfigError,
            f"plant.lead_in_s must be >= 0 s, got {plant_cfg.lead_in_s!r}",
        )
        lead_steps = max(lead_steps, round(plant_cfg.lead_in_s / cfg.dt))
    require(
        controller.lead_in_profile in LEAD_IN_PROFILES,
        ConfigError,
        f"controller.lead_in_profile must be one of {list(LEAD_IN_PROFILES)}, got {controller.lead_in_profile!r}",
    )
    steps, trials, rcm_point = int(cfg.steps), int(cfg.trials), scene.rcm_point
    reference, lead_in, port = path.reference, None, None
    if lead_steps:
        lead_in = path.trajectory.lead_in(rcm_point, steps, lead_steps, controller.lead_in_profile)
        lead_in = lead_in.unsqueeze(1).expand(-1, trials, 3).contiguous()
    if scene.motion.moves:
        port = port_path(rcm_point, scene.motion, steps, cfg.dt, trials, lead_steps)
        if cfg.scene.path_frame == "body":  # the tissue under the port moves with it, and the path with the tissue
            reference = reference + (port.steps - rcm_point)
            lead_in = None if lead_in is None else lead_in + (port.lead_in - rcm_point)
    return lead_in, port, reference


def _plain(value):
    """A config value as plain Python (lists and mappings), None as None."""
    return OmegaConf.to_container(value, resolve=True) if OmegaConf.is_config(value) else value


def _faults(plant_cfg) -> list | None:
    """``plant.faults`` as plain mappings (a run saved before faults existed has none)."""
    faults = plant_cfg.get("faults")
    return None if faults is None else list(_plain(faults))


def _port_motion(scene) -> PortMotion:
    """``scene.port_motion`` (a run saved before the port could move has none: it stands still)."""
    motion = OmegaConf.to_container(scene.get("port_motion") or {}, resolve=True)
    if motion.get("direction") is not None:
        motion["direction"] = tuple(motion["direction"])
    return PortMotion(**motion)


def preflight(cfg: DictConfig, experiment: Experiment) -> dict | None:
    """The pre-flight feasibility check (``feasibility.check``) → its record for metrics.json, None when off.

    Every point the run commands is checked: the lead-in's, the start x_r(0) and the recorded steps' (one
    trial's: the reference is the same for all). With ``warn``, an infeasible path is reported on stderr and run.
    """
    check = cfg.feasibility.check
    require(check in FEASIBILITY_CHECKS, ConfigError, f"feasibility.check must be one of {list(FEASIBILITY_CHECKS)}, got {check!r}")
    if check == "off":
        return None
    # in the order the arm is sent there: the lead-in (settling goes to its first point), x_r(0), the steps
    path = torch.cat([experiment.start[None], experiment.reference[:, 0]])
    lead_steps = 0
    if experiment.lead_in is not None:
        path, lead_steps = torch.cat([experiment.lead_in[:, 0], path]), experiment.lead_in.shape[0]
    ports = experiment.rcm_point
    if experiment.port is not None:  # one port per point, where the port is when the arm is sent there
        ports = torch.cat([experiment.rcm_point[None], experiment.port.steps[:, 0]])
        if experiment.port.lead_in is not None:
            ports = torch.cat([experiment.port.lead_in[:, 0], ports])
    # the fused product of the same chain: the search's many FK batches at several times pk's speed
    kinematics = experiment.kinematics if cfg.kinematics.backend == "fused" else experiment_kinematics(cfg, backend="fused")
    verdict = check_path(
        kinematics,
        ports,
        path,
        experiment.home[0],
        lead_steps=lead_steps,
        keep_out=experiment.network.keep_out,
        spacing=cfg.feasibility.spacing,
        refine_margin=cfg.feasibility.refine_margin,
        options=ReachOptions.from_config(cfg.feasibility.search),
    )
    record = verdict.record(check)
    if cfg.dt is not None and verdict.sampled is not None:
        too_fast = _too_fast(kinematics, ports, path, verdict, cfg.dt, lead_steps)
        if too_fast is not None:
            record["too_fast"] = too_fast
            print(
                f"baornn: warning: step {too_fast['step']}: the path needs joint {too_fast['joint']} at {too_fast['needed_rad_s']:.3g} rad/s, "
                f"above its θ̇_max {too_fast['limit_rad_s']:.3g} rad/s (the least-norm motion that keeps the tool through the port; "
                f"{too_fast['points']} sampled point(s) over): the arm will fall behind the path there",
                file=sys.stderr,
            )
    if verdict.fixture is not None:
        print(
            f"baornn: warning: {verdict.fixture_reason()} (a virtual fixture: the tool keeps out, the tracking gives way)", file=sys.stderr
        )
    if not verdict.feasible:
        record["reason"] = verdict.reason()
        if check == "warn":
            print(f"baornn: warning: {record['reason']} (feasibility.check=warn: running it anyway)", file=sys.stderr)
    return record


def _too_fast(kinematics, ports, path, verdict, dt: float, lead_steps: int) -> dict | None:
    """The first sampled point of the recorded steps whose least-norm joint motion exceeds a joint's θ̇_max
    (:func:`~baornn_torch.planning.feasibility.joint_speeds`), or None."""
    from .planning.feasibility import joint_speeds

    speeds = joint_speeds(kinematics, path, ports, verdict.sampled, verdict.poses, dt)
    limit = kinematics.velocity_limit.double().cpu()
    over = (speeds > limit).any(-1) & (verdict.sampled > lead_steps)
    if not bool(over.any()):
        return None
    i = int(over.nonzero()[0])
    ratio = speeds[i] / limit
    joint = int(ratio.nan_to_num(0.0).argmax())
    return {
        "step": int(verdict.sampled[i]) - lead_steps - 1,
        "joint": joint + 1,
        "needed_rad_s": float(speeds[i, joint]),
        "limit_rad_s": float(limit[joint]),
        "points": int(over.sum()),
    }


def _keep_out(cfg, kinematics):
    """The scene's keep-out zones (None without any), the links thick as ``robot.link_radii`` say and the
    tool as ``scene.tool_radius``."""
    scene = cfg.scene
    if not scene.keep_out:
        return None
    from .keepout import KeepOut, make_zone

    zones, names, fixtures = [], [], []
    for i, zone in enumerate(scene.keep_out):
        params = {"margin": zone.margin}
        if zone.include_tool is not None:
            params["include_tool"] = zone.include_tool
        if zone.kind == "sphere":
            require(zone.center is not None and zone.radius is not None, ConfigError, "a sphere keep-out zone needs center and radius")
            params.update(center=tuple(zone.center), radius=zone.radius)
        elif zone.kind == "halfspace":
            require(zone.point is not None and zone.normal is not None, ConfigError, "a halfspace keep-out zone needs point and normal")
            params.update(point=tuple(zone.point), normal=tuple(zone.normal))
        elif zone.kind == "capsule":
            require(
                zone.start is not None and zone.end is not None and zone.radius is not None,
                ConfigError,
                "a capsule keep-out zone needs start, end and radius",
            )
            params.update(start=tuple(zone.start), end=tuple(zone.end), radius=zone.radius)
        zones.append(make_zone(zone.kind, **params))
        names.append(zone.get("name") or f"{zone.kind} #{i}")
        fixtures.append(bool(zone.get("fixture", False)))
    links = cfg.robot.get("link_radii")
    m = kinematics.n_joints
    if links is not None:
        links = finite_vector("robot.link_radii", links, size=None)
        require(
            len(links) == m,
            ConfigError,
            f"robot.link_radii has {len(links)} radii, {cfg.robot.name} has {m} links (one per joint): give {m}",
        )
    tool = float(scene.get("tool_radius", 0.0))
    require(math.isfinite(tool) and tool >= 0, ConfigError, f"scene.tool_radius must be >= 0 m, got {tool!r}")
    return KeepOut(zones, weight=scene.keep_out_weight, radii=[*(links or [0.0] * m), tool], names=names, fixtures=fixtures)

"""Structured-config schemas (dataclasses) registered in Hydra's ConfigStore.

The YAML files in ``conf/`` fill these in; Hydra refuses a wrong type or an unknown key with its own
clear message. The override names documented on the command-line page (docs/cli.md) (``controller.rcm_weight``, ``steps``,
``scene.rcm_point`` ...) are this module's field names: a stable public interface.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING


@dataclass
class RobotConfig:
    """``robot=``: the arm (URDF, flange link, tool axis, home pose, link radii)."""

    name: str = MISSING
    urdf: str | None = None  # path, relative to the project root or the working directory
    mjcf: str | None = None  # a MuJoCo model instead of the URDF: the kinematics, and plant=mujoco's model by default
    end_link: str | None = None  # default: the URDF's last link (with mjcf: a body or site of it)
    velocity_limit: list[float] | None = None  # [rad/s] per joint; default: the URDF's (an MJCF has none)
    tool_axis: list[float] = field(default_factory=lambda: [0.0, 0.0, 1.0])  # tool direction, flange frame
    home: list[float] = MISSING  # the robot's home pose [rad]
    # each link as a capsule about its segment joint-to-joint (P_1→P_2, …, P_m→flange) [m]: m radii; None: lines
    link_radii: list[float] | None = None


@dataclass
class KeepOutConfig:
    """One keep-out zone of ``scene.keep_out``: a sphere, a half-space or a capsule."""

    kind: str = "sphere"  # sphere | halfspace | capsule
    name: str | None = None  # what it is (an instrument, a vessel): named in messages
    center: list[float] | None = None  # sphere centre [m]
    radius: float | None = None  # sphere or capsule radius [m]
    start: list[float] | None = None  # capsule: its segment's two ends [m]
    end: list[float] | None = None
    point: list[float] | None = None  # a point on the half-space's boundary plane [m]
    normal: list[float] | None = None  # normal towards the allowed side
    margin: float = 0.01  # [m]: the (soft) penalty starts this far out, so links stay clear of the zone itself
    include_tool: bool | None = None  # default: spheres and capsules yes, half-spaces no (only the tool may cross a body surface)
    fixture: bool = False  # a virtual fixture: the path may cross it (the pre-flight check warns), the tool must not


@dataclass
class PortMotionConfig:
    """``scene.port_motion``: how P_rcm moves over the run (see :mod:`baornn_torch.scene`)."""

    kind: str = "none"  # none | breathing
    amplitude: float = 0.005  # [m] each side of the rest point
    frequency: float = 0.25  # [Hz] (15 breaths per minute)
    direction: list[float] | None = None  # default: the body surface's normal (vertical)


@dataclass
class SceneConfig:
    """``scene=``: the incision, the tool, the keep-out zones and the port's motion."""

    name: str = "default"
    rcm_point: list[float] = field(default_factory=lambda: [0.55, 0.0, 0.35])  # P_rcm in the base frame [m]
    tip_length: float = 0.30  # tool length L beyond the flange [m]
    incision_radius: float = 0.005  # [m]
    tool_radius: float = 0.004  # [m]: the instrument's shaft (8 mm) as a capsule against the keep-out zones
    home: list[float] | None = None  # home pose override [rad]; default: the robot's home
    keep_out: list[KeepOutConfig] = field(default_factory=list)  # zones the arm's links must avoid
    keep_out_weight: float = 100.0  # weight of the squared penetration in g
    keep_out_mode: str = "avoid"  # avoid: the zones enter g (BAORNN family) and settling | measure: only measured
    port_motion: PortMotionConfig = field(default_factory=PortMotionConfig)
    path_frame: str = "body"  # body: the path moves with the tissue under the port | base: fixed in the base frame


@dataclass
class TrajectoryConfig:
    """``trajectory=``: the reference path, relative to P_rcm (circle, line, spiral, hold, or a recording: file)."""

    kind: str = "circle"  # circle | line | spiral | hold | file
    # circle (eq. 27): centre relative to P_rcm, radius, plane axes
    center_offset: list[float] = field(default_factory=lambda: [0.0, 0.0, -0.10])
    radius: float = 0.03
    axis_a: list[float] = field(default_factory=lambda: [1.0, 0.0, 0.0])
    axis_b: list[float] = field(default_factory=lambda: [0.0, 1.0, 0.0])
    # line (section 4.1): end points relative to P_rcm
    start_offset: list[float] = field(default_factory=lambda: [-0.04, -0.03, -0.10])
    end_offset: list[float] = field(default_factory=lambda: [0.04, 0.03, -0.10])
    # spiral: a helix of ``radius`` about the port's axis (n = axis_a × axis_b, out of the body), ``turns``
    # turns, from depth_start to depth_end below the port
    turns: float = 3.0
    depth_start: float = 0.06
    depth_end: float = 0.12
    # hold: a static target relative to P_rcm; file: a shift [m] added to the recorded points (after rotation)
    offset: list[float] = field(default_factory=lambda: [0.0, 0.0, -0.10])
    # file: a recorded path (.csv, .txt, .npy, .npz), resampled onto the run's clock by a cubic spline
    path: str | None = None
    columns: list[Any] | None = None  # the x, y, z columns (indices from 0, or header names); default: see trajectory=file
    time_column: Any = None  # the time column [s] (index or name); None: trajectory.rate
    rate: float | None = None  # [Hz] where the file has no time column
    units: str = "m"  # m | mm, the points' unit
    frame: str = "port"  # port: offsets from P_rcm | base: points in the robot's base frame
    rotation: list[list[float]] | None = None  # 3×3, applied to the points before the offset (a recording in another frame)
    smooth: float | None = None  # a zero-phase low-pass cut-off [Hz] for a noisy recording; None: as recorded


@dataclass
class ControllerConfig:
    """``controller=``: the controller and its switches (the BAORNN family, the Jacobian baselines, the QP peer)."""

    name: str = "baornn"  # baornn | baornn_plus | jmpi | rcm_jacobian | qp_vfi
    rcm_weight: float = 0.0  # Λ of eq. 14
    iterations_per_step: int = 20  # K
    # BAORNN family
    antenna_gain: float = 1.0  # c_λ
    step_gain: float = 1.0  # c_δ
    pairs: int = 1  # antenna pairs per iteration (1 = the paper)
    adaptive_step: bool = False
    step_expand: float = 1.5
    step_shrink: float = 0.85
    scale_min: float = 1e-6
    scale_max: float = 4.0
    insertion_weight: float = 10.0
    rng: str = "generator"  # generator | counter (a hash-based stream drawn inside a compiled graph)
    predictive: bool = False  # BAORNN+: extrapolate the joint motion at each new control step
    self_motion_filter: bool = False  # extrapolate only its task-relevant part (g's flat directions dropped)
    zone_self_motion: bool = False  # add the self-motion that keeps the links clear of keep-out zones (ZoneSelfMotion)
    model_robot: bool = False  # offer the tool's local linear model's minimiser to the if-gate each control step (ModelRobotStep)
    shaped_antennae: bool = False  # draw antenna directions shaped by g's probed curvature (H^-1/2)
    lead_in_steps: int = 0  # unrecorded control steps on the path just before its start (arm starts in motion)
    lead_in_profile: str = "ramp"  # ramp (accelerate smoothly from rest) | constant (full path speed at once)
    limit_avoidance: float = 0.0  # τ: among steps within τ of the best improvement, the one clear of the limit bands
    limit_band: float = 0.85  # a joint's outer band starts this fraction of its half-range from the centre
    rcm_weight_schedule: str = "constant"  # constant | adaptive (Λ per trial from d⊥; see RCMWeightSchedule)
    rcm_weight_min: float = 0.5  # adaptive Λ bounds
    rcm_weight_max: float = 100.0
    # Jacobian baselines and the QP peer
    gain: float = 1.0  # task-error gain per iteration
    damping: float = 1e-4  # damped least squares λ² (the QP's μ ‖Δθ‖²)
    # qp_vfi, the constrained peer: the RCM task's weight beside the tip's, the hard bound on d⊥ [m] (None:
    # 0.2 × scene.incision_radius), each VFI's gain η per control step in (0, 1], the QP solver and its tolerance
    rcm_task_weight: float = 1.0
    incision_bound: float | None = None
    incision_gain: float = 0.5
    zone_gain: float = 0.5
    joint_gain: float = 0.5
    solver: str = "daqp"  # daqp | proxsuite | osqp
    solver_tolerance: float = 1e-9


@dataclass
class KinematicsConfig:
    """``kinematics.*``: the FK backend and compilation."""

    backend: str = "pk"  # pk | fused
    compile: bool = False  # torch.compile the cell step (fullgraph)
    compile_tick: bool = False  # torch.compile the control tick (per-step layer and K iterations, one graph) and the loop's FK checks
    # where compiled graphs are stored and loaded from the next time (None: TORCHINDUCTOR_CACHE_DIR, else
    # Inductor's default in the system's temporary folder)
    compile_cache: str | None = None
    # (torch.compile traces the tick again at each start, for seconds, before it finds its stored graphs)
    tick_package: bool = False  # compile_tick ahead of time (torch.export, AOTInductor), stored in compile_cache: loaded without tracing


@dataclass
class SettleConfig:
    """``settle.*``: the insertion phase that finds a valid start before a run."""

    tracking_tolerance: float = 5e-5  # [m]
    rcm_tolerance: float = 5e-5  # [m]
    max_iterations: int = 30000
    check_every: int = 200
    rcm_weight: float = 2.5  # Λ while inserting, whatever the experiment's Λ
    pairs: int = 8
    # a stored start is found again only by a settling of the same cell, poses, target, options, code and machine
    cache: str | None = None  # folder of settled starts: the same bits without the search (None: $BAORNN_SETTLE_CACHE if set, else off)


@dataclass
class SafetyConfig:
    """``safety.*``: what the run does on an incision violation, a joint near its limit, lost tracking or a fault."""

    on_violation: str = "warn"  # hold | warn | stop, on d⊥ above the incision radius
    limit_margin: float = 0.035  # rad from a joint limit that counts as limit proximity
    lost_tracking: float = 0.005  # m of tracking error that counts as lost tracking
    # with a plant: a joint this far [rad] from the command it should have reached, for this many control
    # periods in a row, is a divergence (the arm does not follow), handled like an incision violation
    divergence_rad: float = 0.1
    divergence_periods: int = 5
    on_divergence: str = "stop"  # with a plant: stop (results kept) on a divergence or d⊥ > 2 × incision radius | warn


@dataclass
class FaultMonitorConfig:
    """The fault monitor (``plant.monitor``): each reading against the servo model's prediction; see plant.monitor."""

    enabled: bool = True
    sigmas: float = 6.0  # a joint's reading is flagged beyond sigmas × plant.sensor_noise + floor (+ the model's drift)
    floor: float = 1e-6  # [rad] above rounding: where the servo's model is right its law is exact
    bias_tau: float = 0.1  # [s] time constant of the residual's slow level (what the servo model leaves out slowly)
    clear_periods: int = 10  # clean readings that end an episode
    lock_periods: int = 3  # readings a flagged joint stands still, the others moving, before it counts as locked


@dataclass
class PlantConfig:
    """``plant=kinematic`` (the arm is where it was commanded) or ``plant=mujoco`` (physics in the loop)."""

    name: str = "kinematic"  # kinematic | mujoco
    model: str | None = None  # MJCF or URDF of the plant; default: robot.mjcf, else the robot's URDF (with its <inertial>s)
    end_frame: str | None = None  # body or site of the plant model at the flange; default: robot.end_link
    servo: str = "auto"  # auto (the model's position actuators, else the project's servo, through its motors if any) | model | project
    joint_map: Any = None  # the model's joint for each robot joint, in order (or a mapping), where names differ; default: by name
    timestep: float = 0.001  # physics step [s]; dt must be a whole multiple of it
    tool_mass: float = 0.2  # [kg], the tool as a rigid rod at the flange
    payload_error: float = 0.0  # [kg] of tool mass the servo's model does not know (the simulated arm has it)
    kp: list[float] = field(default_factory=lambda: [2000.0, 1500.0, 1500.0, 1500.0, 1500.0, 500.0, 500.0])  # [1/s²]
    kd: list[float] | None = None  # [1/s]; default 2√kp (critically damped)
    ki: list[float] | None = None  # [1/s³]; default 0
    torque_limit: list[float] = field(default_factory=lambda: [320.0, 320.0, 176.0, 176.0, 110.0, 40.0, 40.0])  # [N m]
    sensor_noise: float = 0.0  # σ of the encoders [rad]
    latency_cycles: int = 0  # whole control periods between a measurement and its command taking effect
    # how the measured joints close the loop: invert (they drive the servo-error compensation, and each
    # command is the servo law's inverse of the pose wanted: it leads the servo's lag), compensate (the
    # compensation alone), rebase (compensate, and the controller's state is re-based on them each step),
    # none (open-loop replay)
    feedback: str = "invert"
    compensation_window_s: float | None = None  # the compensation's drift span [s] (0: none); None: 0.2 s, none behind a model's servo
    hold_s: float = 1.0  # the arm holds its start pose this long before the run (compensation settles)
    lead_in_s: float = 1.0  # every controller's lead-in lasts at least this long (a servo lags a sudden start)
    compensation_tau: float | None = None  # the compensation's time constant [s] (0 = off); None: 15 ms, 0.1 s behind a model's servo
    compensation_max_offset: float = 0.1  # [rad] per joint: the compensation's level and offset never exceed it
    command_margin: float = 0.01  # [rad]: every command sent stays this far inside the joint limits
    contacts: bool = False  # keep MuJoCo's contacts of the model's collision geometry (the task has none)
    # events to inject, each {kind, at [s], duration [s] (0: to the end), ...}: see plant.faults
    faults: list[Any] = field(default_factory=list)
    monitor: FaultMonitorConfig = field(default_factory=FaultMonitorConfig)


@dataclass
class ReachSearchConfig:
    """The reachability search (``planning.ReachOptions``) shared by the pre-flight check and ``baornn-plan``."""

    starts: int = 16  # starting poses per target (the home pose first): a searched "no" failed from all of them
    iterations: int = 60  # the most search iterations per start (each a model step, then antenna_iterations)
    pairs: int = 8  # antenna pairs of the search cell
    antenna_iterations: int = 0  # BAORNN iterations after each model step (0: the model robot and the if-gate alone)
    proofs: bool = True  # rule pairs out by the S-R-S arm's joint-angle bounds before any search
    retry_starts: int = 48  # more starts for a pair that failed all of them but came within 1 mm of a valid pose
    batch: int = 8192  # the most trials in one FK batch
    seed: int = 0


@dataclass
class FeasibilityConfig:
    """The pre-flight check: is every point of the path reachable through the incision within the joint limits?"""

    check: str = "refuse"  # refuse (exit ≠ 0 naming the first unreachable point) | warn (run on, record it) | off
    spacing: float = 0.002  # [m] of path between checked points
    refine_margin: float = 0.05  # [rad]: next to a sample this close to a joint limit (or unreachable), every step is checked
    search: ReachSearchConfig = field(default_factory=ReachSearchConfig)


@dataclass
class LoggingConfig:
    """``logging.*``: TensorBoard, figures and progress."""

    tensorboard: bool = True
    figures: bool = True
    histogram_every: int = 50  # control steps between TensorBoard histograms
    scalar_every: int = 1  # control steps per TensorBoard scalar window (mean and max over the window)
    progress: bool | None = None  # None: a bar on an interactive console, none under --multirun
    video: bool = False  # with plant=mujoco: a short rendered video of the run (figures/run.gif)
    viewer: bool = False  # write replay.html: the run as a standalone 3D replay (baornn-view RUN --html)
    viewer_frames: int = 250  # frames of that page, spread over the run


@dataclass
class Config:
    """The ``baornn`` app's whole config (conf/config.yaml), validated against these schemas."""

    robot: RobotConfig = MISSING
    scene: SceneConfig = MISSING
    trajectory: TrajectoryConfig = MISSING
    controller: ControllerConfig = MISSING
    kinematics: KinematicsConfig = field(default_factory=KinematicsConfig)
    settle: SettleConfig = field(default_factory=SettleConfig)
    logging: LoggingConfig = field(default_factory=LoggingConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    plant: PlantConfig = field(default_factory=PlantConfig)
    feasibility: FeasibilityConfig = field(default_factory=FeasibilityConfig)
    dt: float | None = None  # s per control step; set it to enforce joint velocity limits
    checkpoint_every: int = 0  # control steps between checkpoints (0: none)
    resume: str | None = None  # a run directory to resume from its checkpoint
    steps: int | None = 1000  # T control steps over the path; None (trajectory=file): the recording's duration over dt
    trials: int = 1  # B trials in one batch (seeds differ per trial through the generator)
    seed: int = 0
    dtype: str = "float64"  # float32 | float64
    device: str = "cpu"  # cpu | cuda
    experiment_name: str = "default"
    extras: Any = None  # free-form notes carried into metrics.json


@dataclass
class RosConfig:
    """``ros.*``: ``baornn-ros`` and ``baornn-ros-sim`` on a ROS 2 bus (Cyclone DDS): topics, QoS, timing."""

    domain_id: int = 0  # ROS_DOMAIN_ID both sides share (0..232); the DDS configuration: CYCLONEDDS_URI, else loopback only
    joint_names: list[str] | None = None  # the robot's joints as /joint_states names them, in the model's order; None: the model's
    extra_joints: str = "reject"  # reject | ignore: JointState names the robot model does not have (a gripper's)
    state_topic: str = "/joint_states"  # sensor_msgs/msg/JointState, mapped by joint name
    state_qos: str = "default"  # default (reliable, volatile, keep-last 10) | sensor_data (best-effort, keep-last 5)
    command_topic: str = "/forward_position_controller/commands"  # std_msgs/msg/Float64MultiArray, the robot's joint order
    reference: str = "trajectory"  # trajectory (the configured path, a recording too) | topic (streamed on reference_topic)
    reference_topic: str = "/baornn/tip_reference"  # geometry_msgs/msg/PointStamped, with ros.reference=topic
    port: str = "scene"  # scene (scene.rcm_point and scene.port_motion) | topic (streamed on port_topic)
    port_topic: str = "/baornn/rcm_point"  # geometry_msgs/msg/PointStamped, with ros.port=topic
    tip_topic: str = "/baornn/tip"  # PointStamped: the measured tool tip, each tick (sensor_data QoS)
    foot_topic: str = "/baornn/rcm_foot"  # PointStamped: the foot of the perpendicular from P_rcm to the tool, each tick
    status_topic: str = "/diagnostics"  # diagnostic_msgs/msg/DiagnosticArray: d⊥, tracking, safety flags, cycle time
    status_every: int = 10  # ticks between status messages
    frame_id: str = "world"  # the frame of the points the node publishes and expects (the robot's base frame)
    state_timeout: float = 0.1  # [s] no new state this long after the newest and the last command: no command until states return
    start_timeout: float | None = None  # [s] to wait for the first joint state (None: until stopped)
    approach_speed: float = 0.02  # [m/s] of the tip on an approach through the port (its peak: 1.5 ×)
    approach_joint_fraction: float = 0.25  # of θ̇_max: the peak joint speed of an approach in joint space (tool outside the port)
    max_tip_speed: float = 0.05  # [m/s] the fastest the streamed tip reference is followed: a point that jumps is gone after at this speed
    build_only: bool = False  # build the compiled tick (into kinematics.compile_cache) and exit: nothing read or sent
    command_every: int = 1  # the arm's periods (dt) per command: a node slower than the arm commands every n-th, the arm holding it


@dataclass
class SimConfig:
    """``sim.*``: ``baornn-ros-sim``, the project's plant as a ROS 2 robot."""

    start: str = "home"  # home (the scene's home pose) | path_start (settled at the path's start, the tool through the port)
    start_pose: list[float] | None = None  # [rad] per joint: start here instead
    duration_s: float | None = None  # stop after this long (None: until SIGINT or SIGTERM)
    publish_effort: bool = True  # JointState.effort: the period's peak |τ| (a physics plant only)
    lockstep: bool = False  # wait for each period's command before the period ends (a simulator's lockstep; a robot never waits)
    lockstep_timeout: float = 0.5  # [s] the longest wait for a command under lockstep before the last one is held
    record: bool = False  # write sim.npz: per period, its end, the command the arm ran on and whether it was held (the truth a node's account is checked against)


@dataclass
class RosNodeConfig(Config):
    """``baornn-ros`` (conf/ros_node.yaml) and ``baornn-ros-sim`` (conf/ros_sim.yaml): the ``baornn`` config and these."""

    ros: RosConfig = field(default_factory=RosConfig)
    sim: SimConfig = field(default_factory=SimConfig)


@dataclass
class GridConfig:
    """A box of targets: n[i] points over size[i] along each axis, centred on ``center``."""

    center: list[float] | None = None  # [m]; default: 10 cm below the port (scene.rcm_point)
    size: list[float] = field(default_factory=lambda: [0.12, 0.12, 0.08])  # full extent per axis [m]
    n: list[int] = field(default_factory=lambda: [5, 5, 3])  # points per axis (75 targets)


@dataclass
class SurfaceConfig:
    """Candidate ports on a disc of the body surface, spread evenly (a sunflower spiral)."""

    center: list[float] | None = None  # [m]; default: the scene's port
    normal: list[float] = field(default_factory=lambda: [0.0, 0.0, 1.0])  # the surface's outward normal
    radius: float = 0.05  # [m]
    n: int = 64  # candidate ports


@dataclass
class PortGradientConfig:
    """``plan=port_gradient``: the port by gradient through the controller's implicit backward, beside the
    best port of a dense grid of the same disc, under the same joint-space cost."""

    # the run whose path and controller define the cost: overrides of conf/config.yaml (robot, scene,
    # dtype and device are the plan's own)
    experiment: list[str] = field(default_factory=lambda: ["controller=rcm_jacobian", "controller.iterations_per_step=3", "steps=100"])
    motion_weight: float = 10.0  # the joint motion's weight beside the limit barrier
    starts: int = 4  # L-BFGS starts, spread over the disc, batched in each rollout
    budget: int = 100  # rollouts the gradient search may use (each start's evaluation is one)
    iterations: int = 50  # L-BFGS iterations at most
    grid: int = 1024  # ports of the comparison grid (0: no grid)
    chunk: int = 256  # ports per batched rollout at most


@dataclass
class PlanTaskConfig:
    """``plan=reach`` (one port, many targets) or ``plan=port`` (many ports, the same targets)."""

    mode: str = "reach"  # reach | port | port_gradient
    # lists of [x, y, z] points take any numbers (a person types 0, not 0.0): checked by planning.sets.point_list
    targets: list[Any] | None = None  # explicit targets [m]; default: the grid
    grid: GridConfig = field(default_factory=GridConfig)
    ports: list[Any] | None = None  # explicit candidate ports [m] (plan=port); default: the surface disc
    surface: SurfaceConfig = field(default_factory=SurfaceConfig)
    search: ReachSearchConfig = field(default_factory=ReachSearchConfig)
    gradient: PortGradientConfig = field(default_factory=PortGradientConfig)


@dataclass
class PlanConfig:
    """``baornn-plan``: the planning app over the same robot, scene, kinematics and device groups."""

    robot: RobotConfig = MISSING
    scene: SceneConfig = MISSING
    plan: PlanTaskConfig = MISSING
    kinematics: KinematicsConfig = field(default_factory=lambda: KinematicsConfig(backend="fused"))
    figures: bool = True
    dtype: str = "float64"  # float32 | float64
    device: str = "cpu"  # cpu | cuda


def register_configs() -> None:
    """Register the schemas, so the YAML files in conf/ are validated against them."""
    cs = ConfigStore.instance()
    cs.store(name="config_schema", node=Config)
    cs.store(group="robot", name="robot_schema", node=RobotConfig)
    cs.store(group="scene", name="scene_schema", node=SceneConfig)
    cs.store(group="trajectory", name="trajectory_schema", node=TrajectoryConfig)
    cs.store(group="controller", name="controller_schema", node=ControllerConfig)
    cs.store(group="plant", name="plant_schema", node=PlantConfig)
    cs.store(name="plan_schema", node=PlanConfig)
    cs.store(name="ros_node_schema", node=RosNodeConfig)
    cs.store(group="ros", name="ros_schema", node=RosConfig)
    cs.store(group="plan", name="plan_task_schema", node=PlanTaskConfig)

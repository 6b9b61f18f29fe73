"""The plant the controller is closed around, behind one small interface.

* :class:`KinematicPlant` (``plant=kinematic``, the default): the arm is where it was commanded. The
  rollout then runs the controller exactly as without a plant.
* :class:`~baornn_torch.plant.mujoco_plant.MuJoCoPlant` (``plant=mujoco``): a MuJoCo physics model of
  the arm and tool with a joint position servo (KUKA's FRI position mode as the public Drake iiwa
  simulation models it), torque limits, noisy encoders and a communication latency.

Each control period the rollout calls :meth:`Plant.measure`, runs the controller from the measured
joints, :meth:`Plant.command` s the result and :meth:`Plant.advance` s the plant by one period.
"""

from __future__ import annotations

import math
import warnings

import torch

from ..errors import ConfigError, ModelError, require
from .command import CommandLimits, CommandPath, ServoCompensation


class Plant:
    """One control period at a time: ``measure()``, ``command(theta)``, ``advance()``.

    Attributes:
        exact: True when the measured joints are exactly the last command (the kinematic plant): the
            controller then keeps its own state instead of re-basing on a measurement.
        lookahead: control periods between a command and the arm reaching it beyond the one period of
            interpolation (the latency); the rollout aims the controller that far along the path.
        name: "kinematic" or "mujoco", as metrics.json reports it.
    """

    exact = False
    lookahead = 0
    name = "plant"
    faults: tuple = ()  # the faults it injects (see plant.faults); none by default
    period = 0  # control periods advanced since reset
    origin: int | None = None  # the period the recorded path started at (set by the loop)

    def reset(self, theta: torch.Tensor) -> None:
        """Start at rest at the joints ``theta`` (B, m)."""
        raise NotImplementedError

    def measure(self) -> torch.Tensor:
        """The joints (B, m) as the controller receives them now (encoder noise included)."""
        raise NotImplementedError

    def command(self, theta: torch.Tensor) -> None:
        """Send the joint command (B, m) for the coming control period."""
        raise NotImplementedError

    def advance(self) -> dict[str, torch.Tensor]:
        """Run one control period → what it recorded: ``theta`` (B, m), the arm's true joints at its end;
        ``torque`` (B, m), the peak |τ| over the period [N m]; ``torque_fraction`` (B,), its largest
        share of a joint's limit; ``servo_lag`` (B, m), the servo's peak |q_d − q| [rad]; and, where the
        servo can saturate, ``saturated`` (B, m) bool, the joints whose torque hit its limit in the period."""
        raise NotImplementedError

    def catch_up(self) -> dict | None:
        """Just before a command is inverted: the arm's periods that closed while it was computed, as
        :meth:`advance` reports them (``periods``, ``in_flight``), or None where the plant's periods wait for
        the loop (every simulated plant)."""
        return None

    def summary(self) -> dict:
        """Figures for metrics.json beyond the stacked records (none for the kinematic plant)."""
        return {}


class KinematicPlant(Plant):
    """The ideal plant: the joints are what was commanded, at once (commanded = measured)."""

    exact = True
    name = "kinematic"

    def __init__(self) -> None:
        self._theta: torch.Tensor | None = None

    def reset(self, theta: torch.Tensor) -> None:
        """Start at ``theta`` (B, m)."""
        self._theta = theta

    def measure(self) -> torch.Tensor:
        """The joints, exactly as last commanded."""
        return self._theta

    def command(self, theta: torch.Tensor) -> None:
        """Take the command: the ideal plant is where it is told to be."""
        self._theta = theta

    def advance(self) -> dict[str, torch.Tensor]:
        """One control period → {"theta": the joints}."""
        return {"theta": self._theta}


PLANTS = ("kinematic", "mujoco")

__all__ = ["PLANTS", "CommandLimits", "CommandPath", "KinematicPlant", "Plant", "ServoCompensation", "make_plant"]


def make_plant(
    name: str,
    *,
    kinematics,
    urdf,
    end_frame: str,
    rcm_point,
    incision_radius: float,
    dt,
    model=None,
    timestep=0.001,
    tool_mass=0.2,
    payload_error=0.0,
    kp=None,
    kd=None,
    ki=None,
    torque_limit=None,
    sensor_noise=0.0,
    latency_cycles=0,
    seed=0,
    contacts=False,
    faults=None,
    servo="auto",
    joint_map=None,
    home=None,
) -> Plant | None:
    """The plant ``name`` for ``kinematics``: None for ``kinematic`` (the rollout's own ideal plant), or a
    :class:`~baornn_torch.plant.mujoco_plant.MuJoCoPlant` built from ``model`` (default: ``urdf``, the
    robot's own model file, a URDF or an MJCF).

    The simulated arm carries ``tool_mass + payload_error`` kg of tool; the servo's own model of it,
    ``tool_mass``. ``contacts``: keep MuJoCo's contacts between the model's collision geometry (off: the
    task has no contact, see :func:`~baornn_torch.plant.model.build_arm_model`). ``faults``: ``plant.faults``,
    the events to inject (:mod:`~baornn_torch.plant.faults`); refused on the kinematic plant. ``servo``
    and ``joint_map``: ``plant.servo`` and ``plant.joint_map`` (see :class:`~baornn_torch.plant.model.Drive`);
    ``home``: the pose a model servo's law is read at (its inertia there)."""
    require(name in PLANTS, ConfigError, f"plant.name must be one of {list(PLANTS)}, got {name!r}")
    if name == "kinematic":
        require(
            not faults,
            ConfigError,
            "plant.faults need a physics plant (plant=mujoco): the kinematic plant has no servo, encoder or brake to fail",
        )
        return None
    from .faults import parse_faults
    from .model import TOOL_BODY, build_arm_model
    from .mujoco_plant import IIWA14_POSITION_GAINS, IIWA14_TORQUE_LIMITS, MuJoCoPlant

    require(math.isfinite(timestep) and timestep > 0, ConfigError, f"plant.timestep must be > 0 s, got {timestep!r}")
    require(
        math.isfinite(payload_error) and tool_mass + payload_error > 0,
        ConfigError,
        f"plant.payload_error must leave the simulated tool a mass > 0 kg, got tool_mass {tool_mass!r} + payload_error {payload_error!r}",
    )
    m = kinematics.n_joints
    if kp is None or torque_limit is None:
        require(m == 7, ConfigError, f"plant.kp and plant.torque_limit default to the iiwa 14's 7 joints; give {m} values for this arm")
    if joint_map is not None and not isinstance(joint_map, (dict, list, tuple)):
        raise ConfigError(f"plant.joint_map must be a list (the model's joint for each robot joint) or a mapping, got {joint_map!r}")
    build = lambda mass: build_arm_model(  # noqa: E731
        model or urdf,
        kinematics.joint_names,
        end_frame,
        kinematics.tool_length,
        kinematics.tool_offset.tolist(),
        mass,
        [float(v) for v in rcm_point],
        incision_radius,
        timestep,
        contacts=contacts,
        servo=servo,
        joint_map=joint_map,
    )
    arm = build(tool_mass + payload_error)
    _check_matches(arm, kinematics, model or urdf)
    if payload_error != 0:
        with warnings.catch_warnings():  # the servo's own model: its actuators' lines were said for the arm
            warnings.simplefilter("ignore")
            servo_arm = build(tool_mass)
    else:
        servo_arm = arm
    links = [arm.model.body(i).name for i in range(1, arm.model.nbody) if arm.model.body(i).name != TOOL_BODY]
    injected = parse_faults(faults, m, links)
    like = kinematics.lower
    return MuJoCoPlant(
        arm,
        servo_arm,
        dt,
        IIWA14_POSITION_GAINS if kp is None else kp,
        kd,
        ki,
        IIWA14_TORQUE_LIMITS if torque_limit is None else torque_limit,
        sensor_noise,
        latency_cycles,
        seed,
        dtype=like.dtype,
        device=like.device,
        faults=injected,
        reference_pose=None if home is None else [float(v) for v in home],
    )


def _check_matches(arm, kinematics, path, tolerance: float = 1e-3) -> None:
    """Refuse a plant model whose flange or tool tip is more than ``tolerance`` [m] from where the
    kinematics put it (joints paired wrongly, another arm, a flange elsewhere): MuJoCo's FK against the
    project's at the model's keyframes and 16 seeded poses."""
    import mujoco
    import numpy as np

    data = mujoco.MjData(arm.model)
    gen = torch.Generator().manual_seed(0)
    lower, upper = kinematics.lower.double().cpu(), kinematics.upper.double().cpu()
    poses = lower + (upper - lower) * torch.rand(16, kinematics.n_joints, generator=gen, dtype=torch.float64)
    if arm.keyframes is not None:
        poses = torch.cat([torch.as_tensor(arm.keyframes, dtype=torch.float64), poses])
    flanges, tips = (p.double().cpu().numpy() for p in kinematics.tool_points(poses.to(kinematics.lower)))
    worst = 0.0
    for pose, flange, tip in zip(poses.numpy(), flanges, tips, strict=True):
        data.qpos[arm.qpos] = pose
        mujoco.mj_kinematics(arm.model, data)
        worst = max(
            worst,
            float(np.linalg.norm(data.site_xpos[arm.flange_site] - flange)),
            float(np.linalg.norm(data.site_xpos[arm.tip_site] - tip)),
        )
    if worst > tolerance:
        pairs = ", ".join(f"{robot}→{model}" for robot, model in zip(kinematics.joint_names, arm.joint_names, strict=True))
        raise ModelError(
            f"plant model {path}: its flange or tool tip is up to {worst * 1e3:.3f} mm from the kinematics' (more than "
            f"{tolerance * 1e3:g} mm; joints paired {pairs}); the model, plant.joint_map or plant.end_frame does not match the robot"
        )

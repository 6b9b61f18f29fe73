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

import torch

from ..errors import ConfigError, ModelError, require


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
        share of a joint's limit; ``servo_lag`` (B, m), the servo's peak |q_d − q| [rad]."""
        raise NotImplementedError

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
        self._theta = theta

    def measure(self) -> torch.Tensor:
        return self._theta

    def command(self, theta: torch.Tensor) -> None:
        self._theta = theta

    def advance(self) -> dict[str, torch.Tensor]:
        return {"theta": self._theta}


class ServoCompensation:
    """What the closed loop adds to the controller's pose: the servo's own error, measured and led.

    A position servo misses its command by an error e that drifts slowly along the path: its lag behind
    an accelerating command (it is given the command's velocity, not its acceleration) and, under a
    payload its gravity model does not know, a static sag. Each control step the loop measures the
    error of the command that should have been reached by now, e_k = u_{k−1−n} − q_k (n the latency),
    keeps a level L_k = γ e_k + (1 − γ) L_{k−1} of it (γ = ``gain``; 0: off), measures the level's drift
    S_k = (L_k − L_{k−W}) / W over ``window`` = W steps, and commands

        u_k = p_k + L_k + (1/γ + n) S_k,

    the controller's pose p_k led by the error the servo is making, the level's own lag (1/γ steps for
    a drifting error) and the latency. Measured while building it (one-off runs, default circle,
    dt = 0.01 s, BAORNN+ preset, 0.3 kg payload): the level alone at γ = 0.5 gave 0.054 mm RMS, with the
    drift over 20 steps 0.021 mm, and with the 1 s hold and lead-in (see the rollout) 0.0039 mm, the
    benchmark's row. A trend from consecutive errors instead of a window (Holt's filter) feeds the
    servo's fast response back on itself and diverged at trend gains 0.3 and 1.
    """

    def __init__(self, gain: float = 1.0, latency_cycles: int = 0, window: int = 0) -> None:
        require(0.0 <= gain <= 1.0, ConfigError, f"the servo compensation's gain γ must be in [0, 1], got {gain!r}")
        self.gain, self.latency, self.window = float(gain), int(latency_cycles), int(window)
        self._sent: list[torch.Tensor] = []
        self._level: torch.Tensor | None = None
        self._levels: list[torch.Tensor] = []

    @classmethod
    def for_period(cls, dt: float, tau: float, window_s: float, latency_cycles: int = 0) -> ServoCompensation:
        """The compensation for control period ``dt`` with its level's time constant ``tau`` [s] (0: off;
        γ = 1 − exp(−dt/τ)) and its drift measured over ``window_s`` [s] (0: none)."""
        require(math.isfinite(tau) and tau >= 0 and math.isfinite(window_s) and window_s >= 0, ConfigError,
                f"plant.compensation_tau and plant.compensation_window_s must be >= 0 s, got {tau!r}, {window_s!r}")
        gain = 1 - math.exp(-dt / tau) if tau > 0 else 0.0
        return cls(gain, latency_cycles, round(window_s / dt) if gain > 0 else 0)

    def reset(self, theta: torch.Tensor) -> None:
        self._sent = [theta] * (self.latency + 1)
        self._level = torch.zeros_like(theta)
        self._levels = []

    def __call__(self, pose: torch.Tensor, measured: torch.Tensor) -> torch.Tensor:
        """The command u_k (B, m) for the controller's pose p_k, given this step's measurement q_k."""
        if self.gain > 0:
            error = self._sent[0] - measured  # u_{k-1-n}: the command the arm should have reached by now
            self._level = self.gain * error + (1 - self.gain) * self._level
            command = pose + self._level
            if self.window:
                self._levels = (self._levels + [self._level])[-(self.window + 1):]
                if len(self._levels) > self.window:
                    slope = (self._levels[-1] - self._levels[0]) / self.window
                    command = command + slope * (1 / self.gain + self.latency)
        else:
            command = pose
        self._sent = (self._sent + [command])[-(self.latency + 1):]
        return command


PLANTS = ("kinematic", "mujoco")


def make_plant(name: str, *, kinematics, urdf, end_frame: str, rcm_point, incision_radius: float, dt, model=None, timestep=0.001,
               tool_mass=0.2, payload_error=0.0, kp=None, kd=None, ki=None, torque_limit=None, sensor_noise=0.0, latency_cycles=0,
               seed=0) -> Plant | None:
    """The plant ``name`` for ``kinematics``: None for ``kinematic`` (the rollout's own ideal plant), or a
    :class:`~baornn_torch.plant.mujoco_plant.MuJoCoPlant` built from ``model`` (default: ``urdf``).

    The simulated arm carries ``tool_mass + payload_error`` kg of tool; the servo's own model of it,
    ``tool_mass``."""
    require(name in PLANTS, ConfigError, f"plant.name must be one of {list(PLANTS)}, got {name!r}")
    if name == "kinematic":
        return None
    from .model import build_arm_model
    from .mujoco_plant import IIWA14_POSITION_GAINS, IIWA14_TORQUE_LIMITS, MuJoCoPlant

    require(math.isfinite(timestep) and timestep > 0, ConfigError, f"plant.timestep must be > 0 s, got {timestep!r}")
    require(math.isfinite(payload_error) and tool_mass + payload_error > 0, ConfigError,
            f"plant.payload_error must leave the simulated tool a mass > 0 kg, got tool_mass {tool_mass!r} + payload_error {payload_error!r}")
    m = kinematics.n_joints
    if kp is None or torque_limit is None:
        require(m == 7, ConfigError, f"plant.kp and plant.torque_limit default to the iiwa 14's 7 joints; give {m} values for this arm")
    build = lambda mass: build_arm_model(  # noqa: E731
        model or urdf, kinematics.joint_names, end_frame, kinematics.tool_length, kinematics.tool_offset.tolist(), mass,
        [float(v) for v in rcm_point], incision_radius, timestep)
    arm = build(tool_mass + payload_error)
    _check_matches(arm, kinematics, model or urdf)
    servo = build(tool_mass) if payload_error != 0 else arm
    like = kinematics.lower
    return MuJoCoPlant(arm, servo, dt, IIWA14_POSITION_GAINS if kp is None else kp, kd, ki,
                       IIWA14_TORQUE_LIMITS if torque_limit is None else torque_limit, sensor_noise, latency_cycles, seed,
                       dtype=like.dtype, device=like.device)


def _check_matches(arm, kinematics, path, tolerance: float = 1e-4) -> None:
    """Refuse a plant model whose tool tip is not where the kinematics put it (joints mapped wrongly,
    another arm, a flange elsewhere): MuJoCo's FK against the project's at 16 seeded poses."""
    import mujoco
    import numpy as np

    data = mujoco.MjData(arm.model)
    gen = torch.Generator().manual_seed(0)
    lower, upper = kinematics.lower.double().cpu(), kinematics.upper.double().cpu()
    poses = lower + (upper - lower) * torch.rand(16, kinematics.n_joints, generator=gen, dtype=torch.float64)
    tips = kinematics.tool_points(poses.to(kinematics.lower))[1].double().cpu().numpy()
    worst = 0.0
    for pose, tip in zip(poses.numpy(), tips, strict=True):
        data.qpos[arm.qpos] = pose
        mujoco.mj_kinematics(arm.model, data)
        worst = max(worst, float(np.linalg.norm(data.site_xpos[arm.tip_site] - tip)))
    if worst > tolerance:
        raise ModelError(f"plant model {path}: its tool tip is up to {worst * 1e3:.3f} mm from the kinematics' (joints "
                         f"{', '.join(arm.joint_names)}); the model, its joint mapping or plant.end_frame does not match the robot")

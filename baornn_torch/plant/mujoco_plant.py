"""A MuJoCo physics plant: the arm and tool under a joint position servo, torque limits, encoder noise
and latency.

The servo models KUKA's FRI joint position mode as the public Drake iiwa simulation does: inside the
robot, inverse dynamics of the robot's own model plus PID, commanded once per control period ``dt`` and
interpolated between commands; the physics steps at ``timestep``. Per physics step, with q_d and v_d the
interpolated command (linear between the last two commands; v_d their difference over ``dt``, the
velocity feed-forward) and a = kp (q_d − q) + kd (v_d − q̇) + ki ∫(q_d − q):

    τ = clip(M̂(q) a + ĉ(q, q̇), ±τ_max)

where M̂ and ĉ (Coriolis and gravity) come from the *servo's* model, which may differ from the simulated
arm's (``payload_error`` kg of tool the servo does not know). Torques beyond τ_max saturate and are
counted. Encoders add N(0, σ²) per joint (``sensor_noise``); a command takes effect ``latency_cycles``
whole control periods after the measurement it was computed from. Faults (:mod:`.faults`) act at the
hooks they name: the reading, the command received, each physics step.

:meth:`MuJoCoPlant.state` is everything a resumed run needs to continue bit-identically: each arm's
MuJoCo state (``mj_getState`` with ``mjSTATE_INTEGRATION``), the command queue and the interpolation's
start, the servo's integrators, the noise stream, the clock and the faults' memories.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
import torch

from ..errors import ConfigError, require
from . import Plant
from .model import ArmModel, Drive
from .servo_law import LeadLaw, ServoLaw

#: the iiwa 14 R820's joint torque limits [N m] and the Drake iiwa simulation's position gains [1/s²]
IIWA14_TORQUE_LIMITS = (320.0, 320.0, 176.0, 176.0, 110.0, 40.0, 40.0)
IIWA14_POSITION_GAINS = (2000.0, 1500.0, 1500.0, 1500.0, 1500.0, 500.0, 500.0)


def _gains(name: str, values, m: int) -> np.ndarray:
    array = np.asarray(values, dtype=float)
    require(
        array.shape == (m,) and bool(np.all(np.isfinite(array))) and bool(np.all(array >= 0)),
        ConfigError,
        f"plant.{name} must be {m} finite numbers >= 0 (one per joint), got {list(np.atleast_1d(array))}",
    )
    return array


def _actuator_torque_bound(model, drive) -> np.ndarray:
    """The joint torque (m,) [N m] the drive's actuators can exert: their force range through the gear
    where it is limited, and for a motor its ctrl range through its torque per unit ctrl (∞ where unbounded)."""
    acts = drive.actuators
    force = np.minimum(np.abs(model.actuator_forcerange[acts, 0]), np.abs(model.actuator_forcerange[acts, 1]))
    bound = np.where(model.actuator_forcelimited[acts].astype(bool), force * np.abs(model.actuator_gear[acts, 0]), np.inf)
    if drive.kind == "motor":
        ctrl = np.minimum(np.abs(drive.ctrl_range[:, 0]), np.abs(drive.ctrl_range[:, 1]))
        bound = np.minimum(bound, ctrl * np.abs(drive.scale))
    return bound


class MuJoCoPlant(Plant):
    """B simulated arms (one ``MjData`` each) under the servo described in the module docstring.

    Args:
        arm: the simulated arm (:func:`~baornn_torch.plant.model.build_arm_model`).
        servo_arm: the servo's model of the arm (the same, or without the payload error).
        dt: control period [s], a whole multiple of the model's timestep.
        kp, kd, ki: per-joint servo gains (kd default 2√kp, ki default 0).
        torque_limit: per-joint |τ| limit [N m].
        sensor_noise: σ of the encoder noise [rad], ≥ 0.
        latency_cycles: whole control periods between a measurement and its command taking effect, ≥ 0.
        seed: seed of the encoder noise.
        faults: the :class:`~baornn_torch.plant.faults.Fault` s to inject (times from :attr:`origin`).
    """

    name = "mujoco"

    def __init__(
        self,
        arm: ArmModel,
        servo_arm: ArmModel,
        dt: float,
        kp,
        kd=None,
        ki=None,
        torque_limit=IIWA14_TORQUE_LIMITS,
        sensor_noise: float = 0.0,
        latency_cycles: int = 0,
        seed: int = 0,
        dtype=torch.float64,
        device="cpu",
        faults=(),
        reference_pose=None,
    ) -> None:
        import mujoco

        self._mj = mujoco
        m = len(arm.qpos)
        timestep = float(arm.model.opt.timestep)
        require(dt is not None and math.isfinite(dt) and dt > 0, ConfigError, f"plant=mujoco needs a control period dt > 0 s, got {dt!r}")
        substeps = dt / timestep
        require(
            abs(substeps - round(substeps)) < 1e-9 * max(1.0, substeps) and round(substeps) >= 1,
            ConfigError,
            f"dt={dt!r} s must be a whole multiple of plant.timestep={timestep!r} s",
        )
        require(
            math.isfinite(sensor_noise) and sensor_noise >= 0, ConfigError, f"plant.sensor_noise must be >= 0 rad, got {sensor_noise!r}"
        )
        require(
            int(latency_cycles) == latency_cycles and latency_cycles >= 0,
            ConfigError,
            f"plant.latency_cycles must be a whole number >= 0, got {latency_cycles!r}",
        )
        self.arm, self.servo_arm = arm, servo_arm
        self.dt, self.substeps = float(dt), int(round(substeps))
        self.kp = _gains("kp", kp, m)
        require(bool(np.all(self.kp > 0)), ConfigError, f"plant.kp must be > 0 per joint, got {list(self.kp)}")
        self.kd = 2 * np.sqrt(self.kp) if kd is None else _gains("kd", kd, m)
        self.ki = np.zeros(m) if ki is None else _gains("ki", ki, m)
        self.torque_limit = _gains("torque_limit", torque_limit, m)
        require(bool(np.all(self.torque_limit > 0)), ConfigError, f"plant.torque_limit must be > 0 N m, got {list(self.torque_limit)}")
        self.drive = arm.drive if arm.drive is not None else Drive("applied")
        if self.drive.actuators is not None:  # the arm's limit, or the actuators' own where lower
            self.torque_limit = np.minimum(self.torque_limit, _actuator_torque_bound(arm.model, self.drive))
        if self.drive.kind == "model":
            self._force_limit: np.ndarray | None = None
            self._set_force_limit(self.torque_limit)
        self._reference = np.zeros(m) if reference_pose is None else np.asarray(reference_pose, dtype=float)
        self.sensor_noise, self.lookahead = float(sensor_noise), int(latency_cycles)
        self._rng = np.random.default_rng(seed)
        self._dtype, self._device = dtype, device
        self._data: list = []
        self._servo: list = []
        self.torque_saturated_steps = 0  # physics steps (summed over trials) with any joint at its limit
        self.faults = list(faults)
        for fault in self.faults:
            if getattr(fault, "link", None):
                fault.body = mujoco.mj_name2id(arm.model, mujoco.mjtObj.mjOBJ_BODY, fault.link)
        self._pushes = any(getattr(fault, "link", None) for fault in self.faults)
        self.period = 0  # control periods advanced since reset
        self.origin: int | None = None  # the period the recorded path starts at: fault times count from it
        self.lost_commands = 0  # commands (per control period) a command_loss fault dropped

    def _set_force_limit(self, limit: np.ndarray) -> None:
        """The model's position actuators clip their force at ``limit`` (m,) joint torque [N m]."""
        if self._force_limit is not None and np.array_equal(limit, self._force_limit):
            return
        model, acts = self.arm.model, self.drive.actuators
        force = limit / np.abs(model.actuator_gear[acts, 0])
        model.actuator_forcelimited[acts] = 1
        model.actuator_forcerange[acts, 0], model.actuator_forcerange[acts, 1] = -force, force
        self._force_limit = limit.copy()

    @property
    def compensation_defaults(self) -> tuple[float, float]:
        """(τ, drift window) [s] of the servo-error compensation where ``plant.compensation_tau`` and
        ``plant.compensation_window_s`` are not given: 15 ms and 0.2 s behind the project's servo, whose law
        is exact; 0.1 s and none behind a model's position servo, whose own lag is 0.1 s: a faster level,
        or a drift lead, closes the loop around that lag and oscillates (measured on the default circle,
        BAORNN+, 300 steps: 57 mm tracking max at 15 ms with the drift, 0.023 mm at 0.1 s without)."""
        return (0.1, 0.0) if self.drive.kind == "model" else (0.015, 0.2)

    def servo_law(self) -> ServoLaw:
        """The servo's law per joint, for the feedback's inverse and the fault monitor.

        The project's servo (applied torques or motors) cancels the arm's dynamics, so its law is its own
        gains, exactly. A model's position actuators do not: each joint feels M q̈ = kp (u − q) − kv q̇ − c(q, q̇).
        Their law is read from the actuators as a per-joint one, kp / M_jj and kv / M_jj with M_jj the arm's
        inertia (armature included) at ``reference_pose``, no velocity feed-forward, the damping integrated
        implicitly where the model's integrator is; gravity, the coupling between joints and the pose's change
        of inertia are what it leaves out, for the compensation to remove."""
        if self.drive.kind != "model":
            return ServoLaw(self.kp, self.kd, self.ki, self.dt, self.substeps, self.lookahead)
        mj, model = self._mj, self.arm.model
        data = mj.MjData(model)
        data.qpos[self.arm.qpos] = self._reference
        mj.mj_forward(model, data)
        full = np.zeros((model.nv, model.nv))
        mj.mj_fullM(model, data, full)
        inertia = full[self.arm.dofs, self.arm.dofs]
        damping = self.drive.damping + model.dof_damping[self.arm.dofs]  # the actuators' and the joints' own
        implicit = int(model.opt.integrator) in (int(mj.mjtIntegrator.mjINT_IMPLICIT), int(mj.mjtIntegrator.mjINT_IMPLICITFAST))
        return LeadLaw(
            self.drive.stiffness / inertia,
            damping / inertia,
            np.zeros_like(inertia),
            self.dt,
            self.substeps,
            self.lookahead,
            feedforward=False,
            implicit_damping=implicit,
            stiffness=self.drive.stiffness,
            damping=self.drive.damping,  # the joints' own damping is in the inverse dynamics (MuJoCo's passive force)
            inverse_dynamics=self._inverse_dynamics,
        )

    def _inverse_dynamics(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        """M̂(q) a + ĉ(q, v) (B, m) of the servo's model of the arm (joint damping included), per trial."""
        mj, model = self._mj, self.servo_arm.model
        if getattr(self, "_dynamics_data", None) is None:
            self._dynamics_data = mj.MjData(model)
        data, out = self._dynamics_data, np.zeros_like(q)
        for b in range(q.shape[0]):
            data.qpos[self.servo_arm.qpos], data.qvel[self.servo_arm.dofs] = q[b], v[b]
            data.qacc[:] = 0.0
            data.qacc[self.servo_arm.dofs] = a[b]
            mj.mj_inverse(model, data)
            out[b] = data.qfrc_inverse[self.servo_arm.dofs]
        return out

    def clock(self, substep: int = 0) -> float:
        """Seconds since the recorded path started, at the ``substep``-th physics step of the coming
        period; −∞ before it starts (holding and leading in: no fault acts there)."""
        if self.origin is None:
            return -math.inf
        return (self.period - self.origin) * self.dt + substep * self.dt / self.substeps

    # -- the interface ---------------------------------------------------------------------------
    def reset(self, theta: torch.Tensor) -> None:
        """Start every trial's arm (and the servo's model) at rest at ``theta`` (B, m)."""
        mj = self._mj
        q = theta.detach().cpu().numpy().astype(float)
        self._data = [mj.MjData(self.arm.model) for _ in q]
        self._servo = [mj.MjData(self.servo_arm.model) for _ in q]
        for data, pose in zip(self._data, q, strict=True):
            data.qpos[self.arm.qpos] = pose
            if self.drive.kind == "model":  # the model's servo holds the start pose
                data.ctrl[self.drive.actuators] = np.clip(pose / self.drive.scale, *self.drive.ctrl_range.T)
            mj.mj_forward(self.arm.model, data)
        self._previous = q.copy()  # the command the interpolation starts from
        self._queue = deque([q.copy() for _ in range(self.lookahead + 1)], maxlen=self.lookahead + 1)
        self._integral = np.zeros_like(q)
        self._reading: np.ndarray | None = None  # the last reading delivered (an encoder_stale repeats it)
        self.period, self.origin = 0, None

    def joints(self) -> np.ndarray:
        """The arms' true joints (B, m) now."""
        return np.stack([data.qpos[self.arm.qpos] for data in self._data])

    def measure(self) -> torch.Tensor:
        """The encoders' reading (B, m): the true joints plus noise, through the faults' reading hooks."""
        true = self.joints()
        fresh = true + self._rng.normal(0.0, self.sensor_noise, size=true.shape) if self.sensor_noise > 0 else true
        t = self.clock()
        q = fresh
        for fault in self.faults:
            q = fault.measure(t, q, self._reading)
        self._reading = q
        self.truth = (true, q - fresh)  # for the fault report only: the true joints, the faults' change of the reading
        return torch.as_tensor(q, dtype=self._dtype, device=self._device)

    def command(self, theta: torch.Tensor) -> None:
        """Send ``theta`` (B, m) to the servo; it takes effect ``latency_cycles`` periods later (a lost command is counted and dropped)."""
        t = self.clock()
        if any(fault.loses(t) for fault in self.faults):  # the packet is lost: the servo keeps the last one
            self.lost_commands += 1
            self._queue.append(self._queue[-1].copy())
            return
        self._queue.append(theta.detach().cpu().numpy().astype(float))

    def advance(self) -> dict[str, torch.Tensor]:
        """One control period of physics: the servo tracks the interpolated command at each 1 ms step → the period's records."""
        mj, arm, servo = self._mj, self.arm, self.servo_arm
        target = self._queue[0]  # the command sent `latency_cycles` periods ago takes effect now
        start = self._previous
        velocity = (target - start) / self.dt  # the servo's velocity feed-forward
        peak = np.zeros_like(target)
        lag = np.zeros_like(target)
        clipped = np.zeros(target.shape, dtype=bool)
        h = float(arm.model.opt.timestep)
        limits = [self.torque_limit] * self.substeps
        for fault in self.faults:
            limits = [fault.torque_limit(self.clock(s), limit) for s, limit in enumerate(limits)]
        if self.drive.kind == "model":
            return self._advance_model(target, start, limits)
        for b, (data, model_data) in enumerate(zip(self._data, self._servo, strict=True)):
            for s in range(self.substeps):
                torque_limit = limits[s]
                q, v = data.qpos[arm.qpos], data.qvel[arm.dofs]
                desired = start[b] + (target[b] - start[b]) * (s / self.substeps)  # the command at this instant
                error = desired - q
                self._integral[b] += error * h
                acceleration = self.kp * error + self.kd * (velocity[b] - v) + self.ki * self._integral[b]
                # inverse dynamics of the servo's own model of the arm: M̂(q) a + ĉ(q, q̇)
                model_data.qpos[servo.qpos], model_data.qvel[servo.dofs] = q, v
                model_data.qacc[:] = 0.0
                model_data.qacc[servo.dofs] = acceleration
                mj.mj_inverse(servo.model, model_data)
                torque = model_data.qfrc_inverse[servo.dofs]
                saturated = np.abs(torque) > torque_limit
                if saturated.any():
                    self.torque_saturated_steps += 1
                    clipped[b] |= saturated
                    torque = np.clip(torque, -torque_limit, torque_limit)
                data.qfrc_applied[:] = 0.0  # the faults' brake adds to it afresh each step
                if self.drive.kind == "motor":
                    data.ctrl[self.drive.actuators] = torque / self.drive.scale
                else:
                    data.qfrc_applied[arm.dofs] = torque
                if self._pushes:
                    data.xfrc_applied[:] = 0.0
                for fault in self.faults:
                    fault.physics(self.clock(s), self, b, data)
                np.maximum(peak[b], np.abs(torque), out=peak[b])
                np.maximum(lag[b], np.abs(error), out=lag[b])
                mj.mj_step(arm.model, data)
        return self._records(target, peak, lag, clipped)

    def _advance_model(self, target, start, limits) -> dict[str, torch.Tensor]:
        """One control period under the model's own position servo: the interpolated command is the
        actuators' setpoint (ctrl, clipped to their ctrl range) at each physics step."""
        mj, arm, drive = self._mj, self.arm, self.drive
        peak, lag = np.zeros_like(target), np.zeros_like(target)
        clipped = np.zeros(target.shape, dtype=bool)
        low, high = drive.ctrl_range[:, 0], drive.ctrl_range[:, 1]
        for s in range(self.substeps):
            self._set_force_limit(limits[s])
            for b, data in enumerate(self._data):
                desired = start[b] + (target[b] - start[b]) * (s / self.substeps)
                data.ctrl[drive.actuators] = np.clip(desired / drive.scale, low, high)
                data.qfrc_applied[:] = 0.0  # the faults' brake adds to it afresh each step
                if self._pushes:
                    data.xfrc_applied[:] = 0.0
                for fault in self.faults:
                    fault.physics(self.clock(s), self, b, data)
                np.maximum(lag[b], np.abs(desired - data.qpos[arm.qpos]), out=lag[b])
                mj.mj_step(arm.model, data)
                torque = data.qfrc_actuator[arm.dofs]
                saturated = np.abs(torque) >= limits[s] * (1 - 1e-9)
                if saturated.any():
                    self.torque_saturated_steps += 1
                    clipped[b] |= saturated
                np.maximum(peak[b], np.abs(torque), out=peak[b])
        return self._records(target, peak, lag, clipped)

    def _records(self, target, peak, lag, clipped) -> dict[str, torch.Tensor]:
        self._previous = target
        self.period += 1
        as_tensor = lambda a: torch.as_tensor(a, dtype=self._dtype, device=self._device)  # noqa: E731
        return {
            "theta": as_tensor(self.joints()),
            "torque": as_tensor(peak),
            "servo_lag": as_tensor(lag),
            "torque_fraction": as_tensor((peak / self.torque_limit).max(-1)),
            "saturated": torch.as_tensor(clipped, device=self._device),
        }

    def summary(self) -> dict:
        """What metrics.json keeps of the plant: saturation, timestep, real-time factor, lost commands, the model's facts."""
        summary = {
            "servo": self.drive.kind,  # model: the model's position actuators; motor, applied: the project's servo
            "torque_saturated_physics_steps": int(self.torque_saturated_steps),
            "physics_timestep_s": float(self.arm.model.opt.timestep),
            "substeps_per_control_step": self.substeps,
        }
        if self.faults:
            summary["lost_commands"] = int(self.lost_commands)
        return summary

    # -- checkpoints -------------------------------------------------------------------------------
    def state(self) -> dict:
        """Everything the coming periods depend on (see the module docstring), as plain arrays."""
        mj = self._mj
        spec = mj.mjtState.mjSTATE_INTEGRATION

        def physics(model, datas):
            states = np.zeros((len(datas), mj.mj_stateSize(model, spec)))
            for row, data in zip(states, datas, strict=True):
                mj.mj_getState(model, data, row, spec)
            return states

        return {
            "arms": physics(self.arm.model, self._data),
            "servo_models": physics(self.servo_arm.model, self._servo),
            "queue": np.stack(list(self._queue)),
            "previous": self._previous.copy(),
            "integral": self._integral.copy(),
            "reading": None if self._reading is None else self._reading.copy(),
            "rng": self._rng.bit_generator.state,
            "period": self.period,
            "origin": self.origin,
            "torque_saturated_steps": self.torque_saturated_steps,
            "lost_commands": self.lost_commands,
            "faults": [fault.state() for fault in self.faults],
        }

    def load_state(self, state: dict) -> None:
        """Continue from :meth:`state`: as if the run had never stopped."""
        mj = self._mj
        spec = mj.mjtState.mjSTATE_INTEGRATION
        self._data = [mj.MjData(self.arm.model) for _ in state["arms"]]
        self._servo = [mj.MjData(self.servo_arm.model) for _ in state["servo_models"]]
        for model, datas, rows in ((self.arm.model, self._data, state["arms"]), (self.servo_arm.model, self._servo, state["servo_models"])):
            for data, row in zip(datas, rows, strict=True):
                # no mj_forward: the next mj_step computes from this state alone, as the uninterrupted run did
                mj.mj_setState(model, data, np.ascontiguousarray(row), spec)
        self._queue = deque([q.copy() for q in state["queue"]], maxlen=self.lookahead + 1)
        self._previous, self._integral = state["previous"].copy(), state["integral"].copy()
        self._reading = None if state["reading"] is None else state["reading"].copy()
        self._rng.bit_generator.state = state["rng"]
        self.period, self.origin = int(state["period"]), None if state["origin"] is None else int(state["origin"])
        self.torque_saturated_steps, self.lost_commands = int(state["torque_saturated_steps"]), int(state["lost_commands"])
        for fault, saved in zip(self.faults, state["faults"], strict=True):
            fault.load_state(saved)

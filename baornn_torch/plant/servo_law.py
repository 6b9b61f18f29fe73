"""The servo's law, where the servo's model of the arm is right: per joint, linear, known.

The servo (:mod:`.mujoco_plant`) cancels the arm's dynamics with its own model, so each joint obeys

    q̈ = kp (q_d − q) + kd (v_d − q̇) + ki ∫(q_d − q)

with q_d interpolated linearly over a control period from the last command to the new one and v_d their
difference over dt, integrated over the period's physics steps as MuJoCo integrates them (semi-implicit
Euler). :func:`advance` runs that law one period; the fault monitor (:mod:`.monitor`) predicts the arm
with it, and :class:`ServoLaw` inverts it: the command that puts a joint where the controller wants it at
the end of the period the command takes effect in, so the command leads the servo's lag exactly
(``plant.feedback=invert``).
"""

from __future__ import annotations

import numpy as np

from ..errors import ConfigError, require


def advance(target, start, q, v, integral, kp, kd, ki, dt: float, substeps: int, feedforward: bool = True, implicit_damping: bool = False):
    """One control period of the law from (q, v, ∫) with the command interpolated from ``start`` to
    ``target`` → the (q, v, ∫) at its end (arrays of one shape; gains per joint, broadcast).

    ``feedforward``: the damping acts on v_d − q̇ (the project's servo) or on −q̇ alone (a model's
    position actuator); ``implicit_damping``: it is integrated implicitly, as MuJoCo's implicit
    integrators do an actuator's damping, v' = (v + h (kp e + kd v_d + ki ∫)) / (1 + h kd)."""
    velocity = (target - start) / dt if feedforward else 0.0 * target
    h = dt / substeps
    integral = integral.copy()
    for s in range(substeps):
        error = start + (target - start) * (s / substeps) - q
        integral += error * h
        if implicit_damping:
            v = (v + h * (kp * error + kd * velocity + ki * integral)) / (1 + h * kd)
        else:
            v = v + h * (kp * error + kd * (velocity - v) + ki * integral)
        q = q + h * v
    return q, v, integral


class ServoLaw:
    """The law's state for B arms, fed the commands sent, and its inverse.

    Args:
        kp, kd, ki: per-joint gains (m,); ``feedforward``, ``implicit_damping``: as :func:`advance` takes them.
        dt: control period [s]; ``substeps``: physics steps per period; ``latency``: whole periods
            between sending a command and the servo taking it up.
        hold: the servo's periods each command is held for (a node that commands every ``hold`` periods
            of a faster arm, ``ros.command_every``): the inverse puts the joints at the pose wanted at the end
            of the last of them. The state still runs period by period (:meth:`send` runs one).
    """

    def __init__(
        self,
        kp,
        kd,
        ki,
        dt: float,
        substeps: int,
        latency: int = 0,
        feedforward: bool = True,
        implicit_damping: bool = False,
        hold: int = 1,
    ) -> None:
        self.kp, self.kd, self.ki = (np.asarray(g, dtype=float) for g in (kp, kd, ki))
        self.dt, self.substeps, self.latency = float(dt), int(substeps), int(latency)
        self.feedforward, self.implicit_damping = bool(feedforward), bool(implicit_damping)
        self.hold = int(hold)
        # the law is linear: q at the end of a command's periods = a·q + b·v + c·∫ + d·start + e·target, per joint
        zero, one = np.zeros_like(self.kp), np.ones_like(self.kp)
        terms = [
            (one, zero, zero, zero, zero),
            (zero, one, zero, zero, zero),
            (zero, zero, one, zero, zero),
            (zero, zero, zero, one, zero),
            (zero, zero, zero, zero, one),
        ]
        self.coefficients = [self._held(target, start, q, v, i)[0] for q, v, i, start, target in terms]

    def _period(self, target, start, q, v, integral):
        return advance(
            target, start, q, v, integral, self.kp, self.kd, self.ki, self.dt, self.substeps, self.feedforward, self.implicit_damping
        )

    def _held(self, target, start, q, v, integral):
        """A command's periods: interpolated from ``start`` in the first (as the servo takes it up), then held."""
        q, v, integral = self._period(target, start, q, v, integral)
        for _ in range(self.hold - 1):
            q, v, integral = self._period(target, target, q, v, integral)
        return q, v, integral

    def held(self, hold: int) -> ServoLaw:
        """This law's period as ``hold`` periods of a faster servo's, a command taken up in the first
        (interpolated over it) and held through the rest: the law of an arm commanded every ``hold`` of its
        periods, its state run period by period."""
        require(
            self.substeps % hold == 0,
            ConfigError,
            f"a command held for {hold} of the arm's periods needs whole physics steps in each: {self.substeps} in {hold} is not",
        )
        return ServoLaw(
            self.kp, self.kd, self.ki, self.dt / hold, self.substeps // hold, self.latency, self.feedforward, self.implicit_damping, hold
        )

    def advance_from(self, target, start):
        """The law's (q, v, ∫) one period on from now with the command interpolated from ``start`` to
        ``target``, the state left as it is (a what-if: the fault monitor's servo that kept its command)."""
        return self._period(target, start, self.q, self.v, self.integral)

    def reset(self, theta: np.ndarray) -> None:
        """At rest at ``theta`` (B, m), every command so far ``theta``."""
        theta = np.asarray(theta, dtype=float)
        self.q, self.v, self.integral = theta.copy(), np.zeros_like(theta), np.zeros_like(theta)
        self.previous = theta.copy()
        self.queue = [theta.copy() for _ in range(self.latency)]  # sent, not yet taken up
        # a command already on its way that the servo takes up in the open period, before the next one (a
        # late command of a free-running arm's: see :meth:`CommandPath.reconcile`), or None
        self.ahead: np.ndarray | None = None

    def free_response(self) -> np.ndarray:
        """q at the end of the period the next command takes effect in (of its ``hold`` periods, the last),
        were that command 0: a·q + b·v + c·∫ + d·start.
        It changes only when a period runs: :meth:`invert` and :meth:`reach` take it to spare a second pass."""
        q, v, integral, start = self.q, self.v, self.integral, self.previous
        for queued in self.queue if self.ahead is None else [*self.queue, self.ahead]:  # the periods before this command takes effect
            q, v, integral = self._period(queued, start, q, v, integral)
            start = queued
        a, b, c, d, _ = self.coefficients
        return a * q + b * v + c * integral + d * start

    def invert(self, desired: np.ndarray, free: np.ndarray | None = None) -> np.ndarray:
        """The command (B, m) to send now so that, once the servo takes it up (``latency`` periods on),
        the law puts the joints at ``desired`` (B, m) at the end of that period, the last of its ``hold``
        (``free``: this period's :meth:`free_response`, if already at hand)."""
        return (desired - (self.free_response() if free is None else free)) / self.coefficients[4]

    def reach(self, command: np.ndarray, free: np.ndarray | None = None) -> np.ndarray:
        """Where the law puts the joints (B, m) at the end of the period ``command`` takes effect in, the
        last of its ``hold`` (the inverse's forward: ``reach(invert(x)) == x``)."""
        return (self.free_response() if free is None else free) + self.coefficients[4] * command

    def send(self, command: np.ndarray) -> None:
        """The command sent this period, and the period run: the law advances with what the servo takes up
        (with a command :attr:`ahead`, that one: the one sent now is ahead of the next period instead)."""
        command = np.asarray(command, dtype=float).copy()
        if self.ahead is not None:
            command, self.ahead = self.ahead, command
        self.queue.append(command)
        target = self.queue.pop(0)
        self.q, self.v, self.integral = self._period(target, self.previous, self.q, self.v, self.integral)
        self.previous = target

    def state(self) -> dict:
        """What a checkpoint keeps: the law's joints, velocities, integrators, interpolation start and queue."""
        ahead = None if self.ahead is None else self.ahead.copy()
        return {"q": self.q, "v": self.v, "integral": self.integral, "previous": self.previous, "queue": list(self.queue), "ahead": ahead}

    def load_state(self, state: dict) -> None:
        """Restore what :meth:`state` saved."""
        self.q, self.v, self.integral = state["q"].copy(), state["v"].copy(), state["integral"].copy()
        self.previous, self.queue = state["previous"].copy(), [q.copy() for q in state["queue"]]
        self.ahead = None if state.get("ahead") is None else state["ahead"].copy()


class LeadLaw(ServoLaw):
    """The law of a model's position actuators, inverted as the arm's inverse dynamics on the wanted path.

    Such a servo is slow and knows nothing of the arm (the Menagerie's iiwa: stiffness 2000 N m/rad,
    damping 200 N m s/rad, no gravity compensation: a first-order lag of 0.1 s on its light joints, a sag
    of 0.027 rad on joint 2 at the home pose). A command moves the arm by 1 to 4 % of itself within its
    own period, so inverting one period (the base class) multiplies every small error of the law by 25 to
    100 and the commands beat against the velocity limit. The servo's continuous law inverts well: with
    M q̈ + c(q, q̇) = K (u − q) − D q̇ (K, D the actuators' stiffness and damping; c holds the joints' own
    damping, a passive force), the command that keeps
    the arm on the wanted path x is

        u = x + (M(x) ẍ + c(x, ẋ) + D ẋ) / K

    with ẋ and ẍ the second-order backward differences of the last three wanted poses and M ẍ + c the
    servo model's inverse dynamics (``inverse_dynamics``; without it the per-joint law's kp and kd stand
    in, and gravity is the compensation's to remove). Only :meth:`invert` and :meth:`reach` differ from
    the base; its state (the predicted arm, for the fault monitor) runs as before.
    """

    def __init__(self, *args, stiffness=None, damping=None, inverse_dynamics=None, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.stiffness = None if stiffness is None else np.asarray(stiffness, dtype=float)
        self.damping = None if damping is None else np.asarray(damping, dtype=float)
        self.inverse_dynamics = inverse_dynamics  # (x, ẋ, ẍ) each (B, m) → M(x) ẍ + c(x, ẋ) (B, m) [N m]
        # du/dx_k of the inverse, per joint (the per-joint law's): reach() undoes a clamp through it
        self.gain = 1 + 1.5 * (self.kd / self.kp) / self.dt + (1 / self.kp) / self.dt**2

    def held(self, hold: int) -> ServoLaw:
        """Refused beyond one period: this inverse differentiates the wanted poses over the servo's period."""
        if hold == 1:
            return self
        raise ConfigError(
            f"a command held for {hold} of the arm's periods (ros.command_every={hold}) needs the project's servo law, and an "
            "MJCF arm's own position actuators have none: ros.command_every=1, or plant=kinematic plant.feedback=compensate"
        )

    def reset(self, theta: np.ndarray) -> None:
        """At rest at ``theta`` (B, m): every wanted pose so far ``theta``."""
        super().reset(theta)
        theta = np.asarray(theta, dtype=float)
        self.wanted = [theta.copy(), theta.copy()]  # x_{k−1}, x_{k−2}
        self._pending, self._inverted = theta.copy(), None

    def invert(self, desired: np.ndarray, free: np.ndarray | None = None) -> np.ndarray:
        """The command that leads the servo onto ``desired`` (B, m), the path's next wanted pose."""
        x = np.asarray(desired, dtype=float)
        x1, x2, dt = self.wanted[0], self.wanted[1], self.dt
        velocity = (3 * x - 4 * x1 + x2) / (2 * dt)
        acceleration = (x - 2 * x1 + x2) / dt**2
        if self.inverse_dynamics is None:
            command = x + (self.kd * velocity + acceleration) / self.kp
        else:
            command = x + (self.inverse_dynamics(x, velocity, acceleration) + self.damping * velocity) / self.stiffness
        self._pending, self._inverted = x.copy(), command
        return command

    def reach(self, command: np.ndarray, free: np.ndarray | None = None) -> np.ndarray:
        """The wanted pose ``command`` (B, m) leads the servo onto: the last inverted pose, moved by the
        command's difference from its inverse (a clamp) through the inverse's per-joint gain."""
        if self._inverted is None:
            return np.asarray(command, dtype=float).copy()
        return self._pending + (command - self._inverted) / self.gain

    def send(self, command: np.ndarray) -> None:
        """The period run with ``command``; the wanted pose it was inverted for joins the history."""
        super().send(command)
        self.wanted = [self._pending.copy(), self.wanted[0]]

    def state(self) -> dict:
        """The base's state, and the wanted poses the differences are taken over."""
        return super().state() | {"wanted": [w.copy() for w in self.wanted], "pending": self._pending.copy(), "inverted": self._inverted}

    def load_state(self, state: dict) -> None:
        """Restore what :meth:`state` saved."""
        super().load_state(state)
        self.wanted, self._pending = [w.copy() for w in state["wanted"]], state["pending"].copy()
        self._inverted = None if state["inverted"] is None else state["inverted"].copy()

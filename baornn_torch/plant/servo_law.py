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


def advance(target, start, q, v, integral, kp, kd, ki, dt: float, substeps: int):
    """One control period of the law from (q, v, ∫) with the command interpolated from ``start`` to
    ``target`` → the (q, v, ∫) at its end (arrays of one shape; gains per joint, broadcast)."""
    velocity = (target - start) / dt
    h = dt / substeps
    integral = integral.copy()
    for s in range(substeps):
        error = start + (target - start) * (s / substeps) - q
        integral += error * h
        v = v + h * (kp * error + kd * (velocity - v) + ki * integral)
        q = q + h * v
    return q, v, integral


class ServoLaw:
    """The law's state for B arms, fed the commands sent, and its inverse.

    Args:
        kp, kd, ki: per-joint gains (m,).
        dt: control period [s]; ``substeps``: physics steps per period; ``latency``: whole periods
            between sending a command and the servo taking it up.
    """

    def __init__(self, kp, kd, ki, dt: float, substeps: int, latency: int = 0) -> None:
        self.kp, self.kd, self.ki = (np.asarray(g, dtype=float) for g in (kp, kd, ki))
        self.dt, self.substeps, self.latency = float(dt), int(substeps), int(latency)
        # the law is linear: q at a period's end = a·q + b·v + c·∫ + d·start + e·target, per joint
        zero, one = np.zeros_like(self.kp), np.ones_like(self.kp)
        terms = [
            (one, zero, zero, zero, zero),
            (zero, one, zero, zero, zero),
            (zero, zero, one, zero, zero),
            (zero, zero, zero, one, zero),
            (zero, zero, zero, zero, one),
        ]
        self.coefficients = [self._period(target, start, q, v, i)[0] for q, v, i, start, target in terms]

    def _period(self, target, start, q, v, integral):
        return advance(target, start, q, v, integral, self.kp, self.kd, self.ki, self.dt, self.substeps)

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

    def free_response(self) -> np.ndarray:
        """q at the end of the period the next command takes effect in, were that command 0: a·q + b·v + c·∫ + d·start.
        It changes only when a period runs: :meth:`invert` and :meth:`reach` take it to spare a second pass."""
        q, v, integral, start = self.q, self.v, self.integral, self.previous
        for queued in self.queue:  # the periods before this command takes effect
            q, v, integral = self._period(queued, start, q, v, integral)
            start = queued
        a, b, c, d, _ = self.coefficients
        return a * q + b * v + c * integral + d * start

    def invert(self, desired: np.ndarray, free: np.ndarray | None = None) -> np.ndarray:
        """The command (B, m) to send now so that, once the servo takes it up (``latency`` periods on),
        the law puts the joints at ``desired`` (B, m) at the end of that period (``free``: this period's
        :meth:`free_response`, if already at hand)."""
        return (desired - (self.free_response() if free is None else free)) / self.coefficients[4]

    def reach(self, command: np.ndarray, free: np.ndarray | None = None) -> np.ndarray:
        """Where the law puts the joints (B, m) at the end of the period ``command`` takes effect in (the
        inverse's forward: ``reach(invert(x)) == x``)."""
        return (self.free_response() if free is None else free) + self.coefficients[4] * command

    def send(self, command: np.ndarray) -> None:
        """The command sent this period, and the period run: the law advances with what the servo takes up."""
        self.queue.append(np.asarray(command, dtype=float).copy())
        target = self.queue.pop(0)
        self.q, self.v, self.integral = self._period(target, self.previous, self.q, self.v, self.integral)
        self.previous = target

    def state(self) -> dict:
        """What a checkpoint keeps: the law's joints, velocities, integrators, interpolation start and queue."""
        return {"q": self.q, "v": self.v, "integral": self.integral, "previous": self.previous, "queue": list(self.queue)}

    def load_state(self, state: dict) -> None:
        """Restore what :meth:`state` saved."""
        self.q, self.v, self.integral = state["q"].copy(), state["v"].copy(), state["integral"].copy()
        self.previous, self.queue = state["previous"].copy(), [q.copy() for q in state["queue"]]

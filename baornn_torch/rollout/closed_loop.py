"""The loop closed around a physics plant: measure → controller → command → plant, per control period.

Every command leaves through one :class:`~baornn_torch.plant.command.CommandPath` (compensation, then
the joint and velocity clamp, with anti-windup), whatever the feedback mode; the safety monitor judges
the command actually sent as well as the controller's solution.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Sequence
from typing import NamedTuple

import torch

from ..errors import RunInterrupted
from ..objective import evaluate
from ..plant.command import Command, CommandLimits, CommandPath
from .faults import FaultReaction
from .records import Observer, Recorder
from .safety import CLAMPED, COMMAND_INCISION, DIVERGED, HELD, INCISION, DivergenceGuard


class StepDone(NamedTuple):
    """A control step of the closed loop done, its record still to write: the plant's readings ``out`` at the
    period's end (its tool at ``flange``, ``tip``; ``geom`` against ``x_ref``), the command sent, the joints
    measured at the step's start (``obs``: the fault monitor's observation), the controller's state, the
    safety flags, Λ, the acceptance rate, and the safety stop the step calls for (or None)."""

    k: int
    out: dict
    flange: torch.Tensor
    tip: torch.Tensor
    geom: object
    command: object
    measured: torch.Tensor
    obs: object
    state: object
    flags: torch.Tensor | None
    x_ref: torch.Tensor
    weight: torch.Tensor
    acceptance: torch.Tensor
    lost: str | None


class ClosedLoop:
    """A physics plant in the loop of an :class:`~baornn_torch.rollout.UnrolledNetwork`.

    Args:
        plant: the :class:`~baornn_torch.plant.Plant` (not the exact kinematic one).
        limits: the :class:`~baornn_torch.plant.command.CommandLimits` every command is clamped to.
        rebase: re-base the controller's state on the measured joints each control step.
        compensation: the :class:`~baornn_torch.plant.ServoCompensation` the measured joints drive, added
            to each command, or None. Neither: the controller's own kinematic trajectory is replayed into
            the plant (open loop), clamped all the same.
        hold_steps: with a compensation, control periods the arm holds its start pose before the run (its
            static error is measured and compensated meanwhile).
        monitor: the :class:`~baornn_torch.plant.monitor.FaultMonitor` judging each reading, or None.
        servo_law: a :class:`~baornn_torch.plant.servo_law.ServoLaw` whose inverse each command is
            (``plant.feedback=invert``), or None.
    """

    def __init__(
        self, plant, limits: CommandLimits, rebase: bool = False, compensation=None, hold_steps: int = 0, monitor=None, servo_law=None
    ) -> None:
        self.plant = plant
        self.faults = None if monitor is None else FaultReaction(plant, monitor)
        self.rebase = bool(rebase)
        self.commands = CommandPath(limits, compensation, plant.lookahead, servo_law)
        self.hold_steps = int(hold_steps)
        self.wall_s = 0.0  # wall time of the recorded steps (for the real-time factor)
        self._saturated: torch.Tensor | None = None  # (B, m) joints whose torque saturated in the last period
        self._guard: DivergenceGuard | None = None
        self._events: dict[int, torch.Tensor] = {}  # per command-side bit, the trials in it last step (warn on entering)
        self._left: torch.Tensor | None = None  # (B,) the step each trial's measured tool left the incision, −1 inside
        # a streamed reference (baornn-ros, ros.reference=topic): writes each step's x_r and P_rcm into the
        # recorder's buffers before the step reads them; None: the path is known in advance
        self.stream = None
        # the FK of the loop's own checks (the measured arm, the command, the recorded pose): the controller's
        # arm on the fused product (several times pk's speed: a few of these each step were a sixth of a MuJoCo
        # run's time), or a compiled copy of it (kinematics.compile_tick)
        self.tool_points = None
        # record each step after the next step's command is out (baornn-ros: the record is off the path from a
        # joint state to its command); in process the record comes first, since a checkpoint taken in a
        # step's record must see the controller and the command path as that step left them
        self.defer_records = False
        self._pending: tuple | None = None  # (network, recorder, observers, StepDone) of a step whose record waits
        # (θ, flange, tip) of the state the last recorded step ended on: the next step's measurement where
        # no noise, fault or newer state changed it, whose FK is then not computed again (0.18 ms on 2 cores)
        self._ended_at: tuple | None = None

    @property
    def compensation(self):
        """The command path's servo compensation, or None."""
        return self.commands.compensation

    def summary(self) -> dict:
        """metrics.json's figures of the command path."""
        return {
            "command_clamped_steps": self.commands.clamped_steps,
            "compensation_max_offset_rad": self.commands.largest_offset,
            "reconciled_periods": self.commands.reconciled_periods,
            "commands_behind_late": self.commands.ahead_ticks,
        }

    def run_steps(self, network, state, recorder: Recorder, start: int, stop: int, observers: Sequence[Observer], record: bool):
        """Control steps ``start``..``stop-1``, each: measure, the controller's step, the command, the plant.

        The controller aims ``plant.lookahead`` (the latency) steps along the path, since its command
        takes effect that much later; the recorded errors are the simulated arm's, against x_r(k) at the
        end of period k. The safety monitor judges the controller's solution before it is sent (under
        ``hold`` the last safe pose is sent instead), then the command itself (:meth:`judge_command`), and
        flags an incision violation of the measured arm too.
        """
        if self.tool_points is None:
            kinematics = network.cell.kinematics  # a controller's own kinematics module may have no fused product
            self.tool_points = getattr(kinematics, "fused_tool_points", kinematics.tool_points)
        try:
            for k in range(start, stop):
                state = self._step(network, state, recorder, k, record, observers)
        finally:
            self._record_pending()  # the last step's, or the one before a stop or a lost stream
        return state

    def _record_pending(self) -> None:
        pending, self._pending = self._pending, None
        if pending is not None:
            self._record(*pending)

    def _step(self, network, state, recorder: Recorder, k: int, record: bool, observers):
        """Control step ``k`` → the controller's state; its record now, or after the next step's command
        (``defer_records``)."""
        plant, cell, safety = self.plant, network.cell, network.safety
        started = time.perf_counter()
        x_ref, x_aim = self.references(recorder, k, record, plant.lookahead)
        port = network.port_at(recorder, k, record) if recorder.moving_port else cell.rcm_point  # P_rcm at x_r(k)
        network.move_port(recorder, k, record, plant.lookahead)  # the controller aims at the port it will meet
        if record and k == 0:
            plant.origin = plant.period  # fault times count from the start of the path
        obs = None
        if self.faults is None:
            measured = plant.measure()
        else:  # stale and outlying readings replaced by the servo model's prediction; locked joints taken out
            measured, obs = self.faults.measure(k, record, observers)
            state = self.faults.adjust(obs, network, state, measured, x_aim, k, observers)
        if self.rebase:
            state = cell.rebase(state, measured, x_aim)
        state, acceptance = network.step(state, x_aim)
        weight = cell.rcm_weight
        solution = evaluate(state.flange, state.tip, x_aim, cell.rcm_point, weight)
        pose = state.theta
        flags = None
        if record and safety is not None:
            (pose, _, _), flags = network.judge(state, solution, x_aim, recorder, k)
        frozen = self._saturated if obs is None else self.faults.frozen(obs, self._saturated, self.commands, pose)
        # a free-running arm's periods that closed while the step was computed, for the law's inverse (the
        # compensation alone takes its reference at the next step's state, as before)
        closed = plant.catch_up() if self.commands.law is not None else None
        if closed is not None:
            self.commands.reconcile(closed["periods"], closed["in_flight"], since_measured=True)
        command = self.commands(pose, measured, frozen, count=record)
        if record and safety is not None:
            command, flags = self.judge_command(command, pose, flags, x_aim, network, k)
        if obs is not None:
            sent, flags = self.faults.react(command.sent, obs, flags, safety, k, observers)
            command = self.commands.replace(command, sent)
        self.commands.commit(command.sent)
        plant.command(command.sent)
        self._record_pending()  # the last step's (defer_records), now that this step's command is out
        # off the state-to-command path, while the arm takes the command up: the next step's Λ, and whether
        # the measured tool was inside the incision
        network.schedule_rcm_weight(weight, solution)
        if record and safety is not None:
            flange_m, tip_m = self._points_measured(measured)
            measured_incision = evaluate(flange_m, tip_m, x_ref, port, 0.0).d_perp_sq.sqrt() > safety.incision_radius
            flags = flags | measured_incision.int() * INCISION
        out = self.advance(command.sent)
        self._saturated = out.get("saturated")
        if not record:
            recorder.state = state
            return state
        self.wall_s += time.perf_counter() - started
        flange, tip = self.tool_points(out["theta"])
        self._ended_at = (out["theta"].clone(), flange, tip)
        geom = evaluate(flange, tip, x_ref, port, weight)
        lost = self._lost(k, geom.d_perp_sq.sqrt(), flags, network) if safety is not None and safety.on_divergence == "stop" else None
        done = StepDone(k, out, flange, tip, geom, command, measured, obs, state, flags, x_ref, weight, acceptance, lost)
        stopping = lost is not None or (safety is not None and safety.stops_on(flags))
        if self.defer_records and not stopping:
            self._pending = (network, recorder, observers, done)
        else:
            self._record(network, recorder, observers, done)  # a stop raises once its step is recorded
        return state

    def _points_measured(self, measured: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The measured tool's flange and tip: the last step's FK where the measurement is the state that step
        ended on, to the last bit (the same joints give the same FK), else computed."""
        ended = self._ended_at
        # the dtype apart: torch.equal compares values across dtypes, and the FK's is the joints'
        if ended is not None and ended[0].dtype == measured.dtype and torch.equal(ended[0], measured):
            return ended[1], ended[2]
        return self.tool_points(measured)

    def _record(self, network, recorder: Recorder, observers, done: StepDone) -> None:
        """A step's buffers and readings, its record (observers), then the safety stop its ``lost`` says."""
        k, out, command, measured, obs, tip = done.k, done.out, done.command, done.measured, done.obs, done.tip
        for name, value in (
            ("commanded", command.sent),
            ("measured", measured),
            ("torque", out["torque"]),
            ("servo_lag", out["servo_lag"]),
        ):
            recorder.buffers[name][k] = value
        if obs is not None:
            recorder.buffers["residual"][k] = torch.as_tensor(obs.residual, dtype=measured.dtype, device=measured.device)
        readings = {
            "torque_fraction": out["torque_fraction"],
            "servo_lag_rad": out["servo_lag"].amax(-1),
            "command_gap_mm": torch.linalg.vector_norm(self.tool_points(command.sent)[1] - tip, dim=-1) * 1e3,
            "compensation_offset_rad": command.offset.abs().amax(-1),
        }
        pose = (out["theta"], tip, done.flange)
        network.record_step(
            k, pose, done.geom, done.weight, done.x_ref, done.acceptance, recorder, observers, done.state, done.flags, readings
        )
        if done.lost is not None:
            raise RunInterrupted(done.lost)

    def advance(self, sent: torch.Tensor) -> dict:
        """The plant's period with ``sent`` just out → its readings. A plant that knows which command the arm
        ran on in each period since the last (a free-running arm on a bus: ``periods``) has the servo law
        and the fault monitor run those periods as they were; any other ran one period on ``sent``."""
        out = self.plant.advance()
        periods = out.get("periods")
        if periods is None:
            periods = [sent]
        else:
            self.commands.reconcile(periods, out.get("in_flight"))
        if self.faults is not None:
            for command in periods:
                self.faults.sent(sent if command is None else command)
        return out

    def _lost(self, k: int, d_perp: torch.Tensor, flags: torch.Tensor, network) -> str | None:
        """``safety.on_divergence=stop``: why the run must end at step ``k`` (its steps so far recorded), or
        None: the arm has diverged from its command, or the measured tool's line is more than twice the
        incision radius from the port; one line saying what, from when and by how much."""
        safety, dt = network.safety, network.dt
        diverged = (flags & DIVERGED) > 0
        if bool(diverged.any()):
            return f"safety stop at control step {k}: {self._guard.describe(k, dt, diverged, network.cell.kinematics.joint_names)} (safety.on_divergence=warn runs on)"
        far = d_perp > 2 * safety.incision_radius
        outside = d_perp > safety.incision_radius
        if self._left is None:
            self._left = torch.full(outside.shape, -1, dtype=torch.long, device=outside.device)
        self._left = torch.where(outside & (self._left < 0), k, torch.where(outside, self._left, -1))
        if not bool(far.any()):
            return None
        b = int(torch.nonzero(far)[0])
        since = int(self._left[b])
        when = f" (t = {since * dt:g} s)" if dt else ""
        return (
            f"safety stop at control step {k}: trial {b}: the tool's line is {float(d_perp[b]) * 1e3:.3g} mm from the port, more than "
            f"twice the {safety.incision_radius * 1e3:g} mm incision radius; it left the incision at step {since}{when} "
            "(safety.on_divergence=warn runs on)"
        )

    def judge_command(
        self, command: Command, pose: torch.Tensor, flags: torch.Tensor, x_aim: torch.Tensor, network, k: int
    ) -> tuple[Command, torch.Tensor]:
        """The safety monitor on the command actually sent for the (judged) controller ``pose`` → (the
        command: under ``hold``, where it violates, the pose itself without the compensation's offset; the
        flags with the command's bits).

        Bits: CLAMPED (a joint was clamped), COMMAND_INCISION (the pose the command brings the arm to, the
        command less the servo error its offset counters, would put the tool's line outside the incision:
        what the clamp or a wound-up offset does to the solution), DIVERGED (the arm has not followed its
        command for the monitor's ``divergence_periods``)."""
        safety, cell = network.safety, network.cell
        if self._guard is None:
            self._guard = DivergenceGuard(safety)
        flange, tip = self.tool_points(command.pose)
        outside = evaluate(flange, tip, x_aim, cell.rcm_point, 0.0).d_perp_sq.sqrt() > safety.incision_radius
        diverged = self._guard.update(command.servo_error)
        flags = flags | command.clamped.any(-1).int() * CLAMPED | outside.int() * COMMAND_INCISION | diverged.int() * DIVERGED
        violating = outside | diverged
        hold = safety.on_violation == "hold"
        if hold and bool(violating.any()):
            command = self.commands.withdraw(command, pose, violating)
            flags = flags | violating.int() * HELD
        if safety.on_violation != "stop":  # stop raises once the step is recorded
            for bit, now in ((COMMAND_INCISION, outside), (DIVERGED, diverged)):
                before = self._events.get(bit)
                entering = now if before is None else now & ~before
                if bool(entering.any()):
                    action = " (safety.on_violation=hold: the controller's pose is sent without the compensation)" if hold else ""
                    warnings.warn(f"step {k}: {safety.describe(entering.int() * bit, bit)}{action}", stacklevel=3)
                self._events[bit] = now
        return command, flags

    def hold_at_start(self, theta: torch.Tensor) -> None:
        """Put the plant at rest at the start pose and hold it there for ``hold_steps`` control periods,
        as a real arm waits at its start pose: the servo's static error (an unknown payload's sag) is
        measured and compensated before the path begins."""
        self.plant.reset(theta)
        self.restart(theta)
        if self.compensation is None:
            return
        for _ in range(self.hold_steps):
            measured = self.plant.measure() if self.faults is None else self.faults.measure(0, False, holding=True)[0]
            sent = self.commands(theta, measured, self._saturated, count=False).sent
            self.commands.commit(sent)
            self.plant.command(sent)
            self._saturated = self.advance(sent).get("saturated")

    def restart(self, theta: torch.Tensor) -> None:
        """Start the command path and the loop's memories afresh at the arm's joints ``theta`` (B, m), where
        the arm is (after :meth:`hold_at_start`'s reset, or after a real arm's states came back)."""
        self.commands.reset(theta)
        self._saturated, self._guard, self._events, self._left = None, None, {}, None
        if self.faults is not None:
            self.faults.reset(theta)

    def checkpoint_state(self) -> dict:
        """What the loop must keep across a checkpoint: the plant's state, the command path's, the fault
        monitor's, and its own memories (the last period's saturation, the divergence count, the warnings)."""
        return {
            "plant": self.plant.state(),
            "commands": self.commands.state(),
            "saturated": self._saturated,
            "guard": None if self._guard is None else self._guard.state(),
            "events": dict(self._events),
            "left": self._left,
            "faults": None if self.faults is None else self.faults.state(),
        }

    def load_checkpoint_state(self, state: dict, network) -> None:
        """Restore the plant, the command path, the counters and the fault reaction from a checkpoint."""
        self.plant.load_state(state["plant"])
        self.commands.load_state(state["commands"])
        self._saturated, self._events, self._left = state["saturated"], dict(state["events"]), state.get("left")
        self._guard = None
        if state["guard"] is not None:
            self._guard = DivergenceGuard(network.safety)
            self._guard.load_state(state["guard"])
        if self.faults is not None:
            self.faults.load_state(state["faults"], network)

    def references(self, recorder: Recorder, k: int, record: bool, lookahead: int):
        """x_r(k) and the point ``lookahead`` steps further along (the lead-in runs into the path)."""
        path = recorder.buffers["reference"]
        if self.stream is not None and record:
            self.stream.fill(recorder, k)
        if record:
            return path[k], path[min(k + lookahead, path.shape[0] - 1)]
        lead = recorder.lead_in
        ahead = k + lookahead
        return lead[k], lead[ahead] if ahead < lead.shape[0] else path[min(ahead - lead.shape[0], path.shape[0] - 1)]

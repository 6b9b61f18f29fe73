"""The recurrent network in time: a controller unrolled over T control steps × K iterations.

Before the trajectory starts, a settling (insertion) phase brings the tip from a home pose to x_r(0)
with the tool through the incision. Then each of T control steps runs K iterations of the cell
against that step's reference. Everything is stacked into (T, B, ...) tensors, preallocated once, so
memory does not grow with Python objects per step. Observers receive each step; this module never
imports a logger. The loop closed around a physics plant lives in :mod:`.closed_loop`.
"""

from __future__ import annotations

import contextlib
import math
import warnings
from collections.abc import Sequence

import torch
from torch import nn

from .. import presets
from ..controller import Controller
from ..errors import ConfigError, NonFiniteError, RunInterrupted, ShapeError, require
from ..grad import check_backward, detach_state, implicit_joints
from ..objective import evaluate
from ..plant.command import CommandLimits
from .closed_loop import ClosedLoop
from .records import PLANT_FIELDS, Observer, Recorder, Rollout, StepRecord, _trial_list
from .safety import HELD, INCISION, LIMIT_PROXIMITY, LOST_TRACKING, UNSOLVED, SafetyMonitor
from .schedule import RCMWeightSchedule
from .settle import SettleOptions, settle


class UnrolledNetwork(nn.Module):
    """The controller cell unrolled over T control steps × K iterations per step.

    Args:
        cell: the :class:`~baornn_torch.controller.Controller` run along the trajectory (a
            :class:`~baornn_torch.cell.BAORNNCell` or a Jacobian baseline).
        iterations_per_step: K, cell iterations per control step.
        settle_cell: the cell used for insertion (default: :func:`~baornn_torch.presets.settling`).
        settle_options: tolerances and cap of the insertion phase.
        dt: seconds per control step. When set, joint velocity limits hold: each control step keeps
            |Δθ| ≤ θ̇_max·dt, enforced inside the projection (BAORNN family) or by clamping (baselines).
        rcm_schedule: adaptive Λ (:class:`RCMWeightSchedule`), or None for a constant Λ.
        safety: a :class:`SafetyMonitor`, or None.
        plant: a physics :class:`~baornn_torch.plant.Plant` to close the loop around (None: the kinematic
            plant, where the arm is where it was commanded).
        rebase: with a plant, re-base the controller's state on the measured joints each control step.
        compensation: with a plant, the :class:`~baornn_torch.plant.ServoCompensation` the measured joints
            drive, added to each command, or None. Neither: the controller's own kinematic trajectory is
            replayed into the plant (open loop).
        hold_steps: with a compensated plant, control periods the arm holds its start pose before the
            run (its static error is measured and compensated meanwhile).
        command_margin: with a plant, every command sent stays this far [rad] inside the joint limits
            (and within θ̇_max per period of the last), whatever the controller and the compensation ask.
        keep_out: the zones whose clearance is recorded (default: the controller's own; give them for a
            controller that does not honour zones, to measure what it does).
        monitor: with a plant, the :class:`~baornn_torch.plant.monitor.FaultMonitor` judging each reading
            (see :mod:`.faults`), or None.
        servo_law: with a plant, a :class:`~baornn_torch.plant.servo_law.ServoLaw` whose inverse each command
            is (``plant.feedback=invert``: the command leads the servo's lag), or None.
        backward: how gradients reach ``reference`` and ``port`` where they require grad (the kinematic
            plant only): ``"implicit"`` (the default; no graph of the iterations, each solved step's joints
            carry the task's least-norm implicit gradient, :mod:`baornn_torch.grad`), ``"unrolled"``
            (autograd through the recorded steps' iterations as they ran; settling and the lead-in run
            without a graph) or ``"none"`` (no graph at all).
        truncate: with ``backward="unrolled"``, control steps per graph window (None: the whole run).
        gradient_tolerance: [m] the residual below which a step counts as solved (implicit).
        on_unconverged: ``"warn"``, ``"zero"`` or ``"raise"`` at unsolved steps (implicit).
    """

    def __init__(
        self,
        cell: Controller,
        iterations_per_step: int = 1,
        settle_cell: nn.Module | None = None,
        settle_options: SettleOptions = SettleOptions(),
        dt: float | None = None,
        rcm_schedule: RCMWeightSchedule | None = None,
        safety: SafetyMonitor | None = None,
        plant=None,
        rebase: bool = False,
        compensation=None,
        hold_steps: int = 0,
        command_margin: float = 0.01,
        keep_out: nn.Module | None = None,
        monitor=None,
        servo_law=None,
        backward: str = "implicit",
        truncate: int | None = None,
        gradient_tolerance: float = 1e-6,
        on_unconverged: str = "warn",
    ) -> None:
        super().__init__()
        check_backward(backward, truncate)
        require(
            backward != "unrolled" or plant is None or plant.exact,
            ConfigError,
            "backward='unrolled' needs the kinematic plant: autograd does not run through a physics plant",
        )
        self.backward, self.truncate = backward, truncate
        self.gradient_tolerance, self.on_unconverged = float(gradient_tolerance), on_unconverged
        self.converged: torch.Tensor | None = None  # (T, B) of the last implicit run with a gradient: the step was solved
        require(
            int(iterations_per_step) == iterations_per_step and iterations_per_step >= 1,
            ConfigError,
            f"iterations_per_step must be an integer >= 1, got {iterations_per_step!r}",
        )
        require(dt is None or (math.isfinite(dt) and dt > 0), ConfigError, f"dt must be > 0 s, got {dt!r}")
        self.cell = cell
        self.rest_port = cell.rcm_point.detach().clone()  # P_rcm(0): a moving port starts each run from here
        self.keep_out = keep_out if keep_out is not None else cell.keep_out
        if settle_cell is None:
            settle_cell = presets.settling(cell.kinematics, cell.rcm_point)
        self.settle_cell = settle_cell
        self.iterations_per_step = int(iterations_per_step)
        self.settle_options = settle_options
        self.dt = dt
        self.rcm_schedule = rcm_schedule
        self.safety = safety
        self.unsolved: torch.Tensor | None = None
        self.locked: tuple[torch.Tensor, torch.Tensor] | None = None  # (mask, angle) of joints taken out
        # the kinematic plant (exact: the arm is where it was commanded) is the rollout's own ideal loop
        self.plant = None if plant is None or plant.exact else plant
        self.closed_loop = None
        if self.plant is not None:
            # the servo is commanded once per plant period: the velocity clamp's reach is θ̇_max times that
            limits = CommandLimits.of(cell.kinematics, getattr(self.plant, "dt", dt), command_margin)
            self.closed_loop = ClosedLoop(self.plant, limits, rebase, compensation, hold_steps, monitor, servo_law)
        require(
            rcm_schedule is None or cell.adapts_rcm_weight,
            ConfigError,
            "adaptive Λ (rcm_weight_schedule=adaptive) needs a BAORNN-family controller",
        )

    @property
    def loop_wall_s(self) -> float:
        """Wall time of the recorded steps of a plant loop (for its real-time factor); 0 without a plant."""
        return 0.0 if self.closed_loop is None else self.closed_loop.wall_s

    def allocate(self, reference: torch.Tensor, m: int, port: torch.Tensor) -> dict[str, torch.Tensor]:
        """The run's (T, B, ...) record arrays for ``reference`` (T, B, 3), NaN until written."""
        steps, batch = reference.shape[:2]
        like = reference
        empty = lambda *shape: torch.full(shape, float("nan"), dtype=like.dtype, device=like.device)  # noqa: E731
        return {
            "theta": empty(steps, batch, m),
            "tip": empty(steps, batch, 3),
            "flange": empty(steps, batch, 3),
            "reference": reference.clone(),
            "rcm_point": port.expand(steps, batch, 3).clone(),
            "tracking_error": empty(steps, batch),
            "d_perp": empty(steps, batch),
            "kappa": empty(steps, batch),
            "g": empty(steps, batch),
            "acceptance": empty(steps, batch),
            "rcm_weight": empty(steps, batch),
            "safety_flags": torch.zeros(steps, batch, dtype=torch.int32, device=like.device),
            "clearance": torch.full((steps, batch), float("inf"), dtype=like.dtype, device=like.device),
            **({name: empty(steps, batch, m) for name in PLANT_FIELDS} if self.plant is not None else {}),
        }

    def _velocity_box(self, theta: torch.Tensor):
        if self.dt is None:
            return None
        kin = self.cell.kinematics
        reach = kin.velocity_limit * self.dt
        lower, upper = torch.maximum(theta - reach, kin.lower), torch.minimum(theta + reach, kin.upper)
        if self.locked is not None:  # a locked joint's box is closed at its angle
            mask, angle = self.locked
            lower, upper = torch.where(mask, angle, lower), torch.where(mask, angle, upper)
        return lower, upper

    def lock_joints(self, mask: torch.Tensor, angle: torch.Tensor) -> None:
        """Take the joints ``mask`` (B, m) out of the controller: their bounds are closed at ``angle`` (B, m)
        from the next control step on (a locked joint; see :mod:`.faults`)."""
        like = self.cell.kinematics.lower
        self.locked = (mask.to(like.device), angle.to(like))

    def step(self, state, x_ref: torch.Tensor):
        """One control step of the controller: its per-step layer (BAORNN+'s curvature probe and
        prediction; nothing for the others), then K iterations against ``x_ref`` → state, acceptance rate."""
        bounds = self._velocity_box(state.theta)
        compiled = getattr(self.cell, "compiled", None)
        if compiled is not None and self.iterations_per_step in compiled.ticks:  # the whole tick as one graph
            self.unsolved = None
            state, accepted = self.cell.tick(state, x_ref, self.iterations_per_step, bounds=bounds)
            return state, accepted.to(state.theta.dtype) / self.iterations_per_step
        state, _ = self.cell.begin_control_step(state, x_ref, bounds=bounds)
        accepted = torch.zeros(state.theta.shape[0], dtype=state.theta.dtype, device=state.theta.device)
        self.unsolved = None  # (B,) where a controller that can find no admissible step (the QP peer) held
        for _ in range(self.iterations_per_step):
            state, info = self.cell(state, x_ref, bounds=bounds)
            accepted = accepted + info.accepted
            infeasible = self.cell.unsolved(info)
            if infeasible is not None:
                self.unsolved = infeasible if self.unsolved is None else self.unsolved | infeasible
        return state, accepted / self.iterations_per_step

    def run_steps(self, state, recorder: Recorder, start: int, stop: int, observers: Sequence[Observer] = (), record: bool = True):
        """Run control steps ``start``..``stop-1`` from ``state``, writing into the recorder's buffers.

        Each step is three phases: the controller's step, the Λ schedule, then the record (safety
        monitor, buffers, observers). With ``record`` False (the lead-in) nothing is recorded: only the
        state and its motion advance.
        """
        if self.closed_loop is not None:
            return self.closed_loop.run_steps(self, state, recorder, start, stop, observers, record)
        for k in range(start, stop):
            x_ref = recorder.buffers["reference"][k] if record else recorder.lead_in[k]
            if self.truncate is not None and record and k % self.truncate == 0:
                state = detach_state(state)  # the unrolled graph's window starts here
            self.move_port(recorder, k, record)
            state, acceptance = self.step(state, x_ref)
            weight = self.cell.rcm_weight  # the Λ this step ran with
            geom = evaluate(state.flange, state.tip, x_ref, self.cell.rcm_point, weight)
            self.schedule_rcm_weight(weight, geom)
            if not record:
                recorder.state = state
                continue
            executed, flags = self.judge(state, geom, x_ref, recorder, k)
            if flags is not None and bool((flags & HELD).any()):
                geom = evaluate(executed[2], executed[1], x_ref, self.cell.rcm_point, weight)
            self.record_step(k, executed, geom, weight, x_ref, acceptance, recorder, observers, state, flags)
        return state

    def port_at(self, recorder: Recorder, k: int, record: bool) -> torch.Tensor:
        """P_rcm (B, 3) at recorded step ``k``, or at the ``k``-th lead-in step (``record`` False; past the
        lead-in, the recorded steps go on), the last step's beyond the end."""
        steps = recorder.buffers["rcm_point"]
        if record:
            return steps[min(k, steps.shape[0] - 1)]
        lead = recorder.lead_in_port
        return lead[k] if k < lead.shape[0] else steps[min(k - lead.shape[0], steps.shape[0] - 1)]

    def move_port(self, recorder: Recorder, k: int, record: bool, lookahead: int = 0) -> None:
        """Give the controller the port of step ``k`` + ``lookahead`` when it moves; a fixed port is never touched."""
        if recorder.moving_port:
            self.cell.set_rcm_point(self.port_at(recorder, k + lookahead, record), in_place=self.backward != "unrolled")

    def schedule_rcm_weight(self, weight: torch.Tensor, geom) -> None:
        """Adaptive Λ, after the step (never inside an iteration, so Theorem 1 holds)."""
        if self.rcm_schedule is not None:
            self.cell.set_rcm_weight(self.rcm_schedule.update(weight.expand_as(geom.g), geom.d_perp_sq.sqrt()))

    def record_step(
        self,
        k: int,
        pose,
        geom,
        weight,
        x_ref,
        acceptance,
        recorder: Recorder,
        observers: Sequence[Observer],
        state,
        flags=None,
        plant_readings=None,
    ) -> None:
        """Buffers and observers of recorded step k, for the executed ``pose`` (θ, tip, flange) with its
        ``geom``; ``state`` is the controller's, which a checkpoint keeps."""
        buffers = recorder.buffers
        theta, tip, flange = pose
        step_record = StepRecord(
            step=k,
            theta=theta,
            tip=tip,
            reference=x_ref,
            tracking_error=geom.tracking_sq.sqrt(),
            d_perp=geom.d_perp_sq.sqrt(),
            kappa=geom.kappa,
            g=geom.g,
            acceptance=acceptance,
            flags=flags,
            plant=plant_readings,
        )
        buffers["theta"][k], buffers["tip"][k], buffers["flange"][k] = theta, tip, flange
        for name in ("tracking_error", "d_perp", "kappa", "g", "acceptance"):
            buffers[name][k] = getattr(step_record, name)
        buffers["rcm_weight"][k] = weight.expand_as(geom.g)
        if flags is not None:
            buffers["safety_flags"][k] = flags
        if self.keep_out is not None:  # clearance of the executed pose from the keep-out zones
            buffers["clearance"][k] = self.keep_out(self.cell.kinematics.link_points(theta))[1]
        recorder.steps_done, recorder.state = k + 1, state
        for observer in observers:
            observer.on_step(step_record)
        if self.safety is not None and self.safety.stops_on(flags):
            raise RunInterrupted(f"safety stop at control step {k}: {self.safety.describe(flags)}")

    def judge(self, state, geom, x_ref, recorder: Recorder, k: int):
        """Safety flags of step k and the pose the arm executes (the held one under ``hold``)."""
        if self.safety is None:
            return (state.theta, state.tip, state.flange), None
        safety, kin = self.safety, self.cell.kinematics
        d_perp = geom.d_perp_sq.sqrt()
        incision = d_perp > safety.incision_radius
        near_limit = ((state.theta - kin.lower < safety.limit_margin) | (kin.upper - state.theta < safety.limit_margin)).any(-1)
        lost = geom.tracking_sq.sqrt() > safety.lost_tracking
        flags = incision.int() * INCISION + near_limit.int() * LIMIT_PROXIMITY + lost.int() * LOST_TRACKING
        if self.unsolved is not None:
            flags = flags + self.unsolved.int() * UNSOLVED
            entering = self.unsolved & ~recorder.unsolved if recorder.unsolved is not None else self.unsolved
            if bool(entering.any()) and safety.on_violation != "stop":
                warnings.warn(
                    f"step {k}: {_trial_list(entering)}: no step meets the controller's hard constraints "
                    "(an infeasible QP); the pose is held",
                    stacklevel=3,
                )
            recorder.unsolved = self.unsolved
        executed = (state.theta, state.tip, state.flange)
        if safety.on_violation == "hold":
            if recorder.safe is None:
                recorder.safe = (recorder.theta_settled.clone(), *self._pose(recorder.theta_settled))
            hold = incision
            executed = tuple(torch.where(hold.unsqueeze(-1), old, new) for old, new in zip(recorder.safe, executed, strict=True))
            recorder.safe = executed
            flags = flags + hold.int() * HELD
        elif safety.on_violation == "warn":
            entering = incision & ~recorder.violating if recorder.violating is not None else incision
            if bool(entering.any()):
                warnings.warn(
                    f"step {k}: {_trial_list(entering)} left the incision (d_perp > {safety.incision_radius * 1e3:g} mm)", stacklevel=3
                )
        recorder.violating = incision
        return executed, flags

    def _pose(self, theta):
        flange, tip = self.cell.kinematics.tool_points(theta)
        return tip, flange

    def prepare(self, theta_home, reference, start_reference=None, observers=(), recorder=None, lead_in=None, port=None, lead_in_port=None):
        """Validate, settle and lead in: → (the state to start the recorded steps from, reference (T, B, 3)).

        Fills ``recorder`` (settle report, settled pose, motion so far, allocated buffers).
        """
        recorder = recorder if recorder is not None else Recorder()
        self.locked = None  # every run starts with all its joints
        require(
            isinstance(reference, torch.Tensor) and reference.dim() in (2, 3) and reference.shape[-1] == 3,
            ShapeError,
            f"reference must have shape (T, 3) or (T, B, 3), got {tuple(getattr(reference, 'shape', ()))}",
        )
        batch = theta_home.shape[0]
        if reference.dim() == 2:
            reference = reference.unsqueeze(1).expand(-1, batch, 3)
        require(reference.shape[1] == batch, ShapeError, f"reference has {reference.shape[1]} trials, theta_home has {batch}")
        require(
            bool(torch.isfinite(reference).all()),
            NonFiniteError,
            f"reference contains NaN or infinite values at {torch.nonzero(~torch.isfinite(reference))[:3].tolist()} (step, trial, axis); it must be finite",
        )
        start = reference[0] if start_reference is None else start_reference
        rest = self.rest_port.expand(batch, 3)  # P_rcm(0): the port the controller was built at
        port = _per_trial("port", port, reference.shape[0], batch)
        recorder.moving_port, recorder.lead_in_port = port is not None, None
        settle_port = rest
        if lead_in is not None:
            lead_in = lead_in.unsqueeze(1).expand(-1, batch, 3) if lead_in.dim() == 2 else lead_in
            recorder.lead_in = torch.cat([lead_in[1:], start.expand(batch, 3).unsqueeze(0)])
            target = lead_in[0]
            if port is not None:
                lead_in_port = _per_trial("lead_in_port", lead_in_port, lead_in.shape[0], batch)
                require(
                    lead_in_port is not None, ShapeError, "a moving port with a lead-in needs lead_in_port, the port at each lead-in point"
                )
                recorder.lead_in_port = torch.cat([lead_in_port[1:], rest.unsqueeze(0)])
                settle_port = lead_in_port[0]
        else:
            target = start
        if port is not None or getattr(self.cell, "_owns_rcm_point", False):
            # settling and the controller's first state meet the port where settling ends (a run after one
            # with a moving port starts from the rest point again)
            self.settle_cell.set_rcm_point(settle_port)
            self.cell.set_rcm_point(settle_port)
        state, report = settle(self.settle_cell, theta_home, target, self.settle_options)
        for observer in observers:
            observer.on_settled(report)
        recorder.settle = report
        state = self.cell.initial_state(state.theta, target)
        recorder.buffers = self.allocate(reference, theta_home.shape[1], rest if port is None else port)
        if self.closed_loop is not None:
            self.closed_loop.hold_at_start(state.theta)
        if recorder.lead_in is not None:
            state = self.run_steps(state, recorder, 0, recorder.lead_in.shape[0], record=False)
        recorder.theta_settled = state.theta.clone()
        recorder.state = state
        return state, reference

    def forward(
        self,
        theta_home: torch.Tensor,
        reference: torch.Tensor,
        start_reference: torch.Tensor | None = None,
        observers: Sequence[Observer] = (),
        recorder: Recorder | None = None,
        lead_in: torch.Tensor | None = None,
        port: torch.Tensor | None = None,
        lead_in_port: torch.Tensor | None = None,
        tool_length: torch.Tensor | None = None,
    ) -> Rollout:
        """Settle from ``theta_home`` (B, m), then track ``reference`` (T, B, 3) or (T, 3).

        ``start_reference`` is x_r(0), the settling target (default: the first reference point).
        ``lead_in`` (L, B, 3) or (L, 3), the path's points just before its start: settling then aims
        at lead_in[0] and the controller runs, unrecorded, through lead_in[1:] and x_r(0), so the
        arm starts the recorded steps already in motion (the predictive robot needs a velocity).
        ``port`` (T, B, 3) or (T, 3): P_rcm at each recorded step, for a port that moves (the controller's
        own is P_rcm at x_r(0)); with a lead-in, ``lead_in_port`` likewise at each lead-in point. The
        controller is given each step's port through ``set_rcm_point``; None: the port stays where it is.
        Pass a :class:`Recorder` to keep the steps done so far if the run is stopped part-way.
        ``tool_length``: a 0-d tensor equal to the tool's L, given only for its (implicit) gradient.
        A run that asks no gradient runs in ``torch.inference_mode()``: the same bits as with autograd
        recording, 13 to 18 % faster eager (the paper's cell, measured once), and its rollout still ordinary tensors.
        """
        recorder = recorder if recorder is not None else Recorder()
        wants = (
            self.backward == "implicit"
            and torch.is_grad_enabled()
            and any(isinstance(t, torch.Tensor) and t.requires_grad for t in (reference, port, tool_length))
        )
        require(
            not wants or self.plant is None,
            ConfigError,
            "gradients through a rollout need the kinematic plant: a physics plant's joints are not the controller's solution",
        )
        # no gradient asked of the run: inference mode, no autograd bookkeeping in any op
        inference = not wants and self.backward != "unrolled" and not torch.is_inference_mode_enabled()
        without_graph = torch.inference_mode if inference else torch.no_grad
        with without_graph():  # settling and the lead-in: the recorded steps start from a constant state
            state, expanded = self.prepare(theta_home, reference, start_reference, observers, recorder, lead_in, port, lead_in_port)
        with contextlib.nullcontext() if self.backward == "unrolled" else without_graph():
            if self.backward == "unrolled":  # the steps read the inputs themselves, with their graphs
                recorder.buffers["reference"] = reference.unsqueeze(1).expand_as(expanded) if reference.dim() == 2 else reference
                if port is not None:
                    recorder.buffers["rcm_point"] = port.unsqueeze(1).expand_as(expanded) if port.dim() == 2 else port
            self.run_steps(state, recorder, 0, expanded.shape[0], observers)
            rollout = recorder.rollout()
        if inference:
            rollout = _ordinary(rollout)
        if wants:
            rollout = self._implicit(rollout, reference, port, tool_length)
        for observer in observers:
            observer.on_end(rollout)
        return rollout

    def _implicit(self, rollout: Rollout, reference: torch.Tensor, port: torch.Tensor | None, tool_length) -> Rollout:
        """The rollout's joints of the steps run, with the implicit gradient in ``reference``, ``port`` and
        ``tool_length``."""
        n, batch = rollout.steps_done, rollout.theta.shape[1]
        reference = reference.unsqueeze(1).expand(-1, batch, 3) if reference.dim() == 2 else reference
        if port is None:
            port = self.cell.rcm_point.expand(batch, 3).unsqueeze(0)  # the fixed port (no gradient asked of it)
        else:
            port = (port.unsqueeze(1).expand(-1, batch, 3) if port.dim() == 2 else port)[:n]
        solved = implicit_joints(
            self.cell.kinematics,
            rollout.theta[:n],
            reference[:n],
            port,
            tool_length,
            self.gradient_tolerance,
            self.on_unconverged,
            stacklevel=5,
        )
        self.converged = solved.converged
        return rollout._replace(theta=torch.cat([solved.theta, rollout.theta[n:]]))


def _ordinary(value):
    """``value``'s tensors, in tuples and dicts, copied out of inference mode: a caller may then take
    gradients through them or change them in place."""
    if isinstance(value, torch.Tensor):
        return value.clone() if value.is_inference() else value
    if isinstance(value, dict):
        return {key: _ordinary(item) for key, item in value.items()}
    if isinstance(value, tuple):
        items = [_ordinary(item) for item in value]
        return type(value)(*items) if hasattr(value, "_fields") else tuple(items)
    return value


def _per_trial(name: str, points, steps: int, batch: int):
    """``points`` (N, 3) or (N, B, 3) as (N, B, 3), checked; None stays None."""
    if points is None:
        return None
    require(
        isinstance(points, torch.Tensor) and points.dim() in (2, 3) and points.shape[0] == steps and points.shape[-1] == 3,
        ShapeError,
        f"{name} must have shape ({steps}, 3) or ({steps}, {batch}, 3), got {tuple(getattr(points, 'shape', ()))}",
    )
    points = points.unsqueeze(1).expand(-1, batch, 3) if points.dim() == 2 else points
    require(points.shape[1] == batch, ShapeError, f"{name} has {points.shape[1]} trials, theta_home has {batch}")
    require(bool(torch.isfinite(points).all()), NonFiniteError, f"{name} contains NaN or infinite values; it must be finite")
    return points

"""Unroll a controller cell over a reference trajectory: the recurrent network in time.

Before the trajectory starts, a settling (insertion) phase brings the tip from a home pose to x_r(0)
with the tool through the incision. Then each of T control steps runs K iterations of the cell
against that step's reference. Everything is stacked into (T, B, ...) tensors, preallocated once, so
memory does not grow with Python objects per step. Observers receive each step; this module never
imports a logger.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import nn

from . import presets
from .controller import Controller
from .errors import ConfigError, NonFiniteError, RunInterrupted, SettleError, ShapeError, require
from .layers import kappa_admissible
from .objective import evaluate
from .state import CellState


class SettleReport(NamedTuple):
    """Outcome of the insertion phase, each (B,)."""

    settled: torch.Tensor  # bool: tolerances met with κ ∈ [0, 1]
    iterations: torch.Tensor  # iterations each trial needed (the cap where it did not settle)
    restarts: torch.Tensor  # how often the trial was restarted after stalling
    tracking_error: torch.Tensor  # [m] at the end of settling
    d_perp: torch.Tensor  # [m]
    kappa: torch.Tensor


class StepRecord(NamedTuple):
    """What an observer gets after control step ``step`` (0-based), each (B, ...)."""

    step: int
    theta: torch.Tensor
    tip: torch.Tensor
    reference: torch.Tensor
    tracking_error: torch.Tensor
    d_perp: torch.Tensor
    kappa: torch.Tensor
    g: torch.Tensor
    acceptance: torch.Tensor  # fraction of the K iterations the if-gate accepted
    flags: torch.Tensor | None = None  # safety bits (see SafetyMonitor), when a monitor runs
    # with a physics plant, per-trial (B,) readings: torque_fraction (peak |τ|/τ_max), servo_lag_rad
    # (peak |q_d − q|) and command_gap_mm (commanded tip against the simulated arm's)
    plant: dict[str, torch.Tensor] | None = None


class Rollout(NamedTuple):
    """A whole run, stacked over control steps: (T, B, ...) tensors plus the settling report.

    ``steps_done`` < T marks a partial run (stopped early); rows past it are not valid.
    """

    theta: torch.Tensor  # (T, B, m)
    tip: torch.Tensor  # (T, B, 3)
    flange: torch.Tensor  # (T, B, 3)
    reference: torch.Tensor  # (T, B, 3)
    tracking_error: torch.Tensor  # (T, B) [m]
    d_perp: torch.Tensor  # (T, B) [m]
    kappa: torch.Tensor  # (T, B)
    g: torch.Tensor  # (T, B)
    acceptance: torch.Tensor  # (T, B)
    rcm_weight: torch.Tensor  # (T, B) Λ in force at each step (changes only under adaptive Λ)
    safety_flags: torch.Tensor  # (T, B) int bits: 1 incision, 2 limit proximity, 4 lost tracking, 8 held
    clearance: torch.Tensor  # (T, B) min clearance from the keep-out zones [m] (inf without zones)
    settle: SettleReport
    theta_settled: torch.Tensor  # (B, m) the pose the trajectory started from
    steps_done: int
    # with a physics plant, its stacked records (T, B, m) by PLANT_FIELDS name; None on the kinematic plant
    plant: dict[str, torch.Tensor] | None = None

    def valid(self) -> Rollout:
        """The rollout cut to the steps that were run."""
        n = self.steps_done
        plant = None if self.plant is None else {name: value[:n] for name, value in self.plant.items()}
        return self._replace(plant=plant, **{f: getattr(self, f)[:n] for f in STACKED_FIELDS})


#: The (T, B, ...) fields of a Rollout: the recorder's buffers and the arrays of rollout.npz.
STACKED_FIELDS = (
    "theta", "tip", "flange", "reference", "tracking_error", "d_perp", "kappa", "g", "acceptance",
    "rcm_weight", "safety_flags", "clearance",
)
#: The (T, B, m) records of a physics plant: the command sent (after servo compensation), the joints
#: as measured (encoder noise included), the peak |τ| of the period [N m] and the servo's peak
#: |q_d − q| over the period [rad]. θ, tip and flange are then the simulated arm's true pose.
PLANT_FIELDS = ("commanded", "measured", "torque", "servo_lag")


class Observer:
    """Receives the rollout as it runs. Override what you need; every hook is optional."""

    def on_settled(self, report: SettleReport) -> None:
        pass

    def on_step(self, record: StepRecord) -> None:
        pass

    def on_end(self, rollout: Rollout) -> None:
        pass


@dataclass
class SettleOptions:
    """Tolerances and cap of the insertion phase."""

    tracking_tolerance: float = 5e-5  # m
    rcm_tolerance: float = 5e-5  # m
    max_iterations: int = 30000
    check_every: int = 200  # iterations between (host-syncing) convergence checks
    restart_stalled: bool = True  # restart a trial whose g stopped falling from a perturbed home pose
    stall_ratio: float = 0.99  # stalled: g fell by less than 1 % over one check window
    restart_spread: float = 0.5  # std of the home-pose perturbation of a first restart [rad]; it grows with each
    # further restart of the same trial (× 1, 2, 3, ...), so a trial searches ever wider basins
    seed: int = 0  # seed of the restart perturbations

    def __post_init__(self) -> None:
        for name in ("tracking_tolerance", "rcm_tolerance"):
            value = getattr(self, name)
            require(math.isfinite(value) and value > 0, ConfigError, f"settle.{name} must be > 0 m, got {value!r}")
        for name in ("max_iterations", "check_every"):
            value = getattr(self, name)
            require(int(value) == value and value >= 1, ConfigError, f"settle.{name} must be an integer >= 1, got {value!r}")


def settle(
    cell: Controller,
    theta_home: torch.Tensor,
    target: torch.Tensor,
    options: SettleOptions = SettleOptions(),
) -> tuple[CellState, SettleReport]:
    """Run ``cell`` on a fixed target until every trial meets the tolerances, or the cap.

    Args:
        cell: the settling cell (its Λ keeps the tool at the incision; its insertion penalty brings
            the tool in when κ ∉ [0, 1] at home).
        theta_home: (B, m) home poses.
        target: x_r(0), (3,) or (B, 3).
    Raises:
        SettleError: no trial settled within ``options.max_iterations``.
    """
    state = cell.initial_state(theta_home, target)
    batch = theta_home.shape[0]
    iterations = torch.full((batch,), options.max_iterations, dtype=torch.long, device=theta_home.device)
    restarts = torch.zeros(batch, dtype=torch.long, device=theta_home.device)
    generator = torch.Generator(device=theta_home.device).manual_seed(options.seed)
    g_before = torch.full_like(state.g, float("inf"))
    done_at = 0
    while True:
        geom = evaluate(state.flange, state.tip, target, cell.rcm_point, 0.0)
        ok = (
            (geom.tracking_sq.sqrt() <= options.tracking_tolerance)
            & (geom.d_perp_sq.sqrt() <= options.rcm_tolerance)
            & kappa_admissible(geom.kappa)
        )
        iterations = torch.where(ok & (iterations == options.max_iterations), done_at, iterations)
        if bool(ok.all()) or done_at >= options.max_iterations:
            break
        # Stalled far from the target (not a slow final approach, which a restart would throw away).
        near = state.g <= 100 * max(options.tracking_tolerance, options.rcm_tolerance) ** 2
        stalled = ~ok & ~near & (state.g > options.stall_ratio * g_before)
        if options.restart_stalled and bool(stalled.any()):
            # a local minimum of g (joint limits, the κ boundary): start that trial again elsewhere
            noise = torch.randn(theta_home.shape, generator=generator, dtype=theta_home.dtype, device=theta_home.device)
            spread = options.restart_spread * (1 + restarts).to(theta_home.dtype).unsqueeze(-1)
            fresh = cell.initial_state(cell.kinematics.clamp(theta_home + spread * noise), target)
            state = type(state)(*(a if a is None else torch.where(_rows(stalled, a), b, a) for a, b in zip(state, fresh, strict=True)))
            restarts = restarts + stalled.long()
        g_before = state.g
        for _ in range(min(options.check_every, options.max_iterations - done_at)):
            state, _ = cell(state, target)
        done_at = min(done_at + options.check_every, options.max_iterations)
    report = SettleReport(
        settled=ok,
        iterations=iterations,
        restarts=restarts,
        tracking_error=geom.tracking_sq.sqrt(),
        d_perp=geom.d_perp_sq.sqrt(),
        kappa=geom.kappa,
    )
    if not bool(ok.any()):
        raise SettleError(
            f"settling found no valid start for any of {batch} trial(s) within {options.max_iterations} iterations "
            f"(best tracking error {float(report.tracking_error.min()) * 1e3:.3f} mm, "
            f"best d_perp {float(report.d_perp.min()) * 1e3:.3f} mm; tolerances "
            f"{options.tracking_tolerance * 1e3:g} mm / {options.rcm_tolerance * 1e3:g} mm): "
            "check that x_r(0) is reachable with the tool through the RCM point, or raise settle.max_iterations"
        )
    if not bool(ok.all()):
        warnings.warn(f"{_trial_list(~ok)} did not settle within {options.max_iterations} iterations; they run on unsettled", stacklevel=2)
    return state, report


def _trial_list(mask: torch.Tensor, show: int = 10) -> str:
    """'trials [1, 5]' or, for many, 'trials [0, 1, ...] (1234 of 10000)': a warning stays one short line."""
    ids = torch.nonzero(mask).flatten().tolist()
    if len(ids) <= show:
        return f"trials {ids}"
    return f"trials {str(ids[:show])[:-1]}, ...] ({len(ids)} of {mask.numel()})"


def _rows(mask: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """Broadcast a (B,) mask over the trailing dimensions of ``like``."""
    return mask.reshape(mask.shape + (1,) * (like.dim() - 1))


class Recorder:
    """Holds a run's stacked buffers while it runs, so a stopped run still yields its steps so far."""

    def __init__(self) -> None:
        self.buffers: dict[str, torch.Tensor] | None = None
        self.steps_done = 0
        self.settle: SettleReport | None = None
        self.theta_settled: torch.Tensor | None = None
        self.state: CellState | None = None  # the controller's state after the last completed step
        self.lead_in: torch.Tensor | None = None  # (L, B, 3) unrecorded steps before the start
        self.safe = None  # the last executed (safe) pose under safety.on_violation=hold
        self.violating: torch.Tensor | None = None

    def rollout(self) -> Rollout | None:
        """The rollout so far (``steps_done`` may be < T), or None before settling finished."""
        if self.buffers is None or self.settle is None:
            return None
        stacked = {name: self.buffers[name] for name in STACKED_FIELDS}
        plant = {name: self.buffers[name] for name in PLANT_FIELDS if name in self.buffers} or None
        return Rollout(**stacked, settle=self.settle, theta_settled=self.theta_settled, steps_done=self.steps_done, plant=plant)


@dataclass
class RCMWeightSchedule:
    """Adaptive Λ (``controller.rcm_weight_schedule=adaptive``), per trial, after every control step.

    Λ ← min(Λ·``raise_factor``, ``maximum``) when d⊥ > ``raise_at``·r (the tool nears the incision edge);
    Λ ← max(Λ·``relax_factor``, ``minimum``) when d⊥ < ``relax_at``·r (well inside); unchanged between.
    The rule never acts inside an iteration, so Theorem 1 (fixed reference, fixed Λ) is untouched.
    """

    incision_radius: float
    initial: float = 1.0
    minimum: float = 0.5
    maximum: float = 100.0
    raise_at: float = 0.5
    relax_at: float = 0.25
    raise_factor: float = 1.25
    relax_factor: float = 0.97

    def __post_init__(self) -> None:
        require(
            0 <= self.minimum <= self.initial <= self.maximum and self.raise_factor >= 1 and 0 < self.relax_factor <= 1
            and 0 <= self.relax_at < self.raise_at,
            ConfigError,
            f"adaptive Λ needs 0 <= minimum <= initial <= maximum, raise_factor >= 1, 0 < relax_factor <= 1 and "
            f"relax_at < raise_at; got {self}",
        )

    def update(self, weight: torch.Tensor, d_perp: torch.Tensor) -> torch.Tensor:
        up = (weight * self.raise_factor).clamp(max=self.maximum)
        down = (weight * self.relax_factor).clamp(min=self.minimum)
        return torch.where(d_perp > self.raise_at * self.incision_radius, up, torch.where(d_perp < self.relax_at * self.incision_radius, down, weight))


#: Bits of the safety monitor's per-step flags.
INCISION, LIMIT_PROXIMITY, LOST_TRACKING, HELD = 1, 2, 4, 8


@dataclass
class SafetyMonitor:
    """Per-step safety flags, and what to do on an incision violation (``safety.on_violation``).

    * ``warn``: flag it and warn (once each time a trial enters violation).
    * ``hold``: the arm holds its last safe pose until the controller's solution meets the constraint
      again; the controller keeps computing, the executed (recorded) pose does not move meanwhile.
    * ``stop``: stop the run (:class:`~baornn_torch.errors.RunInterrupted`); partial results are kept.
    """

    incision_radius: float
    on_violation: str = "warn"
    limit_margin: float = 0.035  # rad (2°) from a joint limit counts as limit proximity
    lost_tracking: float = 0.005  # m: a tracking error above this counts as lost tracking

    def __post_init__(self) -> None:
        require(self.on_violation in ("hold", "warn", "stop"), ConfigError,
                f"safety.on_violation must be hold, warn or stop, got {self.on_violation!r}")
        require(self.incision_radius > 0 and self.limit_margin >= 0 and self.lost_tracking > 0, ConfigError,
                f"safety thresholds must be positive, got {self}")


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
    ) -> None:
        super().__init__()
        require(
            int(iterations_per_step) == iterations_per_step and iterations_per_step >= 1,
            ConfigError,
            f"iterations_per_step must be an integer >= 1, got {iterations_per_step!r}",
        )
        require(dt is None or (math.isfinite(dt) and dt > 0), ConfigError, f"dt must be > 0 s, got {dt!r}")
        self.cell = cell
        if settle_cell is None:
            settle_cell = presets.settling(cell.kinematics, cell.rcm_point)
        self.settle_cell = settle_cell
        self.iterations_per_step = int(iterations_per_step)
        self.settle_options = settle_options
        self.dt = dt
        self.rcm_schedule = rcm_schedule
        self.safety = safety
        # the kinematic plant (exact: the arm is where it was commanded) is the rollout's own ideal loop
        self.plant = None if plant is None or plant.exact else plant
        self.rebase = bool(rebase)
        self.hold_steps = int(hold_steps)
        self.loop_wall_s = 0.0  # wall time of the recorded steps of a plant loop (for its real-time factor)
        self.compensation = compensation if self.plant is not None else None
        require(
            rcm_schedule is None or cell.adapts_rcm_weight,
            ConfigError,
            "adaptive Λ (rcm_weight_schedule=adaptive) needs a BAORNN-family controller",
        )

    def allocate(self, reference: torch.Tensor, m: int) -> dict[str, torch.Tensor]:
        steps, batch = reference.shape[:2]
        like = reference
        empty = lambda *shape: torch.full(shape, float("nan"), dtype=like.dtype, device=like.device)  # noqa: E731
        return {
            "theta": empty(steps, batch, m),
            "tip": empty(steps, batch, 3),
            "flange": empty(steps, batch, 3),
            "reference": reference.clone(),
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
        return torch.maximum(theta - reach, kin.lower), torch.minimum(theta + reach, kin.upper)

    def step(self, state, x_ref: torch.Tensor):
        """One control step of the controller: its per-step layer (BAORNN+'s curvature probe and
        prediction; nothing for the others), then K iterations against ``x_ref`` → state, acceptance rate."""
        bounds = self._velocity_box(state.theta)
        state, _ = self.cell.begin_control_step(state, x_ref, bounds=bounds)
        accepted = torch.zeros(state.theta.shape[0], dtype=state.theta.dtype, device=state.theta.device)
        for _ in range(self.iterations_per_step):
            state, info = self.cell(state, x_ref, bounds=bounds)
            accepted = accepted + info.accepted
        return state, accepted / self.iterations_per_step

    def run_steps(self, state, recorder: Recorder, start: int, stop: int, observers: Sequence[Observer] = (), record: bool = True):
        """Run control steps ``start``..``stop-1`` from ``state``, writing into the recorder's buffers.

        Each step is three phases: the controller's step, the Λ schedule, then the record (safety
        monitor, buffers, observers). With ``record`` False (the lead-in) nothing is recorded: only the
        state and its motion advance.
        """
        if self.plant is not None:
            return self._run_plant_steps(state, recorder, start, stop, observers, record)
        for k in range(start, stop):
            x_ref = recorder.buffers["reference"][k] if record else recorder.lead_in[k]
            state, acceptance = self.step(state, x_ref)
            weight = self.cell.rcm_weight  # the Λ this step ran with
            geom = evaluate(state.flange, state.tip, x_ref, self.cell.rcm_point, weight)
            self._schedule_rcm_weight(weight, geom)
            if not record:
                recorder.state = state
                continue
            executed, flags = self._monitor(state, geom, x_ref, recorder, k)
            if flags is not None and bool((flags & HELD).any()):
                geom = evaluate(executed[2], executed[1], x_ref, self.cell.rcm_point, weight)
            self._record(k, executed, geom, weight, x_ref, acceptance, recorder, observers, state, flags)
        return state

    def _run_plant_steps(self, state, recorder: Recorder, start: int, stop: int, observers: Sequence[Observer], record: bool):
        """The loop closed around a physics plant: measure → controller → command → plant, per control step.

        The controller aims ``plant.lookahead`` (the latency) steps along the path, since its command
        takes effect that much later; the recorded errors are the simulated arm's, against x_r(k) at the
        end of period k. The safety monitor judges the controller's solution before it is sent (under
        ``hold`` the last safe command is sent instead) and flags an incision violation of the measured
        arm too.
        """
        plant, kin, cell = self.plant, self.cell.kinematics, self.cell
        for k in range(start, stop):
            started = time.perf_counter()
            x_ref, x_aim = self._references(recorder, k, record, plant.lookahead)
            measured = plant.measure()
            if self.rebase:
                state = cell.rebase(state, measured, x_aim)
            state, acceptance = self.step(state, x_aim)
            weight = cell.rcm_weight
            solution = evaluate(state.flange, state.tip, x_aim, cell.rcm_point, weight)
            self._schedule_rcm_weight(weight, solution)
            command = state.theta
            flags = None
            if record and self.safety is not None:
                (command, _, _), flags = self._monitor(state, solution, x_aim, recorder, k)
                flange_m, tip_m = kin.tool_points(measured)
                measured_incision = evaluate(flange_m, tip_m, x_ref, cell.rcm_point, 0.0).d_perp_sq.sqrt() > self.safety.incision_radius
                flags = flags | measured_incision.int() * INCISION
            sent = command if self.compensation is None else self.compensation(command, measured)
            plant.command(sent)
            out = plant.advance()
            if not record:
                recorder.state = state
                continue
            self.loop_wall_s += time.perf_counter() - started
            flange, tip = kin.tool_points(out["theta"])
            geom = evaluate(flange, tip, x_ref, cell.rcm_point, weight)
            for name, value in (("commanded", sent), ("measured", measured), ("torque", out["torque"]), ("servo_lag", out["servo_lag"])):
                recorder.buffers[name][k] = value
            readings = {
                "torque_fraction": out["torque_fraction"],
                "servo_lag_rad": out["servo_lag"].amax(-1),
                "command_gap_mm": torch.linalg.vector_norm(kin.tool_points(sent)[1] - tip, dim=-1) * 1e3,
            }
            self._record(k, (out["theta"], tip, flange), geom, weight, x_ref, acceptance, recorder, observers, state, flags, readings)
        return state

    def _hold_at_start(self, theta: torch.Tensor) -> None:
        """Put the plant at rest at the start pose and hold it there for ``hold_steps`` control periods,
        as a real arm waits at its start pose: the servo's static error (an unknown payload's sag) is
        measured and compensated before the path begins."""
        self.plant.reset(theta)
        if self.compensation is None:
            return
        self.compensation.reset(theta)
        for _ in range(self.hold_steps):
            self.plant.command(self.compensation(theta, self.plant.measure()))
            self.plant.advance()

    def _references(self, recorder: Recorder, k: int, record: bool, lookahead: int):
        """x_r(k) and the point ``lookahead`` steps further along (the lead-in runs into the path)."""
        path = recorder.buffers["reference"]
        if record:
            return path[k], path[min(k + lookahead, path.shape[0] - 1)]
        lead = recorder.lead_in
        ahead = k + lookahead
        return lead[k], lead[ahead] if ahead < lead.shape[0] else path[min(ahead - lead.shape[0], path.shape[0] - 1)]

    def _schedule_rcm_weight(self, weight: torch.Tensor, geom) -> None:
        """Adaptive Λ, after the step (never inside an iteration, so Theorem 1 holds)."""
        if self.rcm_schedule is not None:
            self.cell.set_rcm_weight(self.rcm_schedule.update(weight.expand_as(geom.g), geom.d_perp_sq.sqrt()))

    def _record(self, k: int, pose, geom, weight, x_ref, acceptance, recorder: Recorder, observers: Sequence[Observer],
                state, flags=None, plant_readings=None) -> None:
        """Buffers and observers of recorded step k, for the executed ``pose`` (θ, tip, flange) with its
        ``geom``; ``state`` is the controller's, which a checkpoint keeps."""
        buffers = recorder.buffers
        theta, tip, flange = pose
        step_record = StepRecord(
            step=k, theta=theta, tip=tip, reference=x_ref, tracking_error=geom.tracking_sq.sqrt(),
            d_perp=geom.d_perp_sq.sqrt(), kappa=geom.kappa, g=geom.g, acceptance=acceptance, flags=flags, plant=plant_readings,
        )
        buffers["theta"][k], buffers["tip"][k], buffers["flange"][k] = theta, tip, flange
        for name in ("tracking_error", "d_perp", "kappa", "g", "acceptance"):
            buffers[name][k] = getattr(step_record, name)
        buffers["rcm_weight"][k] = weight.expand_as(geom.g)
        if flags is not None:
            buffers["safety_flags"][k] = flags
        if self.cell.keep_out is not None:  # clearance of the executed pose from the keep-out zones
            buffers["clearance"][k] = self.cell.keep_out(self.cell.kinematics.link_points(theta))[1]
        recorder.steps_done, recorder.state = k + 1, state
        for observer in observers:
            observer.on_step(step_record)
        if flags is not None and self.safety.on_violation == "stop" and bool((flags & INCISION).any()):
            raise RunInterrupted(
                f"safety stop at control step {k}: d_perp above the incision radius "
                f"{self.safety.incision_radius * 1e3:g} mm for {_trial_list((flags & INCISION) > 0)}"
            )

    def _monitor(self, state, geom, x_ref, recorder: Recorder, k: int):
        """Safety flags of step k and the pose the arm executes (the held one under ``hold``)."""
        if self.safety is None:
            return (state.theta, state.tip, state.flange), None
        safety, kin = self.safety, self.cell.kinematics
        d_perp = geom.d_perp_sq.sqrt()
        incision = d_perp > safety.incision_radius
        near_limit = ((state.theta - kin.lower < safety.limit_margin) | (kin.upper - state.theta < safety.limit_margin)).any(-1)
        lost = geom.tracking_sq.sqrt() > safety.lost_tracking
        flags = incision.int() * INCISION + near_limit.int() * LIMIT_PROXIMITY + lost.int() * LOST_TRACKING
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
                warnings.warn(f"step {k}: {_trial_list(entering)} left the incision "
                              f"(d_perp > {safety.incision_radius * 1e3:g} mm)", stacklevel=3)
        recorder.violating = incision
        return executed, flags

    def _pose(self, theta):
        flange, tip = self.cell.kinematics.tool_points(theta)
        return tip, flange

    def prepare(self, theta_home, reference, start_reference=None, observers=(), recorder=None, lead_in=None):
        """Validate, settle and lead in: → (the state to start the recorded steps from, reference (T, B, 3)).

        Fills ``recorder`` (settle report, settled pose, motion so far, allocated buffers).
        """
        recorder = recorder if recorder is not None else Recorder()
        require(
            isinstance(reference, torch.Tensor) and reference.dim() in (2, 3) and reference.shape[-1] == 3,
            ShapeError,
            f"reference must have shape (T, 3) or (T, B, 3), got {tuple(getattr(reference, 'shape', ()))}",
        )
        batch = theta_home.shape[0]
        if reference.dim() == 2:
            reference = reference.unsqueeze(1).expand(-1, batch, 3)
        require(reference.shape[1] == batch, ShapeError, f"reference has {reference.shape[1]} trials, theta_home has {batch}")
        require(bool(torch.isfinite(reference).all()), NonFiniteError,
                f"reference contains NaN or infinite values at {torch.nonzero(~torch.isfinite(reference))[:3].tolist()} (step, trial, axis); it must be finite")
        start = reference[0] if start_reference is None else start_reference
        if lead_in is not None:
            lead_in = lead_in.unsqueeze(1).expand(-1, batch, 3) if lead_in.dim() == 2 else lead_in
            recorder.lead_in = torch.cat([lead_in[1:], start.expand(batch, 3).unsqueeze(0)])
            target = lead_in[0]
        else:
            target = start
        state, report = settle(self.settle_cell, theta_home, target, self.settle_options)
        for observer in observers:
            observer.on_settled(report)
        recorder.settle = report
        state = self.cell.initial_state(state.theta, target)
        recorder.buffers = self.allocate(reference, theta_home.shape[1])
        if self.plant is not None:
            self._hold_at_start(state.theta)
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
    ) -> Rollout:
        """Settle from ``theta_home`` (B, m), then track ``reference`` (T, B, 3) or (T, 3).

        ``start_reference`` is x_r(0), the settling target (default: the first reference point).
        ``lead_in`` (L, B, 3) or (L, 3), the path's points just before its start: settling then aims
        at lead_in[0] and the controller runs, unrecorded, through lead_in[1:] and x_r(0), so the
        arm starts the recorded steps already in motion (the predictive robot needs a velocity).
        Pass a :class:`Recorder` to keep the steps done so far if the run is stopped part-way.
        """
        recorder = recorder if recorder is not None else Recorder()
        state, reference = self.prepare(theta_home, reference, start_reference, observers, recorder, lead_in)
        self.run_steps(state, recorder, 0, reference.shape[0], observers)
        rollout = recorder.rollout()
        for observer in observers:
            observer.on_end(rollout)
        return rollout

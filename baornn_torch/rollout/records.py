"""What a run leaves behind: the settling report, each step's record, the stacked rollout, the recorder
that holds it while it runs, and the observer hooks that receive it."""

from __future__ import annotations

from typing import NamedTuple

import torch

from ..state import CellState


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
    safety_flags: torch.Tensor  # (T, B) int bits: see rollout.safety (1 incision, 2 limit proximity, 4 lost tracking, 8 held, …)
    clearance: torch.Tensor  # (T, B) min clearance from the keep-out zones [m] (inf without zones)
    rcm_point: torch.Tensor  # (T, B, 3) P_rcm at each step (the same every step unless the port moves)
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
    "theta",
    "tip",
    "flange",
    "reference",
    "tracking_error",
    "d_perp",
    "kappa",
    "g",
    "acceptance",
    "rcm_weight",
    "safety_flags",
    "clearance",
    "rcm_point",
)
#: The (T, B, m) records of a physics plant: the command sent (after servo compensation), the joints
#: as measured (encoder noise included), the peak |τ| of the period [N m] and the servo's peak
#: |q_d − q| over the period [rad], and the fault monitor's residual r = y − q̂ − b [rad] (NaN without a
#: monitor). θ, tip and flange are then the simulated arm's true pose.
PLANT_FIELDS = ("commanded", "measured", "torque", "servo_lag", "residual")


class Observer:
    """Receives the rollout as it runs. Override what you need; every hook is optional."""

    def on_settled(self, report: SettleReport) -> None:
        """After the insertion phase (the base does nothing)."""
        pass

    def on_step(self, record: StepRecord) -> None:
        """After each control step (the base does nothing)."""
        pass

    def on_end(self, rollout: Rollout) -> None:
        """After the run (the base does nothing)."""
        pass

    def on_fault(self, event: dict) -> None:
        """A fault event of a physics plant's loop, with its recorded ``step``: ``injected`` (a fault
        of ``plant.faults`` begins), ``detected`` (the monitor's episode begins) or ``joint_locked``."""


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
        self.moving_port = False  # the port moves: each step's P_rcm is in buffers["rcm_point"] (and lead_in_port)
        self.lead_in_port: torch.Tensor | None = None  # (L, B, 3) P_rcm at the lead-in steps
        self.safe = None  # the last executed (safe) pose under safety.on_violation=hold
        self.violating: torch.Tensor | None = None
        self.unsolved: torch.Tensor | None = None  # trials whose controller held last step (warn on entering)

    def rollout(self) -> Rollout | None:
        """The rollout so far (``steps_done`` may be < T), or None before settling finished."""
        if self.buffers is None or self.settle is None:
            return None
        stacked = {name: self.buffers[name] for name in STACKED_FIELDS}
        plant = {name: self.buffers[name] for name in PLANT_FIELDS if name in self.buffers} or None
        return Rollout(**stacked, settle=self.settle, theta_settled=self.theta_settled, steps_done=self.steps_done, plant=plant)

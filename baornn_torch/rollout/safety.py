"""The safety monitor: per-step flags, and what a violation does to the run (``safety.on_violation``)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ..errors import ConfigError, require
from .records import _trial_list

#: Bits of the safety monitor's per-step flags. The first four judge the controller's solution (and, with a
#: plant, the measured arm's incision); the next three the command actually sent to a plant's servo; the
#: last one the controller's own report that it held.
INCISION, LIMIT_PROXIMITY, LOST_TRACKING, HELD = 1, 2, 4, 8
COMMAND_INCISION = 16  # the pose the command sent brings the arm to would put the tool's line outside the incision
CLAMPED = 32  # the command was clamped to the joint limits (less plant.command_margin) or the velocity limits
DIVERGED = 64  # the measured joints have been apart from the command for safety.divergence_periods periods
UNSOLVED = 128  # the controller found no step that meets its hard constraints (the QP peer's infeasible QP) and held its pose
FAULT = 256  # the fault monitor flagged the reading: it is off the servo model's prediction (see plant.monitor)
#: the bits a violation is made of: what ``hold`` holds against and ``stop`` stops on
VIOLATIONS = INCISION | COMMAND_INCISION | DIVERGED | FAULT


@dataclass
class SafetyMonitor:
    """Per-step safety flags, and what to do on a violation (``safety.on_violation``).

    A violation is the controller's solution (or, with a plant, the measured arm or the command sent)
    leaving the incision, or a plant's arm not following its command: more than ``divergence_rad``
    between a joint's measurement and the command it should have reached, for ``divergence_periods``
    control periods in a row.

    * ``warn``: flag it and warn (one line each time a trial enters violation).
    * ``hold``: the arm holds its last safe pose until the controller's solution meets the constraint
      again; the controller keeps computing, the executed (recorded) pose does not move meanwhile. With
      a plant, a command that would leave the incision, or one the arm does not follow, is replaced by
      the controller's (held) pose without the compensation's offset, whose level starts again.
    * ``stop``: stop the run (:class:`~baornn_torch.errors.RunInterrupted`); partial results are kept.
    """

    incision_radius: float
    on_violation: str = "warn"
    limit_margin: float = 0.035  # rad (2°) from a joint limit counts as limit proximity
    lost_tracking: float = 0.005  # m: a tracking error above this counts as lost tracking
    divergence_rad: float = 0.1  # rad between a joint's measurement and its command that counts as apart
    divergence_periods: int = 5  # control periods apart in a row that make a divergence
    # with a plant: stop the run (results so far kept) when the arm diverges from its command or the measured
    # tool is more than twice the incision radius from the port | warn: flag it and run on
    on_divergence: str = "stop"

    def __post_init__(self) -> None:
        require(
            self.on_divergence in ("stop", "warn"),
            ConfigError,
            f"safety.on_divergence must be stop or warn, got {self.on_divergence!r}",
        )
        require(
            self.on_violation in ("hold", "warn", "stop"),
            ConfigError,
            f"safety.on_violation must be hold, warn or stop, got {self.on_violation!r}",
        )
        require(
            self.incision_radius > 0 and self.limit_margin >= 0 and self.lost_tracking > 0,
            ConfigError,
            f"safety thresholds must be positive, got {self}",
        )
        require(
            math.isfinite(self.divergence_rad) and self.divergence_rad > 0,
            ConfigError,
            f"safety.divergence_rad must be > 0 rad, got {self.divergence_rad!r}",
        )
        require(
            int(self.divergence_periods) == self.divergence_periods and self.divergence_periods >= 1,
            ConfigError,
            f"safety.divergence_periods must be a whole number >= 1, got {self.divergence_periods!r}",
        )

    def stops_on(self, flags: torch.Tensor | None) -> bool:
        """Whether step flags (B,) call for a safety stop: a violation under ``on_violation=stop``."""
        return flags is not None and self.on_violation == "stop" and bool((flags & VIOLATIONS).any())

    def describe(self, flags: torch.Tensor, bits: int = VIOLATIONS) -> str:
        """One line naming each violation among ``bits`` set in ``flags`` (B,) and the trials it hit."""
        texts = {
            INCISION: f"d_perp above the incision radius {self.incision_radius * 1e3:g} mm",
            COMMAND_INCISION: f"the command sent would take the tool's line outside the {self.incision_radius * 1e3:g} mm incision",
            DIVERGED: (
                f"the arm does not follow its command (a joint more than {self.divergence_rad:g} rad from it for "
                f"{self.divergence_periods} control periods)"
            ),
            FAULT: "a fault detected (a reading off the servo model's prediction)",
        }
        return "; ".join(
            f"{text} for {_trial_list((flags & bit) > 0)}" for bit, text in texts.items() if bits & bit and bool((flags & bit).any())
        )


class DivergenceGuard:
    """Counts, per trial, the control periods in a row whose servo error |u_{k−1−n} − q_k| exceeds the
    monitor's ``divergence_rad`` on some joint; diverged once the count reaches ``divergence_periods``."""

    def __init__(self, safety: SafetyMonitor) -> None:
        self.threshold, self.periods = float(safety.divergence_rad), int(safety.divergence_periods)
        self._count: torch.Tensor | None = None

    def update(self, servo_error: torch.Tensor) -> torch.Tensor:
        """This period's servo error (B, m) → (B,) bool: diverged now."""
        apart = servo_error.abs().amax(-1) > self.threshold
        count = torch.zeros(apart.shape, dtype=torch.long, device=apart.device) if self._count is None else self._count
        self._count = torch.where(apart, count + 1, 0)
        self.error = servo_error
        return self._count >= self.periods

    def describe(self, k: int, dt: float | None, trials: torch.Tensor, names) -> str:
        """One line: which trial's joint diverged at step ``k``, since when and by how much (after :meth:`update`)."""
        b = int(torch.nonzero(trials)[0])
        error = self.error[b].abs()
        j = int(error.argmax())
        since = k - int(self._count[b]) + 1
        when = f" (t = {since * dt:g} s)" if dt else ""
        return (
            f"trial {b}: the arm does not follow its command: joint {j + 1} ({names[j]}) is {float(error[j]):.3g} rad from it, "
            f"more than safety.divergence_rad={self.threshold:g} since step {since}{when}"
        )

    def state(self) -> dict:
        """What a checkpoint keeps: the count of diverging periods."""
        return {"count": self._count}

    def load_state(self, state: dict) -> None:
        """Restore what :meth:`state` saved."""
        self._count = state["count"]

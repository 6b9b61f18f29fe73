"""Adaptive Λ: a per-trial schedule applied between control steps, never inside one."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..errors import ConfigError, require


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
            0 <= self.minimum <= self.initial <= self.maximum
            and self.raise_factor >= 1
            and 0 < self.relax_factor <= 1
            and 0 <= self.relax_at < self.raise_at,
            ConfigError,
            f"adaptive Λ needs 0 <= minimum <= initial <= maximum, raise_factor >= 1, 0 < relax_factor <= 1 and "
            f"relax_at < raise_at; got {self}",
        )

    def update(self, weight: torch.Tensor, d_perp: torch.Tensor) -> torch.Tensor:
        """Λ per trial after a control step: raised where d⊥ is above its target band, relaxed where below."""
        up = (weight * self.raise_factor).clamp(max=self.maximum)
        down = (weight * self.relax_factor).clamp(min=self.minimum)
        return torch.where(
            d_perp > self.raise_at * self.incision_radius, up, torch.where(d_perp < self.relax_at * self.incision_radius, down, weight)
        )

"""Step-size rules: how long the antennae are (λ_k) and how far the beetle steps (δ_k).

The paper's rule (:class:`PaperStepSize`) is λ_k = c_λ·√g_k and δ_k = c_δ·λ_k (Algorithm 1 with
c_λ = c_δ = 1). :class:`AdaptiveStepSize` differs from it in one hook, :meth:`next_scale`: a per-trial
scale s_k of λ_k = c_λ s_k √g_k that grows on success and shrinks on failure.
"""

from __future__ import annotations

import math

import torch

from ..errors import ConfigError, require


class PaperStepSize:
    """λ_k = c_λ s_k √g_k (s_k = 1 here: the scale never changes) and δ_k = c_δ λ_k.

    Args:
        antenna_gain: c_λ (paper: 1).
        step_gain: c_δ (paper: 1). With c_δ = 1 the step of eq. 21 lands exactly on the better projected
            antenna, so its FK is already known and the cell runs no third FK pass.
    """

    def __init__(self, antenna_gain: float = 1.0, step_gain: float = 1.0) -> None:
        for name, value in (("antenna_gain", antenna_gain), ("step_gain", step_gain)):
            require(math.isfinite(value) and value > 0, ConfigError, f"{name} must be finite and > 0, got {value!r}")
        self.antenna_gain, self.step_gain = float(antenna_gain), float(step_gain)

    @property
    def steps_to_antenna(self) -> bool:
        """True when δ = λ: the step is the better antenna (no FK pass of its own)."""
        return self.step_gain == 1.0

    def antenna_length(self, g_k: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
        """λ_k (B,) from g_k (B,) and the state's scale s_k (B,) (eq. 17 with the paper's rule)."""
        return (self.antenna_gain * scale) * torch.sqrt(g_k)

    def next_scale(self, scale: torch.Tensor, accepted: torch.Tensor) -> torch.Tensor:
        """s_{k+1} given whether the if-gate took the step (B,): the paper keeps s = 1."""
        return scale


class AdaptiveStepSize(PaperStepSize):
    """The paper's rule with s_k adapted by success and failure (BAORNN+).

    s ← s·``expand`` after an accepted step, s·``shrink`` after a rejected one, kept in [``minimum``,
    ``maximum``]. It lets the beetle shorten its antennae in a narrow valley (a large Λ, a joint at its
    limit) where √g is far too long, and lengthen them again on open ground.
    """

    def __init__(
        self,
        antenna_gain: float = 1.0,
        step_gain: float = 1.0,
        expand: float = 1.5,
        shrink: float = 0.85,
        minimum: float = 1e-6,
        maximum: float = 4.0,
    ) -> None:
        super().__init__(antenna_gain, step_gain)
        require(
            expand >= 1.0 and 0.0 < shrink <= 1.0 and 0.0 < minimum <= 1.0 <= maximum,
            ConfigError,
            "adaptive step needs step_expand >= 1, 0 < step_shrink <= 1 and 0 < scale_min <= 1 <= scale_max, got "
            f"{expand!r}, {shrink!r}, [{minimum!r}, {maximum!r}]",
        )
        self.expand, self.shrink = float(expand), float(shrink)
        self.minimum, self.maximum = float(minimum), float(maximum)

    def next_scale(self, scale: torch.Tensor, accepted: torch.Tensor) -> torch.Tensor:
        """s_{k+1}: grown by ``expand`` where the gate took the step, shrunk by ``shrink`` where not, within [min, max]."""
        return (scale * torch.where(accepted, self.expand, self.shrink)).clamp(self.minimum, self.maximum)

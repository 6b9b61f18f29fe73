"""Step selection: which of the P pairs' steps the if-gate is offered.

:class:`BestStep` is the population's natural extension of the paper (P = 1 has nothing to choose):
the step of lowest g. :class:`LimitAwareStep` differs from it in its choice among near-best steps.
"""

from __future__ import annotations

import math

import torch

from ..errors import ConfigError, require
from ..layers import Packing


class BestStep:
    """Offer the gate the pairs' step with the lowest g."""

    def select(self, steps: torch.Tensor, packing: Packing, g_k: torch.Tensor) -> torch.Tensor:
        """Index (1, B) into the pairs' packed steps (P, B, D); ``g_k`` (B,) is g at θ_k."""
        return torch.argmin(steps[..., packing.g], dim=0, keepdim=True)


class LimitAwareStep(BestStep):
    """Among near-best steps, the one least deep in the joints' outer bands (BAORNN+'s limit avoidance).

    Among the steps that improve g by at least (1 − τ) of the best improvement, offer the gate the one
    least deep in the joints' outer bands: the part of each joint's range beyond ``band`` of its
    half-range from the centre. Where no candidate is in a band (far from every limit) this is the best
    step. It is a tie-breaker, not a term of g, so λ = c_λ s √g and Theorem 1 are untouched.

    Args:
        kinematics: the arm, whose joint limits (read at each call, so they follow ``.to()``) set the bands.
        tolerance: τ ∈ (0, 1).
        band: where a joint's outer band starts, as a fraction of its half-range, in (0, 1).
    """

    def __init__(self, kinematics, tolerance: float = 0.3, band: float = 0.85) -> None:
        require(
            math.isfinite(tolerance) and 0.0 < tolerance < 1.0,
            ConfigError,
            f"limit_avoidance (τ) must be in (0, 1) for limit-aware selection, got {tolerance!r}",
        )
        require(math.isfinite(band) and 0.0 < band < 1.0, ConfigError, f"limit_band must be in (0, 1), got {band!r}")
        self.kinematics, self.tolerance, self.band = kinematics, float(tolerance), float(band)

    def select(self, steps: torch.Tensor, packing: Packing, g_k: torch.Tensor) -> torch.Tensor:
        """Among the pairs' steps within τ of the best improvement, the one least deep in the joints' outer bands → (1, B)."""
        best = super().select(steps, packing, g_k)
        g = steps[..., packing.g]  # (P, B)
        g_best = g.gather(0, best)  # (1, B)
        eligible = (g <= g_best + self.tolerance * (g_k - g_best)) & (g < g_k)
        kin = self.kinematics
        centre, half = (kin.upper + kin.lower) / 2, (kin.upper - kin.lower) / 2
        depth = (((steps[..., : packing.m] - centre).abs() / half - self.band).clamp_min(0.0)).square().sum(-1)
        depth = depth + (g - g_best) / (g_k - g_best).clamp_min(torch.finfo(g.dtype).tiny) * 1e-12  # ties: better g
        score = torch.where(eligible, depth, torch.full_like(depth, math.inf))
        return torch.where(eligible.any(0, keepdim=True), torch.argmin(score, dim=0, keepdim=True), best)

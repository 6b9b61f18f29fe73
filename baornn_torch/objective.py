"""The paper's objective, eq. 5–16, as pure batched tensor functions.

Shapes: points are (..., 3); every result is (...,). Nothing here knows about robots or the cell.
"""

from __future__ import annotations

from typing import NamedTuple

import torch


class RCMGeometry(NamedTuple):
    """Where the tool line passes the RCM point (eq. 6–11), each (...,)."""

    kappa: torch.Tensor  # position of the foot of the perpendicular along the tool (0 flange, 1 tip)
    d_perp_sq: torch.Tensor  # d⊥², squared distance from P_rcm to the tool line (eq. 9)


class Evaluation(NamedTuple):
    """One objective neuron's reading (eq. 15 and its parts), each (...,)."""

    g: torch.Tensor  # the combined objective, plus the insertion penalty where it applies
    tracking_sq: torch.Tensor  # ||x_r − f(θ)||² (eq. 5)
    d_perp_sq: torch.Tensor  # d⊥² (eq. 9)
    kappa: torch.Tensor  # κ (eq. 11, corrected)


def tracking_sq(tip: torch.Tensor, x_ref: torch.Tensor) -> torch.Tensor:
    """Tracking term g_tr = ||x_r − f(θ)||² (eq. 5)."""
    return (x_ref - tip).square().sum(dim=-1)


def rcm_geometry(flange: torch.Tensor, tip: torch.Tensor, rcm_point: torch.Tensor) -> RCMGeometry:
    """κ and d⊥² of the tool line l(κ) = P_{m−1} + κ (P_m − P_{m−1}) (eq. 6) about P_rcm.

    The paper's eq. 11 squares the projection, which would make κ ≥ 0 always, so a tool whose
    flange has already passed the incision (RCM point behind the flange) would look valid. The
    correct foot-of-perpendicular parameter is used instead:
        κ = (P_rcm − P_{m−1})·(P_m − P_{m−1}) / |P_m − P_{m−1}|².
    d⊥² is taken as the squared distance from P_rcm to that foot, which equals eq. 7 squared but
    cannot go negative through cancellation.
    """
    tool = tip - flange
    to_rcm = rcm_point - flange
    kappa = (to_rcm * tool).sum(dim=-1) / tool.square().sum(dim=-1)
    foot = flange + kappa.unsqueeze(-1) * tool
    return RCMGeometry(kappa=kappa, d_perp_sq=(rcm_point - foot).square().sum(dim=-1))


def kappa_violation(kappa: torch.Tensor) -> torch.Tensor:
    """Distance of κ from the allowed interval [0, 1] of eq. 10 (0 inside it)."""
    return torch.relu(-kappa) + torch.relu(kappa - 1.0)


def combined_objective(tracking: torch.Tensor, d_perp_sq: torch.Tensor, rcm_weight: torch.Tensor | float) -> torch.Tensor:
    """g = g_tr + Λ g_rcm (eq. 15)."""
    return tracking + rcm_weight * d_perp_sq


def evaluate(
    flange: torch.Tensor,
    tip: torch.Tensor,
    x_ref: torch.Tensor,
    rcm_point: torch.Tensor,
    rcm_weight: torch.Tensor | float,
    insertion_weight: torch.Tensor | float = 0.0,
    tool_length: float = 1.0,
) -> Evaluation:
    """Evaluate eq. 15 for tool poses (flange, tip) against reference ``x_ref``.

    ``insertion_weight`` (≥ 0, broadcastable to (...,)) adds w·(L·dist(κ, [0, 1]))², the insertion
    penalty that replaces the hard κ condition while the tool is not yet through the incision; it
    is zero wherever κ ∈ [0, 1], so accepted states of the strict cell carry the paper's g exactly.
    """
    geometry = rcm_geometry(flange, tip, rcm_point)
    track = tracking_sq(tip, x_ref)
    g = combined_objective(track, geometry.d_perp_sq, rcm_weight)
    g = g + insertion_weight * (tool_length * kappa_violation(geometry.kappa)).square()
    return Evaluation(g=g, tracking_sq=track, d_perp_sq=geometry.d_perp_sq, kappa=geometry.kappa)

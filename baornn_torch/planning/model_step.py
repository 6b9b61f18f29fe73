"""The search's model robot: a virtual robot at the minimiser of the tool's local linear model.

The residual of a pose is r(θ) = [f(θ) − x_t ; √Λ (l(κ) − P_rcm)] (6,), the tip's miss and the foot of
the perpendicular's miss (eq. 5, 6–9), so that |r|² is g (eq. 15) wherever κ ∈ [0, 1]. Its linear model
about θ_k comes from 2m virtual robots at θ_k ± ρ e_i (central differences, ρ = ε^(1/3); only tool poses
are read, as in model-based derivative-free least squares, DFO-GN). The model's damped minimiser
(Levenberg–Marquardt) is the candidate, with the joints that a step would push through a limit held
at it; it goes through the cell's projection, virtual robot, objective neuron and if-gate like an
antenna (:meth:`~baornn_torch.cell.BAORNNCell.gate`), so g never rises (Theorem 1) and the limits hold.
Near a solution the model is exact to O(ρ²) and the step converges quadratically, where the antennae's
random directions converge linearly.
"""

from __future__ import annotations

import math

import torch

from ..kinematics import Kinematics
from ..objective import rcm_geometry

#: the damping's range, relative to the model's stiffest curvature
DAMPING_MIN, DAMPING_MAX = 1e-12, 1e6


class ModelRobot:
    """``propose(theta, flange, tip, targets, ports, damping) -> candidate`` (B, m), clamped to the limits."""

    def __init__(self, kinematics: Kinematics, rcm_weight: float) -> None:
        self.kinematics = kinematics
        self.rcm_scale = math.sqrt(rcm_weight)
        eye = torch.eye(kinematics.n_joints, dtype=kinematics.lower.dtype, device=kinematics.lower.device)
        self.rho = torch.finfo(kinematics.lower.dtype).eps ** (1.0 / 3.0)
        self.offsets = torch.cat([eye, -eye]) * self.rho  # (2m, m)

    def residual(self, flange: torch.Tensor, tip: torch.Tensor, targets: torch.Tensor, ports: torch.Tensor) -> torch.Tensor:
        """r (..., 6): the tip's miss and √Λ times the foot of the perpendicular's miss."""
        kappa = rcm_geometry(flange, tip, ports).kappa.unsqueeze(-1)  # the foot of the perpendicular (eq. 11, corrected)
        return torch.cat([tip - targets, self.rcm_scale * (flange + kappa * (tip - flange) - ports)], dim=-1)

    def propose(self, theta, flange, tip, targets, ports, damping) -> torch.Tensor:
        """The candidate (B, m): the damped minimiser of the linear model about ``theta``, joints pushed through a limit held there, clamped."""
        kin = self.kinematics
        batch, m = theta.shape
        probes = theta.unsqueeze(0) + self.offsets[:, None, :]  # (2m, B, m): virtual, never clamped
        probe_flange, probe_tip = kin.tool_points(probes.reshape(-1, m))
        shape = (2 * m, batch, 3)
        r_probe = self.residual(probe_flange.reshape(shape), probe_tip.reshape(shape), targets, ports)  # (2m, B, 6)
        jac = ((r_probe[:m] - r_probe[m:]) / (2 * self.rho)).permute(1, 2, 0)  # (B, 6, m)
        r = self.residual(flange, tip, targets, ports)
        normal = jac.transpose(1, 2) @ jac  # (B, m, m)
        gradient = (jac.transpose(1, 2) @ r.unsqueeze(-1)).squeeze(-1)  # (B, m)
        mu = damping * normal.diagonal(dim1=1, dim2=2).amax(-1).clamp_min(1e-30)
        eye = torch.eye(m, dtype=theta.dtype, device=theta.device)
        step = -torch.linalg.solve(normal + mu[:, None, None] * eye, gradient)
        # a joint at a limit that the step pushes outward is held there, and the others solve without it
        blocked = ((theta <= kin.lower) & (step < 0)) | ((theta >= kin.upper) & (step > 0))
        if bool(blocked.any()):
            free = (~blocked).to(theta)
            held = normal * free.unsqueeze(-1) * free.unsqueeze(-2) + torch.diag_embed(1.0 - free)
            step = -torch.linalg.solve(held + (mu[:, None] * free).diag_embed(), gradient * free) * free
        return kin.clamp(theta + step)

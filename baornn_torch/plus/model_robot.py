"""The model robot: a virtual robot at the minimiser of the tool's local linear model.

The residual of a pose is r(θ) = [f(θ) − x_t ; √Λ (l(κ) − P_rcm)] (6,), the tip's miss and the foot of
the perpendicular's miss (eq. 5, 6–9), so that |r|² is g (eq. 15) wherever κ ∈ [0, 1]. Its linear model
about θ_k comes from 2m virtual robots at θ_k ± ρ e_i (central differences, ρ = ε^(1/3); only tool poses
are read, as in model-based derivative-free least squares, DFO-GN). The model's damped minimiser
(Levenberg–Marquardt) is the candidate, with the joints that a step would push through a limit held
at it; it goes through the cell's projection, virtual robot, objective neuron and if-gate like an
antenna (:meth:`~baornn_torch.cell.BAORNNCell.gate`), so g never rises (Theorem 1) and the limits hold.
Near a solution the model is exact to O(ρ²) and the step converges quadratically, where the antennae's
random directions converge linearly.

Two users: the reach search (:mod:`baornn_torch.planning.search`) steps it with an adapted damping, and
BAORNN+'s per-step layer offers it once per control step (:class:`ModelRobotStep`).
"""

from __future__ import annotations

import math

import torch

from ..compiled import solve
from ..kinematics import Kinematics
from ..objective import rcm_geometry
from ..state import ControlStep
from .per_step import Curvature, PerStepPart

#: the damping's range, relative to the model's stiffest curvature
DAMPING_MIN, DAMPING_MAX = 1e-12, 1e6
#: the damping of the step BAORNN+ offers each control step, relative to the stiffest curvature: small, as
#: the step starts near the solution (the last control step's, moved by the predictive robot)
CONTROL_DAMPING = 1e-6


class ModelRobot:
    """``propose(theta, flange, tip, targets, ports, damping) -> candidate`` (B, m), clamped to the limits.

    ``rcm_weight``: Λ, a float, or None to pass it (a scalar or (B,)) to each :meth:`propose`."""

    def __init__(self, kinematics: Kinematics, rcm_weight: float | None) -> None:
        self.kinematics = kinematics
        self.rcm_scale = None if rcm_weight is None else math.sqrt(rcm_weight)
        eye = torch.eye(kinematics.n_joints, dtype=kinematics.lower.dtype, device=kinematics.lower.device)
        self.rho = torch.finfo(kinematics.lower.dtype).eps ** (1.0 / 3.0)
        self.offsets = torch.cat([eye, -eye]) * self.rho  # (2m, m)

    def residual(self, flange: torch.Tensor, tip: torch.Tensor, targets: torch.Tensor, ports: torch.Tensor, scale=None) -> torch.Tensor:
        """r (..., 6): the tip's miss and √Λ times the foot of the perpendicular's miss (``scale``: √Λ, if
        not the model's own, a scalar or (B, 1))."""
        kappa = rcm_geometry(flange, tip, ports).kappa.unsqueeze(-1)  # the foot of the perpendicular (eq. 11, corrected)
        scale = self.rcm_scale if scale is None else scale
        return torch.cat([tip - targets, scale * (flange + kappa * (tip - flange) - ports)], dim=-1)

    def propose(self, theta, flange, tip, targets, ports, damping, rcm_weight=None, held=None, keep_out=None) -> torch.Tensor:
        """The candidate (B, m): the damped minimiser of the linear model about ``theta``, joints pushed
        through a limit held there, clamped (``rcm_weight``: Λ, a scalar or (B,), for a model built without
        one; ``held``: (B, m) bool, joints the step must leave where they are, a locked one; ``keep_out``: a
        :class:`~baornn_torch.keepout.KeepOut` whose penalty joins the residual, so that |r|² is g with it)."""
        kin = self.kinematics
        batch, m = theta.shape
        probes = theta.unsqueeze(0) + self.offsets[:, None, :]  # (2m, B, m): virtual, never clamped
        scale = None if rcm_weight is None else torch.as_tensor(rcm_weight).to(theta).sqrt().reshape(-1, 1)
        if keep_out is None:
            probe_flange, probe_tip = kin.tool_points(probes.reshape(-1, m))
            shape = (2 * m, batch, 3)
            r_probe = self.residual(probe_flange.reshape(shape), probe_tip.reshape(shape), targets, ports, scale)  # (2m, B, 6)
            r = self.residual(flange, tip, targets, ports, scale)
        else:
            points = kin.link_points(torch.cat([theta, probes.reshape(-1, m)]))  # θ and its probes, one FK batch
            points = points.reshape(2 * m + 1, batch, *points.shape[1:])
            full = torch.cat(
                [self.residual(points[..., -2, :], points[..., -1, :], targets, ports, scale), zone_residual(keep_out, points)], dim=-1
            )
            r, r_probe = full[0], full[1:]
        jac = ((r_probe[:m] - r_probe[m:]) / (2 * self.rho)).permute(1, 2, 0)  # (B, rows, m)
        normal = jac.transpose(1, 2) @ jac  # (B, m, m)
        gradient = (jac.transpose(1, 2) @ r.unsqueeze(-1)).squeeze(-1)  # (B, m)
        mu = damping * normal.diagonal(dim1=1, dim2=2).amax(-1).clamp_min(1e-30)
        eye = torch.eye(m, dtype=theta.dtype, device=theta.device)
        step = -solve(normal + mu[:, None, None] * eye, gradient)
        # a joint at a limit that the step pushes outward is held there, and the others solve without it
        # (solved every time, with no branch on the data, so a compiled tick has one graph: where no joint
        # is held, the second solve is the first to the last bit)
        blocked = ((theta <= kin.lower) & (step < 0)) | ((theta >= kin.upper) & (step > 0))
        if held is not None:
            blocked = blocked | held
        free = (~blocked).to(theta)
        reduced = normal * free.unsqueeze(-1) * free.unsqueeze(-2) + torch.diag_embed(1.0 - free)
        step = -solve(reduced + (mu[:, None] * free).diag_embed(), gradient * free) * free
        return kin.clamp(theta + step)


def zone_residual(keep_out, points: torch.Tensor) -> torch.Tensor:
    """The keep-out penalty as residuals (..., Z·S): √w·relu(margin − clearance) per zone and segment of the
    arm's polylines ``points`` (..., n, 3), so that their squares sum to the penalty in g."""
    depth = keep_out.depths(keep_out.clearances(points))  # (Z, ..., S); 0 where a zone exempts the tool
    return math.sqrt(keep_out.weight) * depth.movedim(0, -2).flatten(-2)


class ModelRobotStep(PerStepPart):
    """The model robot offered to the if-gate once per control step, after the predictive robot.

    The antennae search along random directions, so after a kink in the reference or in g they need
    several control steps to find the path again: BAORNN+'s rejoin after a virtual fixture's shadow
    left 0.053 mm at the first step out, and the spiral's changing depth 0.0067 mm (P = 64, K = 10;
    ``benchmarks/2026-12-17-scenario-zone-motion.json``). The model robot's step lands on the path in one control step
    where the tool's local linear model holds. It starts from the pose the predictive robot left,
    against this step's reference, with the current Λ and P_rcm(t); it is clamped to the step's joint
    box (velocity limits, a locked joint) and passes the projection and the if-gate as an antenna does,
    so Theorem 1 and the limits hold and a step into a keep-out zone's margin that raises g is refused.
    A joint whose box is closed (a locked one) is held out of the solve, and a step longer than the box
    allows is shortened as a whole, not joint by joint, so it keeps the model's direction of descent.
    The K antenna iterations then search from wherever the gate left θ.

    Its cost: 2m virtual robots and two m × m solves per trial and control step, against the 2·P·K
    antennae of the iterations (1280 at P = 64, K = 10).
    """

    def __init__(self, kinematics: Kinematics) -> None:
        super().__init__()
        self.model = ModelRobot(kinematics, None)

    def forward(self, cell, step: ControlStep, curvature: Curvature) -> ControlStep:
        """Offer the model's minimiser about θ_k to the gate; ``accepted`` keeps the prediction's verdict."""
        state = step.state
        batch = state.theta.shape[0]
        targets = step.x_ref.expand(batch, 3)
        ports = cell.rcm_point.expand(batch, 3)
        damping = torch.full((batch,), CONTROL_DAMPING, dtype=state.theta.dtype, device=state.theta.device)
        theta, held = state.theta, None
        if step.bounds is not None:
            held = (step.bounds[1] <= step.bounds[0]).expand_as(theta)
        candidate = self.model.propose(theta, state.flange, state.tip, targets, ports, damping, cell.rcm_weight, held, cell.keep_out)
        if step.bounds is not None:
            lower, upper = step.bounds
            move = candidate - theta
            room = torch.where(move > 0, upper - theta, lower - theta)  # how far each joint may go its way
            fits = torch.where(move != 0, (room / move).clamp_min(0), torch.ones_like(move))
            candidate = theta + move * fits.amin(-1, keepdim=True).clamp_max(1.0)
        candidate = cell.projection.clamp(candidate.unsqueeze(0), step.bounds)[0]
        state, _ = cell.gate(state, step.x_ref, candidate)
        return step._replace(state=state)

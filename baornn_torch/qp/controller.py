"""``controller=qp_vfi``: the constrained peer, one QP per control step over the joint step Δθ.

    min Σ_tasks w ‖J Δθ − e‖² + μ ‖Δθ‖²   subject to   G Δθ ≤ h (each limit's VFI rows), lb ≤ Δθ ≤ ub

The tasks (:mod:`.tasks`) are the tip on the reference and the shaft on the port; the incision VFI keeps
d⊥ below its safe bound whatever the tasks ask, every keep-out zone's VFI keeps each link and the tool
out of it, and the joint limits and the step's velocity box bound Δθ. When no step meets every hard
constraint (a zone blocks the way), the controller holds its pose for that step and says so
(``QPInfo.infeasible``, the safety monitor's UNSOLVED flag, ``qp_infeasible_steps`` in metrics.json).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from ..baselines import JacobianController
from .limits import IncisionVFI, JointLimitVFI, ZoneVFI, vfi_gain
from .solvers import QPSolver
from .tasks import RCMTask, TipTask, linearize


class QPInfo(NamedTuple):
    """Readings of one QP step, each (B,): the StepInfo fields plus whether the QP was infeasible."""

    accepted: torch.Tensor  # (B,) the QP was solved and its step taken
    kappa: torch.Tensor
    d_perp: torch.Tensor
    tracking_error: torch.Tensor
    infeasible: torch.Tensor  # (B,) no step met every hard constraint: the pose was held


class QPVFIController(JacobianController):
    """The tip and RCM tasks under hard VFIs, solved by a QP solver per trial.

    Args:
        kinematics, rcm_point, rcm_weight: as the Jacobian controllers (Λ only enters the reported g).
        gain: both tasks' error gain per control step (1: the whole error, the path's and the port's own
            motion included).
        damping: μ, the joint step's regularisation.
        rcm_task_weight: the RCM task's weight beside the tip's (1).
        incision_bound: d⊥'s hard bound [m]; ``incision_radius``, when given, is the largest allowed.
        incision_gain, zone_gain, joint_gain: each VFI's η per control step, in (0, 1].
        keep_out: a :class:`~baornn_torch.keepout.KeepOut`, or None: its zones become VFI rows.
        solver, tolerance: the :class:`~baornn_torch.qp.solvers.QPSolver`.
    """

    def __init__(
        self,
        kinematics,
        rcm_point,
        rcm_weight=0.0,
        gain: float = 1.0,
        damping: float = 1e-6,
        rcm_task_weight: float = 1.0,
        incision_bound: float = 0.001,
        incision_radius: float | None = None,
        incision_gain: float = 0.5,
        zone_gain: float = 0.5,
        joint_gain: float = 0.5,
        keep_out=None,
        solver: str = "daqp",
        tolerance: float = 1e-9,
    ) -> None:
        super().__init__(kinematics, rcm_point, rcm_weight, gain, damping)
        self.tasks = [TipTask(gain), RCMTask(gain, rcm_task_weight)]
        self.incision = IncisionVFI(incision_bound, incision_gain, incision_radius)
        zone_gain = vfi_gain("controller.zone_gain", zone_gain)  # checked with or without zones
        self.limits = [self.incision] + ([ZoneVFI(keep_out, zone_gain)] if keep_out is not None else [])
        self.joint_limits = JointLimitVFI(kinematics.lower, kinematics.upper, joint_gain)
        self.keep_out = keep_out
        self.solver = QPSolver(solver, tolerance)

    def problem(self, theta: torch.Tensor, x_ref: torch.Tensor, bounds=None):
        """The QP of each trial at ``theta`` (B, m): P (B, m, m), q (B, m), G (B, R, m), h (B, R), lb, ub (B, m)."""
        lin = linearize(self.kinematics, theta)
        port, x_ref = self.rcm_point.expand_as(lin.tip), x_ref.expand_as(lin.tip)
        m = theta.shape[1]
        P = self.damping * torch.eye(m, dtype=theta.dtype, device=theta.device).expand(theta.shape[0], m, m)
        q = torch.zeros_like(theta)
        for task in self.tasks:
            jac, error = task.residual(lin, x_ref, port)
            P = P + task.weight * jac.transpose(1, 2) @ jac
            q = q - task.weight * (jac.transpose(1, 2) @ error.unsqueeze(-1)).squeeze(-1)
        rows = [limit.rows(lin, port) for limit in self.limits]
        G, h = torch.cat([g for g, _ in rows], dim=1), torch.cat([h for _, h in rows], dim=1)
        lb, ub = self.joint_limits.box(theta, bounds)
        return P, q, G, h, lb, ub

    def solve(self, P, q, G, h, lb, ub) -> tuple[torch.Tensor, torch.Tensor]:
        """Each trial's QP → the step Δθ (B, m) (zero where unsolved) and (B,) unsolved. A solution is
        accepted only where it meets every row and bound to 100 × the solver's tolerance."""
        arrays = [t.detach().cpu().numpy() for t in (P, q, G, h, lb, ub)]
        steps = np.zeros(arrays[1].shape)
        unsolved = np.zeros(steps.shape[0], dtype=bool)
        slack = 100 * self.solver.tolerance
        for b in range(steps.shape[0]):
            P_b, q_b, G_b, h_b, lb_b, ub_b = (a[b] for a in arrays)
            active = np.isfinite(h_b)  # rows a zone exempts (h = +inf) bind nothing
            G_b, h_b = G_b[active], h_b[active]
            x = self.solver.solve(P_b, q_b, G_b, h_b, lb_b, ub_b)
            if (
                x is None
                or (G_b @ x - h_b).max(initial=0.0) > slack * max(1.0, np.abs(h_b).max(initial=0.0))
                or (lb_b - x).max() > slack
                or (x - ub_b).max() > slack
            ):
                unsolved[b] = True
            else:
                steps[b] = x
        like = P
        return torch.as_tensor(steps, dtype=like.dtype, device=like.device), torch.as_tensor(unsolved, device=like.device)

    def forward(self, state, x_ref: torch.Tensor, bounds=None):
        """Solve this step's QP and take its step, within ``bounds`` → (state, info)."""
        step, unsolved = self.solve(*self.problem(state.theta, x_ref, bounds))
        new, info = self._state(self._clamp(state.theta + step, bounds), x_ref)
        return new, QPInfo(
            accepted=~unsolved, kappa=info.kappa, d_perp=info.d_perp, tracking_error=info.tracking_error, infeasible=unsolved
        )

    def unsolved(self, info: QPInfo) -> torch.Tensor:
        """Which trials' QP had no solution this step (the rollout counts them)."""
        return info.infeasible

    def summary(self, rollout) -> dict:
        """The solver, its tolerance, and the steps × trials where the QP was infeasible and the pose held."""
        held = rollout.valid().acceptance < 1
        return {**self.solver.describe(), "qp_infeasible_steps": int(held.sum())}

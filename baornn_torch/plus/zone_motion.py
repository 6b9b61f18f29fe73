"""BAORNN+'s zone-aware self-motion: the arm's self-motion used to keep its links clear of keep-out zones.

Outside the body, the self-motion is what avoids things: the elbow's swing and the roll about the tool.
These directions move neither the tip nor the tool's line past P_rcm. The keep-out penalty in g sees a
zone only once a link is inside its margin. Its pull there competes with tracking, so a link that
approaches a zone costs tip error before the if-gate stops it: 0.23 mm on clinical_anatomy and 0.90 mm
on clinical_all without this part (the scenario bench rows of 2026-12-17). This part looks ahead. Before
the predictive robot is offered to the gate, it adds a self-motion Δ to the motion v that the robot
extrapolates. Each zone near the arm then keeps a clearance c that obeys an approach law like a
vector-field inequality (Marinho et al., IEEE T-RO 2019):

    c(θ_k + v + Δ) ≥ (1 − η) c(θ_k) + η c_buffer,

so a zone can be approached by at most the fraction η of the remaining slack per control step, and a
link inside the buffer is pushed out. The law is linearised in Δ = V a, with V the self-motion
directions: the m − r eigenvectors with the smallest eigenvalues of the task's probed curvature (g without
the keep-out penalty). Here r = 3 + 2·(Λ > 0) is the task's rank (the tip, then the line's two directions
across the port), less any locked joint. The rates G = ∂c/∂a come from central differences of clearance
between virtual robots at θ_k + v ± ρ V e_i. As everywhere in BAORNN+, they are values from virtual
robots and not a Jacobian. Then a = Gᵀ (G Gᵀ + μ² I)⁻¹ n, the least-norm step that closes each zone's
shortfall n. It is damped by μ (``MIN_RATE``) and capped at ``MAX_STEP``.

Δ leaves the tip and the line fixed to first order, and the prediction still passes the if-gate, so
Theorem 1 and the limits hold. A zone that self-motion cannot move away from (a virtual fixture inside
the body, where the port and the tip fix the tool's line) has rates below ``MIN_RATE`` and is left to
g's penalty. Without zones, or before the first motion, the part does nothing.
"""

from __future__ import annotations

import torch

from ..compiled import solve
from ..state import ControlStep
from .per_step import Curvature, PerStepPart

#: a zone takes part once its slack (clearance less its margin) falls below this [m]
INFLUENCE = 0.02
#: the clearance the approach law leads towards, beyond the margin [m]
BUFFER = 0.001
#: η of the approach law: the fraction of the remaining slack a zone may be approached by per step
GAIN = 0.1
#: rates of clearance below this [m/rad] are not moved by self-motion (and damp the solve)
MIN_RATE = 1e-3
#: the largest self-motion added per control step [rad]
MAX_STEP = 0.01
#: the rank of the tip's task (a point in space); each Λ > 0 adds the line's two directions
TIP_RANK, LINE_RANK = 3, 2


class ZoneSelfMotion(PerStepPart):
    """Adds to the motion the predictive robot extrapolates a self-motion that keeps zones at bay (see the module).

    It goes after :class:`~baornn_torch.plus.per_step.SelfMotionFilter`, which strips the noise along the
    self-motion first, and before :class:`~baornn_torch.plus.per_step.PredictiveRobot`.
    """

    def forward(self, cell, step: ControlStep, curvature: Curvature) -> ControlStep:
        """Add Δ to ``step.velocity``; leave the step alone without zones or without a motion."""
        if cell.keep_out is None or step.velocity is None:
            return step
        return step._replace(velocity=step.velocity + self.correction(cell, step, curvature))

    @staticmethod
    def directions(cell, step: ControlStep, curvature: Curvature) -> tuple[torch.Tensor, torch.Tensor]:
        """The candidate self-motion directions (B, m, n), the eigenvectors of the task's probed curvature
        (g without the keep-out penalty) with the n = m − 3 smallest eigenvalues, and which of them are
        self-motion per trial (B, n): the first m − rank, with rank 3 + 2·(Λ > 0) less the locked joints.

        Without the penalty: inside a zone's margin it adds curvature of either sign (the tool held at a
        virtual fixture gives eigenvalues of −400), and H's small eigenvalues then mix task directions."""
        _, vectors, _ = curvature.task_eigen
        batch, m = step.state.theta.shape
        vectors = vectors[:, :, : m - TIP_RANK]
        free = torch.full((batch,), m, dtype=torch.long, device=vectors.device)
        if step.bounds is not None:
            free = free - (step.bounds[1] <= step.bounds[0]).sum(-1)
        weight = torch.as_tensor(cell.rcm_weight, device=vectors.device).expand(batch)
        rank = TIP_RANK + LINE_RANK * (weight > 0).long()
        selected = torch.arange(m - TIP_RANK, device=vectors.device) < (free - rank).clamp_min(0).unsqueeze(-1)
        return vectors, selected

    @staticmethod
    def slack(cell, thetas: torch.Tensor) -> torch.Tensor:
        """Each zone's slack, the clearance less the zone's margin (Z, N, B) [m], of poses (N, B, m), from
        one FK batch of the arm's link points."""
        n, batch, m = thetas.shape
        points = cell.kinematics.link_points(thetas.reshape(n * batch, m))
        return cell.keep_out.slack(points).reshape(-1, n, batch)

    def correction(self, cell, step: ControlStep, curvature: Curvature) -> torch.Tensor:
        """Δ (B, m): the least-norm self-motion that meets every near zone's approach law (see the module)."""
        theta, velocity = step.state.theta, step.velocity
        vectors, selected = self.directions(cell, step, curvature)
        n = vectors.shape[-1]
        rho = torch.finfo(theta.dtype).eps ** (1 / 3)  # balances a central difference's truncation and rounding
        predicted = theta + velocity
        probes = rho * vectors.permute(2, 0, 1)  # (n, B, m)
        slack = self.slack(cell, torch.cat([theta[None], predicted[None], predicted + probes, predicted - probes]))
        now, ahead = slack[:, 0], slack[:, 1]  # (Z, B)
        rates = ((slack[:, 2 : 2 + n] - slack[:, 2 + n :]) / (2 * rho)).permute(2, 0, 1)  # (B, Z, n)
        rates = rates * selected.unsqueeze(1)
        floor = (1 - GAIN) * now + GAIN * BUFFER
        shortfall = torch.relu(floor - ahead).T  # (B, Z)
        near = torch.isfinite(now) & (now < INFLUENCE)
        movable = torch.linalg.vector_norm(rates, dim=-1) > MIN_RATE
        rows = (near.T & movable & (shortfall > 0)).to(theta.dtype)  # (B, Z): the zones the step must answer
        rates = torch.nan_to_num(rates * rows.unsqueeze(-1))
        shortfall = torch.nan_to_num(shortfall * rows)
        eye = torch.eye(rates.shape[1], dtype=theta.dtype, device=theta.device)
        gram = rates @ rates.transpose(1, 2) + MIN_RATE**2 * eye
        coefficients = (rates.transpose(1, 2) @ solve(gram, shortfall.unsqueeze(-1))).squeeze(-1)  # (B, n)
        delta = (vectors @ coefficients.unsqueeze(-1)).squeeze(-1)
        size = torch.linalg.vector_norm(delta, dim=-1, keepdim=True)
        return delta * (MAX_STEP / size.clamp_min(MAX_STEP))

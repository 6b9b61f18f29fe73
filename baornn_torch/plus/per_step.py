"""BAORNN+'s per-step layer: what runs once per control step, before the K iterations.

The cell's :meth:`~baornn_torch.cell.BAORNNCell.begin_control_step` loops over a list of parts, each a
small module with one method, ``forward(cell, step, curvature) -> step``; with no parts (the paper) it
does nothing. The parts share one :class:`CurvatureProbe` of g per control step, probed at most once
(:class:`Curvature`), so shaped antennae and the self-motion filter cost one probe together:

* :class:`ShapedAntennae`: the antennae's directions drawn from g's probed curvature.
* :class:`SelfMotionFilter`: the motion to extrapolate loses its part along g's flat directions.
* :class:`PredictiveRobot`: a virtual robot at θ_k plus that motion, offered to the if-gate.

Every part works from values of g computed by virtual robots; none forms a Jacobian.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from ..state import CellState, ControlStep

#: shaped antennae: the most a weak direction's antenna is lengthened against the stiffest's (100 ⇔ a
#: curvature ratio of 1e-4, the weakest task curvature measured along the benchmark's paths)
ANTENNA_CONDITION_CAP = 100.0


class CurvatureProbe(nn.Module):
    """H (B, m, m), the curvature of g at θ_k, from central second differences of g alone.

    The reference is the state's own tip, so the tracking residual is zero and H is g's Gauss–Newton
    curvature 2 Jᵀ W J (plus the small RCM residual's own curvature where d⊥ ≠ 0): its flat directions
    are those that move neither the tip nor (with Λ > 0) the tool's line past P_rcm. Virtual robots at
    θ_k ± ρ u for the m(m+1)/2 probe directions u ∈ {e_i, (e_i + e_j)/√2} give uᵀ H u to O(ρ²), which
    fixes H; ρ = ε^(1/4) (1.2e-4 rad in float64), the step that balances truncation against rounding.
    As in model-based derivative-free optimisation (Powell's UOBYQA), only values of g are used. The
    probes are virtual: they are not clamped to the limits and never executed.
    """

    def __init__(self, n_joints: int) -> None:
        super().__init__()
        m = n_joints
        eye = torch.eye(m, dtype=torch.float64)
        upper_i, upper_j = torch.triu_indices(m, m, 1)
        self.register_buffer("directions", torch.cat([eye, (eye[upper_i] + eye[upper_j]) / math.sqrt(2)]), persistent=False)
        self.register_buffer("pairs", torch.stack([upper_i, upper_j]), persistent=False)

    def forward(self, cell, state: CellState, task_only: bool = False) -> torch.Tensor:
        """H (B, m, m) at ``state``'s pose, from values of g at the probe robots (see the class); with
        ``task_only``, of g without the keep-out penalty (the tip's and the line's curvature alone)."""
        full, task = self.curvatures(cell, state, with_task=task_only)
        return task if task_only else full

    def curvatures(self, cell, state: CellState, with_task: bool = False) -> tuple[torch.Tensor, torch.Tensor | None]:
        """H of g, and (``with_task``) H of g without the keep-out penalty, else None: both (B, m, m), from one
        batch of probe robots."""
        theta = state.theta
        rho = torch.finfo(theta.dtype).eps ** 0.25
        u = self.directions.to(theta)  # (n, m)
        probes = torch.cat([theta + rho * u[:, None], theta - rho * u[:, None]])  # (2n, B, m)
        flange, tip, penalty = cell.virtual_robots(probes)
        g = cell.objective(flange, tip, state.tip).g  # (2n, B), the task's terms
        g_k = cell.objective(state.flange, state.tip, state.tip).g
        full = self._assemble(g + penalty, g_k + state.penalty, rho)
        return full, (self._assemble(g, g_k, rho) if with_task else None)

    def _assemble(self, g: torch.Tensor, g_k: torch.Tensor, rho: float) -> torch.Tensor:
        """H (B, m, m) from g at the 2n probe robots (2n, B) and at θ_k (B,)."""
        n = g.shape[0] // 2
        m = self.directions.shape[1]
        along = ((g[:n] + g[n:] - 2 * g_k) / rho**2).T  # (B, n): uᵀ H u
        diagonal = along[:, :m]
        i, j = self.pairs
        off = along[:, m:] - (diagonal[:, i] + diagonal[:, j]) / 2  # (e_i + e_j)ᵀH(e_i + e_j)/2 = (H_ii + H_jj)/2 + H_ij
        curvature = torch.diag_embed(diagonal)
        curvature[:, i, j] = off
        curvature[:, j, i] = off
        return curvature

    def eigen(self, cell, state: CellState, closed: torch.Tensor | None = None, task_only: bool = False):
        """Eigenvalues (B, m), eigenvectors (B, m, m) of the probed H, and which are flat (B, m)
        (:func:`decompose`); ``task_only``: of g without the keep-out penalty (see :meth:`forward`)."""
        return decompose(self(cell, state, task_only=True) if task_only else self(cell, state), closed)


def decompose(curvature: torch.Tensor, closed: torch.Tensor | None = None):
    """Eigenvalues (B, m), eigenvectors (B, m, m) of a probed H (B, m, m), and which are flat (B, m).

    ``closed`` (B, m) bool: joints whose box is closed (a locked joint). Their rows and columns of H
    are replaced by the largest diagonal entry on the diagonal: a locked joint is no flat direction
    (the self-motion is that of the joints left) and its antenna weight is the smallest.

    Flat: an eigenvalue below ``max(1e-6, 100 √ε)`` of the largest in size, far below any task
    direction's short of a singularity (for the iiwa along the benchmark's paths the weakest task
    curvature is about 1e-4 of the largest, the self-motion's about 1e-12). In float32 the
    threshold is 3.5e-2, so weak task directions may count as flat too.
    """
    if closed is not None:
        free = (~closed).to(curvature)
        stiff = curvature.diagonal(dim1=-2, dim2=-1).abs().amax(-1, keepdim=True) * closed.to(curvature)
        curvature = curvature * free.unsqueeze(-1) * free.unsqueeze(-2) + torch.diag_embed(stiff)
    values, vectors = torch.linalg.eigh(curvature)
    largest = values.abs().amax(-1, keepdim=True)
    threshold = max(1e-6, 100 * torch.finfo(values.dtype).eps ** 0.5)
    return values, vectors, (values.abs() <= threshold * largest) & (largest > 0)


class Curvature:
    """One control step's curvature of g at θ_k: probed on first use, then shared by the parts.

    With keep-out zones the one batch of probe robots gives the task's curvature too (g without the
    penalty), which :attr:`task_eigen` decomposes when a part asks for it.
    """

    def __init__(self, probe: CurvatureProbe, cell, state: CellState, bounds=None) -> None:
        self._probe, self._cell, self._state = probe, cell, state
        self._closed = None if bounds is None else bounds[1] <= bounds[0]  # locked joints (see decompose)
        self._eigen = self._task_eigen = self._task = None

    @property
    def eigen(self):
        """(values, vectors, flat) of :func:`decompose` of the probed H."""
        if self._eigen is None:
            self._probe_once()
        return self._eigen

    def _probe_once(self) -> None:
        full, self._task = self._probe.curvatures(self._cell, self._state, with_task=self._cell.keep_out is not None)
        self._eigen = decompose(full, self._closed)

    @property
    def task_eigen(self):
        """As :attr:`eigen`, of g without the keep-out penalty; the same as :attr:`eigen` without zones.

        Inside a zone's margin the penalty adds curvature of either sign, so H's small eigenvalues can mix
        task directions; the tip's and the line's curvature alone keeps the self-motion's eigenvalues at zero.
        """
        if self._cell.keep_out is None:
            return self.eigen
        if self._task_eigen is None:
            if self._eigen is None:
                self._probe_once()
            self._task_eigen = decompose(self._task, self._closed)
        return self._task_eigen


def along(vectors: torch.Tensor, selected: torch.Tensor, velocity: torch.Tensor) -> torch.Tensor:
    """The part of ``velocity`` (B, m) in the span of the ``selected`` (B, m) eigenvectors (B, m, m)."""
    coordinates = (vectors.transpose(1, 2) @ velocity.unsqueeze(-1)).squeeze(-1) * selected
    return (vectors @ coordinates.unsqueeze(-1)).squeeze(-1)


def antenna_shape(values: torch.Tensor, vectors: torch.Tensor, flat: torch.Tensor) -> torch.Tensor:
    """A = V diag(w) Vᵀ (B, m, m): w = sqrt(μ_max / |μ|) on curved directions (at most the cap), 1 on flat ones."""
    largest = values.abs().amax(-1, keepdim=True)
    weight = torch.sqrt(largest / values.abs().clamp_min(largest / ANTENNA_CONDITION_CAP**2))
    weight = torch.where(flat | (largest <= 0), torch.ones_like(weight), weight)
    return (vectors * weight.unsqueeze(-2)) @ vectors.transpose(1, 2)


class PerStepPart(nn.Module):
    """One part of the per-step layer: ``forward(cell, step, curvature) -> step``; the base does nothing."""

    #: True for a part that keeps ``state.last_theta`` (it reads the motion between control steps)
    remembers_motion = False

    def forward(self, cell, step: ControlStep, curvature: Curvature) -> ControlStep:
        """The part's change to this control step (the base leaves it as it is)."""
        return step


class PerStepLayer(nn.Module):
    """The per-step layer: its parts in order, sharing one curvature probe of g per control step.

    The cell calls it as ``layer(cell, step) -> step`` from
    :meth:`~baornn_torch.cell.BAORNNCell.begin_control_step`.
    """

    def __init__(self, parts, n_joints: int) -> None:
        super().__init__()
        self.parts = nn.ModuleList(parts)
        self.probe = CurvatureProbe(n_joints)

    @property
    def remembers_motion(self) -> bool:
        """Whether some part reads the motion between control steps (``state.last_theta``)."""
        return any(part.remembers_motion for part in self.parts)

    def forward(self, cell, step: ControlStep) -> ControlStep:
        """Run the parts in order on this control step, sharing one curvature probe."""
        curvature = Curvature(self.probe, cell, step.state, step.bounds)
        for part in self.parts:
            step = part(cell, step, curvature)
        return step


class ShapedAntennae(PerStepPart):
    """Antennae shaped by g's curvature: b = A z / |A z|, z ~ N(0, I), A from :func:`antenna_shape`.

    A = H^(-1/2) on g's curved directions (normalised to 1 along the stiffest, capped at
    ``ANTENNA_CONDITION_CAP``) and 1 along the flat ones. g's narrow valleys (Λ, near-singular postures,
    where the weakest task direction is ~1e-4 as curved as the stiffest) then look round to the beetle,
    as a covariance-adapting evolution strategy makes them; the random search, λ = c_λ s_k √g, the
    projection and the if-gate are unchanged, so Theorem 1 holds.
    """

    def forward(self, cell, step: ControlStep, curvature: Curvature) -> ControlStep:
        """Set the antennae's shape to g's probed curvature (a locked joint's row zero)."""
        shape = antenna_shape(*curvature.eigen)
        if step.bounds is not None:  # a joint whose box is closed (a locked joint) gets no antenna component
            shape = shape * (step.bounds[1] > step.bounds[0]).to(shape).unsqueeze(-1)
        return step._replace(state=step.state._replace(antennae=shape))


class SelfMotionFilter(PerStepPart):
    """The motion to extrapolate, less its part along g's flat directions (the arm's self-motion).

    The self-motion moves neither the tip nor the tool's line, so g cannot see it and nothing corrects
    it: without the filter, search noise along it enters the extrapolated velocity and is carried on
    forever, drifting the arm into joint limits and near-singular postures. It goes before a
    :class:`PredictiveRobot` in the list.
    """

    def forward(self, cell, step: ControlStep, curvature: Curvature) -> ControlStep:
        """Remove the motion's part along g's flat directions."""
        if step.velocity is None:
            return step
        _, vectors, flat = curvature.eigen
        return step._replace(velocity=step.velocity - along(vectors, flat, step.velocity))

    @staticmethod
    def self_motion(probe: CurvatureProbe, cell, state: CellState, velocity: torch.Tensor) -> torch.Tensor:
        """The part of ``velocity`` (B, m) along g's flat directions at θ_k: what the filter removes."""
        _, vectors, flat = probe.eigen(cell, state)
        return along(vectors, flat, velocity)


class PredictiveRobot(PerStepPart):
    """A virtual robot at θ_k + v, with v the last control step's joint motion, offered to the if-gate.

    The candidate goes through the same projection, virtual robot, objective neuron and if-gate as an
    antenna (:meth:`~baornn_torch.cell.BAORNNCell.gate`), so Theorem 1 and the limits hold. The part
    remembers the pose each control step starts from (``state.last_theta``), which gives the next
    step's v; it starts with none, so the first control step predicts nothing.
    """

    remembers_motion = True

    def forward(self, cell, step: ControlStep, curvature: Curvature) -> ControlStep:
        """Offer θ_k + v to the if-gate and remember θ_k for the next step's motion."""
        start = step.state.theta
        state, accepted = step.state, None
        if step.velocity is not None:
            guess = cell.projection.clamp((start + step.velocity).unsqueeze(0), step.bounds)[0]
            state, accepted = cell.gate(state, step.x_ref, guess)
        return step._replace(state=state._replace(last_theta=start), accepted=accepted)

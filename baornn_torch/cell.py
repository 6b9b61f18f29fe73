"""The BAORNN cell: one iteration of Algorithm 1 as a batched ``nn.Module`` (the paper's Figure 3).

``forward(state, x_ref) -> (state, info)`` runs lines 5–11 of Algorithm 1 for B independent trials at
once. It does no I/O and no logging, and it never syncs with the host.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from .errors import ConfigError, ShapeError, require
from .kinematics import ArmPose, Kinematics
from .layers import IfGate, ObjectiveNeuron, Projection, RandomDirections, VirtualManipulator, kappa_admissible
from .state import CellState, StepInfo


def _as_tensor(value, like: torch.Tensor) -> torch.Tensor:
    return torch.as_tensor(value, dtype=like.dtype, device=like.device)


class BAORNNCell(nn.Module):
    """Beetle Antennae Olfactory RNN cell (eq. 17–24) for tracking under RCM constraints.

    Args:
        kinematics: the arm and tool (:class:`~baornn_torch.kinematics.Kinematics`).
        rcm_point: P_rcm, (3,) for all trials or (B, 3) per trial [m].
        rcm_weight: Λ ≥ 0 of eq. 14, a scalar or (B,) per trial.
        antenna_gain: c_λ in λ_k = c_λ·sqrt(g_k) (paper: 1).
        step_gain: c_δ in δ_k = c_δ·λ_k (paper: 1). With c_δ = 1 the step of eq. 21 lands exactly on
            the better projected antenna, so its FK is already known: no third FK pass is run.
        pairs: antenna pairs per iteration (paper: 1), all evaluated in one FK batch.
        insertion_weight: w of the insertion penalty w·(L·dist(κ, [0, 1]))², used only while a trial's
            tool is not yet through the incision (see :class:`~baornn_torch.layers.Projection`).
        seed: seed of the direction generator; the same seed gives bit-identical runs.
    """

    def __init__(
        self,
        kinematics: Kinematics,
        rcm_point,
        rcm_weight=0.0,
        antenna_gain: float = 1.0,
        step_gain: float = 1.0,
        pairs: int = 1,
        insertion_weight: float = 10.0,
        seed: int = 0,
    ) -> None:
        super().__init__()
        like = kinematics.lower
        rcm_point = _as_tensor(rcm_point, like)
        rcm_weight = _as_tensor(rcm_weight, like)
        require(
            rcm_point.shape[-1:] == (3,) and rcm_point.dim() in (1, 2),
            ShapeError,
            f"rcm_point must have shape (3,) or (B, 3), got {tuple(rcm_point.shape)}",
        )
        require(bool(torch.isfinite(rcm_point).all()), ConfigError, f"rcm_point must be finite, got {rcm_point.tolist()}")
        require(
            bool(torch.isfinite(rcm_weight).all()) and bool((rcm_weight >= 0).all()),
            ConfigError,
            f"rcm_weight (Λ) must be finite and >= 0, got {rcm_weight.tolist()}",
        )
        for name, value in (("antenna_gain", antenna_gain), ("step_gain", step_gain)):
            require(math.isfinite(value) and value > 0, ConfigError, f"{name} must be finite and > 0, got {value!r}")
        require(int(pairs) == pairs and pairs >= 1, ConfigError, f"pairs must be an integer >= 1, got {pairs!r}")
        require(
            math.isfinite(insertion_weight) and insertion_weight >= 0,
            ConfigError,
            f"insertion_weight must be finite and >= 0, got {insertion_weight!r}",
        )
        self.kinematics = kinematics
        self.antenna_gain = float(antenna_gain)
        self.step_gain = float(step_gain)
        self.pairs = int(pairs)
        # Figure 3's blocks.
        self.directions = RandomDirections(kinematics.n_joints, seed)
        self.projection = Projection(kinematics)
        self.virtual_robots = VirtualManipulator(kinematics)
        self.objective = ObjectiveNeuron(rcm_point, rcm_weight, insertion_weight, kinematics.tool_length)
        self.if_gate = IfGate()

    @property
    def rcm_point(self) -> torch.Tensor:
        return self.objective.rcm_point

    @property
    def rcm_weight(self) -> torch.Tensor:
        return self.objective.rcm_weight

    @property
    def uses_step_shortcut(self) -> bool:
        """True when δ = λ, so the step is the better antenna and needs no FK pass of its own."""
        return self.step_gain == 1.0

    def initial_state(self, theta: torch.Tensor, x_ref: torch.Tensor) -> CellState:
        """The state at θ_0 (B, m), with g_0 evaluated against ``x_ref`` (B, 3) or (3,)."""
        self.kinematics.check_joints(theta)
        pose = self.kinematics(theta)
        self._check_reference(x_ref, theta.shape[0])
        g = self.objective(pose, x_ref).g
        return CellState(theta=theta, g=g, tip=pose.tip, flange=pose.flange)

    def _check_reference(self, x_ref: torch.Tensor, batch: int) -> None:
        require(
            isinstance(x_ref, torch.Tensor) and x_ref.shape in ((3,), (batch, 3)),
            ShapeError,
            f"x_ref must have shape (3,) or ({batch}, 3), got "
            f"{tuple(x_ref.shape) if isinstance(x_ref, torch.Tensor) else type(x_ref).__name__}",
        )
        require(
            x_ref.dtype == self.kinematics.lower.dtype and x_ref.device == self.kinematics.lower.device,
            ShapeError,
            f"x_ref is {x_ref.dtype} on {x_ref.device}, the cell is "
            f"{self.kinematics.lower.dtype} on {self.kinematics.lower.device}",
        )
        rcm = self.rcm_point
        require(
            rcm.dim() == 1 or rcm.shape[0] == batch,
            ShapeError,
            f"rcm_point has shape {tuple(rcm.shape)}, which does not fit a batch of {batch} trials",
        )

    def check_state(self, state: CellState) -> None:
        self.kinematics.check_joints(state.theta)
        batch = state.theta.shape[0]
        for name, value, shape in (("g", state.g, (batch,)), ("tip", state.tip, (batch, 3)), ("flange", state.flange, (batch, 3))):
            require(value.shape == shape, ShapeError, f"state.{name} must have shape {shape}, got {tuple(value.shape)}")

    def forward(self, state: CellState, x_ref: torch.Tensor) -> tuple[CellState, StepInfo]:
        """One BAORNN iteration for B trials.

        Args:
            state: θ_k (B, m), g_k (B,), tip and flange (B, 3).
            x_ref: reference x_r(t), (B, 3) or (3,).
        Returns:
            The state after the if-gate and a :class:`StepInfo` of (B,) tensors.
        """
        self.check_state(state)
        self._check_reference(x_ref, state.theta.shape[0])
        theta_k = state.theta
        batch = theta_k.shape[0]
        pose_k = ArmPose(joints=theta_k.new_empty(0), flange=state.flange, tip=state.tip)
        # g_k against the current reference (the reference moves between control steps; eq. 15).
        current = self.objective(pose_k, x_ref)
        g_k = current.g
        strict = kappa_admissible(current.kappa)  # tool through the incision: eq. 19 applies as written

        # Antennae (eq. 17): θ ± λ b, λ_k = c_λ sqrt(g_k); then clamp, FK and objective in one pass.
        lam = self.antenna_gain * torch.sqrt(g_k)
        b = self.directions(self.pairs, batch, theta_k.dtype)  # (P, B, m)
        offset = lam[:, None] * b
        antennae = self.projection.clamp(torch.cat([theta_k + offset, theta_k - offset]))  # (2P, B, m)
        pose_a = self.virtual_robots(antennae)
        antennae, pose_a, g_a = self.projection(antennae, pose_a, self.objective(pose_a, x_ref), theta_k, pose_k, g_k, strict)
        g_left, g_right = g_a[: self.pairs], g_a[self.pairs :]  # (P, B) each (eq. 20)
        sign = torch.sign(g_left - g_right)  # (P, B)

        if self.uses_step_shortcut:
            # δ = λ: θ_k − λ sign(g_L − g_R) b is the better raw antenna, so its projection is the
            # better projected antenna (eq. 21) and g' is its known value (eq. 22). A tie (sign 0)
            # steps to θ_k itself, whose value g_k the gate then rejects.
            left_better = (sign < 0).unsqueeze(-1)
            steps = torch.where(left_better, antennae[: self.pairs], antennae[self.pairs :])
            step_tip = torch.where(left_better, pose_a.tip[: self.pairs], pose_a.tip[self.pairs :])
            step_flange = torch.where(left_better, pose_a.flange[: self.pairs], pose_a.flange[self.pairs :])
            g_step = torch.where(sign < 0, g_left, torch.where(sign > 0, g_right, g_k))
            tie = (sign == 0).unsqueeze(-1)
            steps = torch.where(tie, theta_k, steps)
            step_tip = torch.where(tie, state.tip, step_tip)
            step_flange = torch.where(tie, state.flange, step_flange)
        else:
            # General δ ≠ λ: the step of eq. 21 needs the third virtual robot and objective neuron.
            delta = (self.step_gain * lam)[:, None]
            steps = self.projection.clamp(theta_k - delta * sign.unsqueeze(-1) * b)  # (P, B, m)
            pose_s = self.virtual_robots(steps)
            steps, pose_s, g_step = self.projection(steps, pose_s, self.objective(pose_s, x_ref), theta_k, pose_k, g_k, strict)
            step_tip, step_flange = pose_s.tip, pose_s.flange

        # With several pairs the gate sees the best of their steps.
        best = torch.argmin(g_step, dim=0)  # (B,)
        rows = torch.arange(batch, device=theta_k.device)
        theta_new, g_new = steps[best, rows], g_step[best, rows]
        pose_new = ArmPose(joints=theta_k.new_empty(0), flange=step_flange[best, rows], tip=step_tip[best, rows])
        theta, g, tip, flange, accepted = self.if_gate(theta_new, pose_new, g_new, theta_k, pose_k, g_k)

        after = self.objective(ArmPose(joints=theta_k.new_empty(0), flange=flange, tip=tip), x_ref)
        info = StepInfo(
            g_left=g_left[best, rows],
            g_right=g_right[best, rows],
            g_candidate=g_new,
            accepted=accepted,
            kappa=after.kappa,
            d_perp=torch.sqrt(after.d_perp_sq),
            tracking_error=torch.sqrt(after.tracking_sq),
        )
        return CellState(theta=theta, g=g, tip=tip, flange=flange), info

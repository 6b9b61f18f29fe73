"""Classical Jacobian controllers in the same harness as BAORNN, batched over trials.

* :class:`JacobianPseudoInverse` (``controller=jmpi``): the traditional pseudo-inverse tracker of the
  tip position alone (the paper's point of comparison, refs. 36–38). It knows nothing of the RCM.
* :class:`ExtendedJacobianRCM` (``controller=rcm_jacobian``): the extended-Jacobian RCM controller of
  Aghakhani, Geravand, Shahriari, Vendittelli & Oriolo (ICRA 2013). The unknowns are θ and the RCM
  parameter λ along the tool. The task stacks the tip error and the RCM error (6 rows), solved by
  damped least squares, with the joints kept in their limits.

Jacobians come from pytorch-kinematics (``SerialChain.jacobian_tensor``). Each controller implements the
:class:`~baornn_torch.controller.Controller` contract, as the cell does, so the unrolled network, the
checkpoint, the metrics and the figures treat all controllers alike.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch

from .compiled import CompiledCell, solve
from .controller import Controller
from .errors import ConfigError, require
from .kinematics import Kinematics
from .objective import evaluate


class JacobianState(NamedTuple):
    """The recurrent state of a Jacobian controller (NamedTuple of (B, ...) tensors)."""

    theta: torch.Tensor  # (B, m)
    g: torch.Tensor  # (B,) eq. 15 at the last reference, for comparison with BAORNN
    tip: torch.Tensor  # (B, 3)
    flange: torch.Tensor  # (B, 3)
    rcm_parameter: torch.Tensor  # (B,) λ of the extended Jacobian: the RCM point is flange + λ (tip − flange)


class JacobianInfo(NamedTuple):
    """Readings of one Jacobian iteration, each (B,): the same fields the cell's StepInfo reports."""

    accepted: torch.Tensor  # (B,) always True: a Jacobian step is always taken
    kappa: torch.Tensor
    d_perp: torch.Tensor
    tracking_error: torch.Tensor


def _skew(v: torch.Tensor) -> torch.Tensor:
    """(B, 3) → (B, 3, 3) with skew(v) @ w = v × w."""
    zero = torch.zeros_like(v[:, 0])
    return torch.stack(
        [
            torch.stack([zero, -v[:, 2], v[:, 1]], -1),
            torch.stack([v[:, 2], zero, -v[:, 0]], -1),
            torch.stack([-v[:, 1], v[:, 0], zero], -1),
        ],
        dim=1,
    )


class JacobianController(Controller):
    """What the Jacobian controllers share: a joint-space step from position Jacobians, the state kept as
    θ with its tool points, the joints clamped to their limits and the step's velocity box."""

    def __init__(self, kinematics: Kinematics, rcm_point, rcm_weight=0.0, gain: float = 1.0, damping: float = 1e-4) -> None:
        super().__init__()
        require(math.isfinite(gain) and 0 < gain <= 2, ConfigError, f"controller.gain must be in (0, 2], got {gain!r}")
        require(math.isfinite(damping) and damping >= 0, ConfigError, f"controller.damping must be >= 0, got {damping!r}")
        like = kinematics.lower
        self.kinematics = kinematics
        self.register_buffer("rcm_point", torch.as_tensor(rcm_point, dtype=like.dtype, device=like.device))
        self.register_buffer("rcm_weight", torch.as_tensor(rcm_weight, dtype=like.dtype, device=like.device))
        self.gain, self.damping = float(gain), float(damping)
        self.compiled = CompiledCell()  # its ticks, after compile_tick

    def compile_tick(self, iterations: int, **options) -> JacobianController:
        """Compile :meth:`tick` for ``iterations``: the K steps as one graph, built for one arm as the
        BAORNN tick is (see :class:`~baornn_torch.compiled.CompiledCell`; ``options`` go to ``torch.compile``)."""
        self.compiled.compile_tick(self, iterations, **options)
        return self

    def tick(self, state: JacobianState, x_ref: torch.Tensor, iterations: int, bounds=None):
        """One real-time control tick: ``iterations`` steps against ``x_ref`` as one call → the state and
        the number of accepted steps per trial (B,); compiled after :meth:`compile_tick`."""
        return self.compiled.ticks.get(iterations, self._whole_tick)(state, x_ref, bounds, iterations)

    def _whole_tick(self, state: JacobianState, x_ref: torch.Tensor, bounds, iterations: int):
        """The K steps: what :meth:`compile_tick` compiles, as one graph."""
        accepted = torch.zeros(state.theta.shape[0], dtype=torch.long, device=state.theta.device)
        for _ in range(iterations):
            state, info = self(state, x_ref, bounds)
            accepted = accepted + info.accepted.long()
        return state, accepted

    def _jacobians(self, theta: torch.Tensor):
        """Flange and tip positions (B, 3) and their position Jacobians (B, 3, m), from pk."""
        chain = self.kinematics.chain
        frames = chain.forward_kinematics_tensor(theta, analytical_grad=False)
        jac = chain.jacobian_tensor(theta, all_transforms=frames)  # (B, 6, m) at the end link
        end = frames[chain._serial_eef_frame_idx]
        flange = end[:, :3, 3]
        arm = end[:, :3, :3] @ self.kinematics.tool_offset  # flange → tip, base frame
        j_flange, j_rot = jac[:, :3], jac[:, 3:]
        j_tip = j_flange - _skew(arm) @ j_rot  # v_tip = v_flange + ω × arm
        return flange, flange + arm, j_flange, j_tip

    def _solve(self, jac: torch.Tensor, error: torch.Tensor, bounds=None) -> torch.Tensor:
        """Damped least squares: Jᵀ (J Jᵀ + μ I)⁻¹ e for J (B, r, n), e (B, r) → (B, n). A joint whose box
        ``bounds`` is closed (a locked joint) takes no part: its column is dropped."""
        if bounds is not None:  # no branch on the data (no host sync): a factor 1 leaves the other columns exact
            free = (bounds[0] < bounds[1]).to(jac)  # (B, m): the first m columns are the joints
            free = torch.cat([free, torch.ones_like(free[:, : jac.shape[2] - free.shape[1]])], dim=-1)
            jac = jac * free.unsqueeze(1)
        rows = jac.shape[1]
        eye = torch.eye(rows, dtype=jac.dtype, device=jac.device)
        gram = jac @ jac.transpose(1, 2) + self.damping * eye
        # positive definite where damped: the solve without its error check, a graph Inductor can store
        y = solve(gram, error.unsqueeze(-1)) if self.damping > 0 else torch.linalg.solve(gram, error.unsqueeze(-1))
        return (jac.transpose(1, 2) @ y).squeeze(-1)

    def _state(self, theta, x_ref, rcm_parameter=None):
        flange, tip = self.kinematics.tool_points(theta)
        ev = evaluate(flange, tip, x_ref, self.rcm_point, self.rcm_weight)
        if rcm_parameter is None:
            rcm_parameter = ev.kappa.clamp(0.0, 1.0)
        state = JacobianState(theta=theta, g=ev.g, tip=tip, flange=flange, rcm_parameter=rcm_parameter)
        info = JacobianInfo(
            accepted=torch.ones_like(ev.g, dtype=torch.bool),
            kappa=ev.kappa,
            d_perp=ev.d_perp_sq.sqrt(),
            tracking_error=ev.tracking_sq.sqrt(),
        )
        return state, info

    def initial_state(self, theta: torch.Tensor, x_ref: torch.Tensor) -> JacobianState:
        """The state at θ_0 (B, m) against ``x_ref`` (B, 3) or (3,)."""
        self.kinematics.check_joints(theta)
        return self._state(theta, x_ref)[0]

    def rebase(self, state: JacobianState, theta: torch.Tensor, x_ref: torch.Tensor) -> JacobianState:
        """``state`` moved to ``theta`` (e.g. as measured on a plant), keeping its RCM parameter."""
        return self._state(theta, x_ref, rcm_parameter=state.rcm_parameter)[0]

    def _clamp(self, theta: torch.Tensor, bounds) -> torch.Tensor:
        """Within the joint limits, then within the step's velocity box ``bounds`` (lower, upper) if given."""
        theta = self.kinematics.clamp(theta)
        return theta if bounds is None else torch.maximum(torch.minimum(theta, bounds[1]), bounds[0])


class JacobianPseudoInverse(JacobianController):
    """θ ← clamp(θ + J_tip⁺ · gain · (x_r − f(θ))): tip tracking only, the RCM ignored (JMPI)."""

    def forward(self, state: JacobianState, x_ref: torch.Tensor, bounds=None):
        """One damped-least-squares step of the tip's Jacobian toward ``x_ref``, within ``bounds`` → (state, info)."""
        _, tip, _, j_tip = self._jacobians(state.theta)
        step = self._solve(j_tip, self.gain * (x_ref - tip), bounds)
        return self._state(self._clamp(state.theta + step, bounds), x_ref)


class ExtendedJacobianRCM(JacobianController):
    """Aghakhani et al. (2013): [θ; λ] ← [θ; λ] + J_ext⁺ · gain · [x_r − f(θ); P_rcm − p_rcm(θ, λ)].

    p_rcm(θ, λ) = P_{m−1} + λ (P_m − P_{m−1}) is the point of the tool meant to sit at the incision.
    J_ext = [[J_tip, 0], [J_flange + λ (J_tip − J_flange), P_m − P_{m−1}]], shape (B, 6, m + 1). λ is
    kept in [0, 1] (the κ condition of eq. 10) and θ within its limits.
    """

    def forward(self, state: JacobianState, x_ref: torch.Tensor, bounds=None):
        """One damped-least-squares step of the extended (tip + RCM) Jacobian toward ``x_ref``, within ``bounds`` → (state, info)."""
        flange, tip, j_flange, j_tip = self._jacobians(state.theta)
        lam = state.rcm_parameter
        tool = tip - flange
        j_rcm = j_flange + lam[:, None, None] * (j_tip - j_flange)
        top = torch.cat([j_tip, torch.zeros_like(j_tip[..., :1])], dim=-1)
        bottom = torch.cat([j_rcm, tool.unsqueeze(-1)], dim=-1)
        jac = torch.cat([top, bottom], dim=1)  # (B, 6, m + 1)
        rcm_error = self.rcm_point - (flange + lam[:, None] * tool)
        step = self._solve(jac, self.gain * torch.cat([x_ref - tip, rcm_error], dim=-1), bounds)
        theta = self._clamp(state.theta + step[:, :-1], bounds)
        return self._state(theta, x_ref, rcm_parameter=(lam + step[:, -1]).clamp(0.0, 1.0))

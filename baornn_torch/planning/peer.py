"""An independent verdict on reachability: the extended-Jacobian RCM controller (Aghakhani et al. 2013,
:class:`~baornn_torch.baselines.ExtendedJacobianRCM`) run to convergence on each fixed target from many
starting poses. It shares nothing with the BAORNN search but the kinematic model, so agreement between
the two is evidence about the answers, not about one method's habits (the benchmark's ``plan`` rows and
the tests compare them)."""

from __future__ import annotations

from typing import NamedTuple

import torch

from ..baselines import ExtendedJacobianRCM
from ..kinematics import Kinematics
from .search import _points, pose_verdict


class PeerVerdict(NamedTuple):
    """The extended-Jacobian peer's answer per target: verdict, and the best start's tip error and d⊥."""

    reachable: torch.Tensor  # (N_t,) bool
    tip_error: torch.Tensor  # (N_t,) [m] at the best start
    d_perp: torch.Tensor  # (N_t,) [m]
    starts: int


def jacobian_reach(
    kinematics: Kinematics,
    port,
    targets,
    starts: int = 64,
    iterations: int = 200,
    tolerance: float = 1e-5,
    seed: int = 0,
    home: torch.Tensor | None = None,
    gain: float = 0.5,
    damping: float = 1e-6,
) -> PeerVerdict:
    """Reachability of ``targets`` (N_t, 3) through ``port`` (3,) by damped-least-squares steps of the
    extended Jacobian (joints clamped to their limits) from ``starts`` poses per target: ``home`` first
    when given, the rest uniform in the limits."""
    like = kinematics.lower
    targets = _points("targets", targets, like)
    port = _points("port", port, like)[0]
    n, m = targets.shape[0], kinematics.n_joints
    generator = torch.Generator(device=like.device).manual_seed(seed)
    theta = kinematics.lower + torch.rand((n * starts, m), generator=generator, dtype=like.dtype, device=like.device) * (
        kinematics.upper - kinematics.lower
    )
    if home is not None:
        theta.view(n, starts, m)[:, 0] = home.to(like)
    x = targets.repeat_interleave(starts, dim=0)
    controller = ExtendedJacobianRCM(kinematics, port, gain=gain, damping=damping)
    state = controller.initial_state(theta, x)
    for _ in range(iterations):
        state, _ = controller(state, x)
    verdict = pose_verdict(state.flange, state.tip, x, port, tolerance, kinematics.tool_length)
    ok = verdict.reached & kinematics.within_limits(state.theta)
    best = verdict.residual.view(n, starts).argmin(-1) + torch.arange(n, device=like.device) * starts
    return PeerVerdict(ok.view(n, starts).any(-1), verdict.tip_error[best], verdict.d_perp[best], starts)

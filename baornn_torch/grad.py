"""Gradients through a converged control step: the implicit function theorem on the task's equations.

At a solved step the arm satisfies the task's five equations c(θ, x_r, P_rcm, L) = 0:

* the tip on the reference, f(θ) − x_r = 0 (eq. 5's error, three components);
* the tool's line through the port: d, the offset of P_rcm from its foot on the line (eq. 7–9), has no
  component across the tool, e₁·d = e₂·d = 0 (two components; e₁, e₂ ⟂ the tool's axis).

Differentiating c = 0 gives J_c dθ = −∂c/∂(x_r, P_rcm, L) d(…), J_c = ∂c/∂θ (5 × m). A redundant arm
leaves m − 5 directions of θ free (its self-motion); holding them, the least-norm solution
dθ = −J_c⁺ ∂c/∂p dp is the gradient of that step. Its vector-Jacobian product needs one 5 × 5 solve per
step and trial, y = (J_c J_cᵀ)⁻¹ J_c v, then ∂(−y·c)/∂p by autograd through one FK: the controller's
iterations are never recorded, so memory does not grow with K.

The gradient is a property of the task at the converged pose, not of the controller that found it: the
same backward serves BAORNN, BAORNN+ and the Jacobian peers. Where a step is not solved (residual above a
tolerance) the derivation does not hold; such steps are flagged (a mask and a warning), never passed off.
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import torch

from .errors import ConfigError, ShapeError, require
from .kinematics import Kinematics

BACKWARD_MODES = ("implicit", "unrolled", "none")
UNCONVERGED = ("warn", "zero", "raise")


class UnconvergedGradient(RuntimeError):
    """An implicit gradient was asked for at steps the controller did not solve (``on_unconverged="raise"``)."""


class ImplicitJoints(NamedTuple):
    """Joints carrying the implicit gradient, and where it holds."""

    theta: torch.Tensor  # (..., m), the forward's values
    converged: torch.Tensor  # (...,) bool: the step is solved (residual ≤ tolerance), its gradient exact
    residual: torch.Tensor  # (...,) [m]: max(|f(θ) − x_r|, d⊥)


def check_backward(backward: str, truncate: int | None) -> None:
    """Raise ConfigError for an unknown mode or a truncation that is not a whole number of steps ≥ 1."""
    require(backward in BACKWARD_MODES, ConfigError, f"backward must be one of {list(BACKWARD_MODES)}, got {backward!r}")
    require(
        truncate is None or (int(truncate) == truncate and truncate >= 1),
        ConfigError,
        f"truncate must be None or a whole number of control steps >= 1, got {truncate!r}",
    )
    require(truncate is None or backward == "unrolled", ConfigError, f"truncate={truncate} applies to backward='unrolled' only")


def _across(axis: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Two unit vectors (..., 3) completing the unit ``axis`` (..., 3) to an orthonormal frame, smooth
    wherever axis_z ≠ −1 (the branch-free construction of Duff et al., JCGT 2017)."""
    x, y, z = axis.unbind(-1)
    sign = torch.where(z >= 0, 1.0, -1.0).to(axis)
    a = -1.0 / (sign + z)
    b = x * y * a
    first = torch.stack([1.0 + sign * x * x * a, sign * b, -sign * x], dim=-1)
    second = torch.stack([b, sign + y * y * a, -y], dim=-1)
    return first, second


def task_residual(
    kinematics: Kinematics, theta: torch.Tensor, reference: torch.Tensor, rcm_point: torch.Tensor, tool_length=None
) -> torch.Tensor:
    """c(θ, x_r, P_rcm, L) (N, 5) for joints (N, m), references (N, 3) and ports (N, 3): the tip's error
    f(θ) − x_r, then the port's offset from the tool's line across the tool (e₁·d, e₂·d). ``tool_length``
    None: the kinematics' own L (a constant); a tensor: that L, so the residual is differentiable in it."""
    _, frame = kinematics.flange_transforms(theta)
    flange, rotation = frame[:, :3, 3], frame[:, :3, :3]
    axis = rotation @ (kinematics.tool_offset / kinematics.tool_length)  # the tool's unit direction
    length = kinematics.tool_length if tool_length is None else tool_length
    tip = flange + length * axis
    offset = rcm_point - flange
    d = offset - (offset * axis).sum(-1, keepdim=True) * axis  # eq. 7: P_rcm minus its foot on the line
    first, second = _across(axis)
    return torch.cat([tip - reference, (first * d).sum(-1, keepdim=True), (second * d).sum(-1, keepdim=True)], dim=-1)


class _Implicit(torch.autograd.Function):
    """θ* unchanged forward; backward: the least-norm IFT vector-Jacobian products (see the module)."""

    @staticmethod
    def forward(ctx, theta, reference, rcm_point, tool_length, kinematics, free, keep):
        ctx.kinematics = kinematics
        ctx.save_for_backward(theta, reference, rcm_point, tool_length, free, keep)
        return theta.clone()

    @staticmethod
    def backward(ctx, grad_theta):
        theta, reference, rcm_point, tool_length, free, keep = ctx.saved_tensors
        kinematics = ctx.kinematics
        m = theta.shape[-1]
        batch = theta.shape[:-1]
        n = batch.numel()
        with torch.enable_grad():
            q = theta.detach().reshape(n, m).requires_grad_(True)
            x = reference.detach().requires_grad_(ctx.needs_input_grad[1])
            p = rcm_point.detach().requires_grad_(ctx.needs_input_grad[2])
            length = tool_length.detach().requires_grad_(ctx.needs_input_grad[3])
            c = task_residual(
                kinematics,
                q,
                x.expand(*batch, 3).reshape(n, 3),
                p.expand(*batch, 3).reshape(n, 3),
                length if ctx.needs_input_grad[3] else None,
            )
            rows = [torch.autograd.grad(c[:, i].sum(), q, retain_graph=True)[0] for i in range(c.shape[-1])]
        free = free.reshape(n, m).to(theta.dtype)
        jac = torch.stack(rows, dim=1) * free[:, None, :]  # (N, 5, m); a joint held at its limit cannot move
        v = grad_theta.reshape(n, m) * free * keep.reshape(n, 1).to(theta.dtype)
        gram = jac @ jac.transpose(1, 2)
        y, info = torch.linalg.solve_ex(gram, (jac @ v.unsqueeze(-1)).squeeze(-1))
        y = torch.where((info == 0).unsqueeze(-1), y, 0.0)  # a singular step (fewer than 5 free directions) passes nothing
        inputs = [t for t, need in zip((x, p, length), ctx.needs_input_grad[1:4], strict=True) if need]
        with torch.enable_grad():
            grads = iter(torch.autograd.grad(-(y.detach() * c).sum(), inputs, allow_unused=True)) if inputs else iter(())
        out = [next(grads) if need else None for need in ctx.needs_input_grad[1:4]]
        return (None, *out, None, None, None)


def implicit_joints(
    kinematics: Kinematics,
    theta: torch.Tensor,
    reference: torch.Tensor,
    rcm_point: torch.Tensor,
    tool_length: torch.Tensor | None = None,
    tolerance: float = 1e-6,
    on_unconverged: str = "warn",
    stacklevel: int = 2,
) -> ImplicitJoints:
    """Attach the implicit gradient to solved joints ``theta`` (..., m).

    ``reference`` (..., 3) is x_r of each step, ``rcm_point`` P_rcm broadcastable to (..., 3) (one port, one
    per trial, or one per step), ``tool_length`` a 0-d tensor equal to the kinematics' L (give it to get its
    gradient). Joints within 1e-9 rad of a limit are held there. A step whose residual (the tip's error or
    d⊥) exceeds ``tolerance`` [m] is not solved: ``on_unconverged`` warns (its gradient is then the IFT's at
    an unsolved pose, an approximation), zeroes its gradient, or raises :class:`UnconvergedGradient`;
    ``stacklevel`` points the warning at the caller's caller (a layer's user).
    """
    require(on_unconverged in UNCONVERGED, ConfigError, f"on_unconverged must be one of {list(UNCONVERGED)}, got {on_unconverged!r}")
    m = kinematics.n_joints
    require(theta.shape[-1:] == (m,), ShapeError, f"theta must have shape (..., {m}), got {tuple(theta.shape)}")
    batch = theta.shape[:-1]
    require(
        reference.shape == (*batch, 3),
        ShapeError,
        f"reference must have shape {(*batch, 3)} (one x_r per step), got {tuple(reference.shape)}",
    )
    try:
        torch.broadcast_shapes(rcm_point.shape, (*batch, 3))
    except RuntimeError:
        raise ShapeError(f"rcm_point of shape {tuple(rcm_point.shape)} does not broadcast to {(*batch, 3)}") from None
    like = dict(dtype=theta.dtype, device=theta.device)
    if tool_length is None:
        tool_length = torch.tensor(kinematics.tool_length, **like)
    else:
        require(
            tool_length.dim() == 0
            and abs(float(tool_length.detach()) - kinematics.tool_length) <= 1e-12 * max(1.0, kinematics.tool_length),
            ConfigError,
            f"tool_length must be a 0-d tensor equal to the kinematics' tool length {kinematics.tool_length} m "
            f"(it is an input for its gradient only), got {tool_length.detach().tolist()}",
        )
    n = batch.numel()
    q = theta.detach()
    with torch.no_grad():
        c = task_residual(kinematics, q.reshape(n, m), reference.detach().reshape(n, 3), rcm_point.detach().expand(*batch, 3).reshape(n, 3))
        residual = torch.maximum(c[:, :3].norm(dim=-1), c[:, 3:].norm(dim=-1)).reshape(batch)
        converged = residual <= tolerance
        free = ((q - kinematics.lower).abs() > 1e-9) & ((kinematics.upper - q).abs() > 1e-9)
    wants = any(t.requires_grad for t in (reference, rcm_point, tool_length)) and torch.is_grad_enabled()
    if wants and not bool(converged.all()):
        count = int((~converged).sum())
        message = (
            f"implicit gradient: {count} of {n} steps are not solved (residual up to "
            f"{float(residual.max()) * 1e3:.3g} mm > tolerance {tolerance * 1e3:g} mm)"
        )
        if on_unconverged == "raise":
            raise UnconvergedGradient(message)
        warnings.warn(
            message
            + (": their gradient is set to zero" if on_unconverged == "zero" else ": their gradient is approximate (see converged)"),
            stacklevel=stacklevel + 1,
        )
    keep = converged if on_unconverged == "zero" else torch.ones_like(converged)
    if not wants:
        return ImplicitJoints(q, converged, residual)
    out = _Implicit.apply(q, reference, rcm_point, tool_length, kinematics, free, keep)
    return ImplicitJoints(out, converged, residual)


def detach_state(state):
    """A controller's recurrent state (a NamedTuple of tensors, or None fields) cut from the graph."""
    if hasattr(state, "detach"):
        return state.detach()
    return type(state)(*(t.detach() if isinstance(t, torch.Tensor) else t for t in state))

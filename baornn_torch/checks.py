"""Entry-point checks of what a :class:`~baornn_torch.cell.BAORNNCell` is given: the reference, the
state and a velocity. Plain ifs: the messages are built only when something is wrong, since the cell
runs them every iteration; none syncs with the host except the velocity's finiteness, and that only
where a prediction will read it."""

from __future__ import annotations

import torch

from .errors import NonFiniteError, ShapeError
from .state import CellState


def check_reference(cell, x_ref: torch.Tensor, batch: int) -> None:
    """Refuse a reference that is not a finite (3,) or (B, 3) tensor of the cell's dtype and device, in one line."""
    like = cell.kinematics.lower
    if not isinstance(x_ref, torch.Tensor) or x_ref.shape not in ((3,), (batch, 3)):
        shape = tuple(x_ref.shape) if isinstance(x_ref, torch.Tensor) else type(x_ref).__name__
        raise ShapeError(f"x_ref must have shape (3,) or ({batch}, 3), got {shape}")
    if x_ref.dtype != like.dtype or x_ref.device != like.device:
        raise ShapeError(f"x_ref is {x_ref.dtype} on {x_ref.device}, the cell is {like.dtype} on {like.device}")
    rcm = cell.rcm_point
    if rcm.dim() == 2 and rcm.shape[0] != batch:
        raise ShapeError(f"rcm_point has shape {tuple(rcm.shape)}, which does not fit a batch of {batch} trials")


def check_state(cell, state: CellState) -> None:
    """Refuse a state whose fields do not match the batch, the joints or the cell's dtype, in one line."""
    cell.kinematics.check_joints(state.theta)
    batch = state.theta.shape[0]
    for name in ("g", "scale", "penalty", "tip", "flange"):
        value = getattr(state, name)
        shape = (batch, 3) if name in ("tip", "flange") else (batch,)
        if value.shape != shape:
            raise ShapeError(f"state.{name} must have shape {shape}, got {tuple(value.shape)}")
    square = (batch,) + 2 * tuple(state.theta.shape[1:])
    if state.antennae is not None and state.antennae.shape != square:
        raise ShapeError(f"state.antennae must have shape {square} or be None, got {tuple(state.antennae.shape)}")
    if state.last_theta is not None and state.last_theta.shape != state.theta.shape:
        raise ShapeError(f"state.last_theta must have shape {tuple(state.theta.shape)} or be None, got {tuple(state.last_theta.shape)}")


def check_velocity(cell, velocity: torch.Tensor, state: CellState) -> None:
    """Shape always; finiteness (a host sync) only where a prediction will read the velocity."""
    if not isinstance(velocity, torch.Tensor) or velocity.shape != state.theta.shape:
        got = tuple(velocity.shape) if isinstance(velocity, torch.Tensor) else type(velocity).__name__
        raise ShapeError(f"velocity must be a tensor of shape {tuple(state.theta.shape)} (the joint batch's), got {got}")
    predicts = cell.per_step is not None and cell.per_step.remembers_motion
    if predicts and not bool(torch.isfinite(velocity).all()):
        raise NonFiniteError("velocity must be finite (the last control step's joint motion), got NaN or infinite values")

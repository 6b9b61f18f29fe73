"""The neurons of the paper's Figure 3, one class per neuron type.

Figure 3 has 3m + 6 neurons: 3m projection neurons (m for each of the left antenna, the right antenna
and the step), 3 virtual-manipulator neurons (FK), 3 objective neurons (eq. 15) and an if-gate. A
neuron class here applies to a stack of N candidates at once, shaped (N, B, ...), so several neurons
of one type run as one batched call: both antennae go through FK together.

Candidates travel as packed rows (see :class:`Packing`), [θ | tip | flange | g | g_tr | d⊥² | κ], so
that the projection's fallback, the choice of step and the if-gate each move a whole row with a
single ``torch.where``.
"""

from __future__ import annotations

import torch
from torch import nn

from .counter_rng import counter_normals, key_of
from .errors import ConfigError, require
from .kinematics import Kinematics
from .objective import Evaluation, evaluate


def kappa_admissible(kappa: torch.Tensor) -> torch.Tensor:
    """κ ∈ [0, 1] (eq. 10), the RCM part of the constraint set Ω."""
    return (kappa >= 0.0) & (kappa <= 1.0)


class Packing:
    """Column layout of a packed candidate row for an arm of m joints."""

    def __init__(self, m: int) -> None:
        self.m = m
        self.tip = slice(m, m + 3)
        self.flange = slice(m + 3, m + 6)
        self.g, self.tracking_sq, self.d_perp_sq, self.kappa, self.penalty = m + 6, m + 7, m + 8, m + 9, m + 10
        self.width = m + 11

    def pack(self, theta, flange, tip, ev: Evaluation, penalty: torch.Tensor) -> torch.Tensor:
        """Rows (..., D); g here includes the keep-out ``penalty`` (...,)."""
        scalars = torch.stack([ev.g + penalty, ev.tracking_sq, ev.d_perp_sq, ev.kappa, penalty], dim=-1)
        return torch.cat([theta, tip, flange, scalars], dim=-1)


class RandomDirections(nn.Module):
    """The "random" block: normally distributed, normalised directions b (eq. 17), seeded.

    Two streams, chosen by ``kind``:

    - ``"generator"`` (default): a ``torch.Generator`` on the device of the cell's buffers, re-created
      there when the module moves, seeded with ``seed``. Its draws stay eager in a compiled cell.
    - ``"counter"``: :func:`~baornn_torch.counter_rng.counter_normals`, a pure function of (seed, draw
      number, element) in tensor ops, so a compiled step or tick draws inside its own graph; exact
      integers, so the same stream on any device up to float32 rounding in log/cos; trial i's
      directions do not depend on the batch size.

    Use :meth:`get_state`/:meth:`set_state` to checkpoint either.
    """

    KINDS = ("generator", "counter")

    def __init__(self, n_joints: int, seed: int = 0, kind: str = "generator") -> None:
        super().__init__()
        require(kind in self.KINDS, ConfigError, f"rng (the direction stream) must be one of {self.KINDS}, got {kind!r}")
        self.n_joints = n_joints
        self.kind = kind
        self.seed = int(seed)
        self.register_buffer("_anchor", torch.zeros(()), persistent=False)  # follows .to(device)
        # counter stream: its key and the number of draws so far (advanced in place, also in a compiled graph)
        self.register_buffer("_key", torch.tensor(key_of(self.seed), dtype=torch.int64), persistent=False)
        self.register_buffer("_counter", torch.zeros((), dtype=torch.int64), persistent=False)
        self._generator: torch.Generator | None = None

    @property
    def in_graph(self) -> bool:
        """True when the draws can run inside a compiled graph (the counter stream)."""
        return self.kind == "counter"

    @property
    def generator(self) -> torch.Generator:
        """The ``torch.Generator`` on the block's device (re-created, seeded, after a move)."""
        device = self._anchor.device
        if self._generator is None or self._generator.device != device:
            self._generator = torch.Generator(device=device)
            self._generator.manual_seed(self.seed)
        return self._generator

    def reseed(self, seed: int) -> None:
        """Restart the stream from ``seed``."""
        self.seed = int(seed)
        self._generator = None
        self._key.fill_(key_of(self.seed))
        self._counter.zero_()

    def get_state(self) -> torch.Tensor:
        """The generator's byte state, or the counter stream's draw number (an int64 scalar)."""
        return self._counter.clone() if self.in_graph else self.generator.get_state()

    def set_state(self, state: torch.Tensor) -> None:
        """Restore the stream's state (a generator's byte state, or the counter of the counter-based stream)."""
        if self.in_graph:
            require(
                state.dtype == torch.int64 and state.dim() == 0,
                ConfigError,
                f"a counter stream's state is an int64 scalar, got {state.dtype} of shape {tuple(state.shape)}",
            )
            self._counter.copy_(state)
        else:
            require(state.dtype == torch.uint8, ConfigError, f"a generator's state is a uint8 tensor, got {state.dtype}")
            self.generator.set_state(state)

    def forward(self, pairs: int, batch: int, dtype: torch.dtype) -> torch.Tensor:
        """(pairs, batch, m) unit vectors in ``dtype``.

        Drawn in float32 whatever ``dtype`` (5× cheaper than float64 normals on CPU); a search direction
        needs no more resolution, and normalising happens in ``dtype``.
        """
        if self.in_graph:
            b = counter_normals(self._key, self._counter, pairs, batch, self.n_joints, torch.float32).to(dtype)
            self._counter.add_(1)
        else:
            b = torch.randn((pairs, batch, self.n_joints), generator=self.generator, dtype=torch.float32, device=self._anchor.device).to(
                dtype
            )
        return b / b.norm(dim=-1, keepdim=True)


def shape_directions(directions: torch.Tensor, antennae: torch.Tensor | None) -> torch.Tensor:
    """Unit directions (..., B, m) through the antennae's shape A (B, m, m), normalised again: b = A z / |A z|.

    ``antennae`` None (the paper's isotropic antennae) returns the directions as they are.
    """
    if antennae is None:
        return directions
    shaped = torch.einsum("bij,...bj->...bi", antennae, directions)
    return shaped / torch.linalg.vector_norm(shaped, dim=-1, keepdim=True)


class Projection(nn.Module):
    """Projection neurons P_Ω (eq. 18–19): clamp to the joint limits; where κ ∉ [0, 1], fall back to θ_k.

    ``clamp`` acts before FK; ``forward`` acts after it, on κ from the same FK pass that feeds the
    objective (eq. 19 tests κ at the clamped angles). Trials not in strict mode (tool not yet through
    the incision, or the penalty mode of settling) skip the κ fallback: the insertion penalty in their
    objective does that job instead.
    """

    def __init__(self, kinematics: Kinematics, packing: Packing) -> None:
        super().__init__()
        self.kinematics = kinematics
        self.packing = packing

    def clamp(self, candidates: torch.Tensor, bounds: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
        """(N, B, m) → (N, B, m) within the joint limits, or within per-trial ``bounds`` (lower, upper),
        each (B, m), already inside the limits (the joint-velocity box of one control step)."""
        if bounds is None:
            return self.kinematics.clamp(candidates)
        return torch.maximum(torch.minimum(candidates, bounds[1]), bounds[0])

    def forward(self, rows: torch.Tensor, row_k: torch.Tensor, strict: torch.Tensor) -> torch.Tensor:
        """Packed candidates (N, B, D) → the same, with inadmissible ones replaced by θ_k's row (B, D)."""
        keep = kappa_admissible(rows[..., self.packing.kappa]) | ~strict  # (N, B)
        return torch.where(keep.unsqueeze(-1), rows, row_k)


class VirtualManipulator(nn.Module):
    """Virtual-manipulator neurons: f(θ) of N stacked candidates (N, B, m) in one FK pass.

    Returns the flange and tip, (N, B, 3) each (the two points of the tool line), and the keep-out
    penalty (N, B) of the whole arm when keep-out zones are set (zeros otherwise).
    """

    def __init__(self, kinematics: Kinematics, keep_out: nn.Module | None = None) -> None:
        super().__init__()
        self.kinematics = kinematics
        self.keep_out = keep_out

    def forward(self, thetas: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """FK of candidates (N, B, m) → flange (N, B, 3), tip (N, B, 3), keep-out penalty (N, B)."""
        n, b, m = thetas.shape
        flat = thetas.reshape(n * b, m)
        if self.keep_out is None:
            flange, tip = self.kinematics.tool_points(flat)
            penalty = torch.zeros(n, b, dtype=thetas.dtype, device=thetas.device)
        else:
            points = self.kinematics.link_points(flat)
            flange, tip = points[:, -2], points[:, -1]
            penalty = self.keep_out(points)[0].reshape(n, b)
        return flange.reshape(n, b, 3), tip.reshape(n, b, 3), penalty


class ObjectiveNeuron(nn.Module):
    """Objective neurons: g of eq. 15 (plus the insertion penalty) for tool points shaped (..., 3).

    Λ (``rcm_weight``) and the RCM point are buffers: a scalar and (3,) for all trials, or (B,) and
    (B, 3) per trial.
    """

    def __init__(self, rcm_point: torch.Tensor, rcm_weight: torch.Tensor, insertion_weight: float, tool_length: float) -> None:
        super().__init__()
        self.register_buffer("rcm_point", rcm_point)
        self.register_buffer("rcm_weight", rcm_weight)
        self.insertion_weight = float(insertion_weight)
        self.tool_length = float(tool_length)

    def forward(self, flange: torch.Tensor, tip: torch.Tensor, x_ref: torch.Tensor) -> Evaluation:
        """g of eq. 15 (with the insertion penalty) of tool poses against ``x_ref`` → :class:`~baornn_torch.objective.Evaluation`."""
        return evaluate(
            flange,
            tip,
            x_ref,
            self.rcm_point,
            self.rcm_weight,
            insertion_weight=self.insertion_weight,
            tool_length=self.tool_length,
        )


class IfGate(nn.Module):
    """The if-condition block (eq. 23–24): take the step only if it strictly lowers g."""

    def __init__(self, packing: Packing) -> None:
        super().__init__()
        self.packing = packing

    def forward(self, row_new: torch.Tensor, row_k: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Packed step (B, D) and current row (B, D) → the next row (B, D) and ``accepted`` (B,)."""
        accept = row_new[:, self.packing.g] < row_k[:, self.packing.g]
        return torch.where(accept.unsqueeze(-1), row_new, row_k), accept

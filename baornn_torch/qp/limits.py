"""The QP's hard constraints: vector-field inequalities (VFI; Marinho et al., IEEE T-RO 2019).

A VFI keeps a distance d(θ) on its safe side of a bound d_safe by limiting how fast it may approach it:
ḋ ≥ −η (d − d_safe). Per control step, to first order, d(θ + Δθ) ≈ d + J_d Δθ, so the row is
−J_d Δθ ≤ η (d − d_safe) with η ∈ (0, 1] (η = 1: the bound may be reached in one step; smaller: it is
approached geometrically, never crossed while the first-order model holds). Each limit's ``rows`` gives
G (B, R, m) and h (B, R) with G Δθ ≤ h; the joint limits are a box (``box``: lower, upper (B, m)).
"""

from __future__ import annotations

import math

import torch

from ..errors import ConfigError, require
from .tasks import ArmLinearization


def vfi_gain(name: str, value: float) -> float:
    """A VFI gain η per control step, in (0, 1]; anything else is one line."""
    require(math.isfinite(value) and 0 < value <= 1, ConfigError, f"{name} must be in (0, 1] (a VFI gain per control step), got {value!r}")
    return float(value)


class IncisionVFI:
    """The tool's line stays within ``bound`` of the port: d⊥ ≤ bound, whatever the tasks ask.

    Marinho et al. bound the squared distance D = d⊥², whose rate is −2 dᵀ J_c θ̇. In continuous time that
    suffices; over a control step it does not: D's gradient vanishes where the tool is on the port, so its
    row binds nothing there and d⊥ can grow to first order in one step (1.5 mm against a 1 mm bound, on a
    case the property test found). The rows therefore bound the perpendicular d = P_rcm − c itself, which
    is first-order in Δθ everywhere: for ``sides`` unit directions n_i across the tool (a regular polygon
    inscribed in the disc of radius ``bound``, facets at bound · cos(π/sides)),
    n_iᵀ d(θ + Δθ) ≈ n_iᵀ (d − J_⊥ Δθ) ≤ bound · cos(π/sides), as a VFI:
    −n_iᵀ J_⊥ Δθ ≤ η (bound · cos(π/sides) − n_iᵀ d), J_⊥ = (I − u uᵀ) J_c. Inside the polygon, d⊥ ≤ bound.

    The port's own motion is the VFI's residual term (Marinho et al.'s ∂d/∂t): d is taken against the port
    where it stands at this control step, P_rcm(t_k), so d(θ, P_rcm(t_k)) = d(θ, P_rcm(t_{k−1})) +
    (I − u uᵀ) Ṗ_rcm Δt, the residual in its exact discrete form.
    """

    def __init__(self, bound: float, gain: float = 0.5, incision_radius: float | None = None, sides: int = 8) -> None:
        top = incision_radius if incision_radius is not None else math.inf
        require(
            math.isfinite(bound) and 0 < bound <= top,
            ConfigError,
            f"controller.incision_bound must be in (0, {top:g}] m (the incision radius), got {bound!r}",
        )
        require(int(sides) == sides and sides >= 3, ConfigError, f"incision polygon sides must be a whole number >= 3, got {sides!r}")
        self.bound, self.gain, self.sides = float(bound), vfi_gain("controller.incision_gain", gain), int(sides)

    def directions(self, lin: ArmLinearization) -> torch.Tensor:
        """The polygon's unit normals n_i (B, sides, 3), across the tool's direction u."""
        u = lin.tool_direction
        # any vector not along u: the base axis u is least aligned with
        helper = torch.eye(3, dtype=u.dtype, device=u.device)[u.abs().argmin(-1)]
        e1 = torch.linalg.cross(u, helper, dim=-1)
        e1 = e1 / torch.linalg.vector_norm(e1, dim=-1, keepdim=True)
        e2 = torch.linalg.cross(u, e1, dim=-1)
        angle = torch.arange(self.sides, dtype=u.dtype, device=u.device) * (2 * math.pi / self.sides)
        return torch.cos(angle)[None, :, None] * e1[:, None] + torch.sin(angle)[None, :, None] * e2[:, None]

    def distance(self, lin: ArmLinearization, port: torch.Tensor, directions: torch.Tensor | None = None):
        """n_iᵀ d (B, sides) along ``directions`` (default: :meth:`directions` at ``lin``) and their Jacobians
        (B, sides, m)."""
        _, gap, j_foot = lin.rcm_foot(port)
        n = self.directions(lin) if directions is None else directions
        return (n * gap.unsqueeze(1)).sum(-1), -(n @ j_foot)

    def rows(self, lin: ArmLinearization, port: torch.Tensor):
        """The incision's inequality rows (J, bound): d⊥ stays under the bound, approached at rate η."""
        along, jac = self.distance(lin, port)
        return jac, self.gain * (self.bound * math.cos(math.pi / self.sides) - along)


class ZoneVFI:
    """Every keep-out zone against every segment of the arm (links as capsules, then the tool): each
    clearance c stays above the zone's margin, −J_c Δθ ≤ η (c − margin).

    J_c = nᵀ ((1 − s) J_start + s J_end), n the unit normal from the zone to the segment's nearest point,
    s where along the segment it lies (:meth:`~baornn_torch.keepout.KeepOut.witnesses`): the nearest
    point's own slide along the segment does not change c to first order. Rows a zone exempts (the body
    surface against the tool) are dropped (their h is +inf).
    """

    def __init__(self, keep_out, gain: float = 0.5) -> None:
        self.keep_out, self.gain = keep_out, vfi_gain("controller.zone_gain", gain)

    def distance(self, lin: ArmLinearization):
        """Clearances (B, Z·S) and their Jacobians (B, Z·S, m)."""
        c, s, normal = self.keep_out.witnesses(lin.points)  # (Z, B, S), (Z, B, S), (Z, B, S, 3)
        jac = lin.jacobians  # (B, n, 3, m)
        j_near = (1 - s)[..., None, None] * jac[:, :-1] + s[..., None, None] * jac[:, 1:]  # (Z, B, S, 3, m)
        j_c = (normal.unsqueeze(-2) @ j_near).squeeze(-2)  # (Z, B, S, m)
        zones, batch, segments = c.shape
        return c.permute(1, 0, 2).reshape(batch, zones * segments), j_c.permute(1, 0, 2, 3).reshape(batch, zones * segments, -1)

    def rows(self, lin: ArmLinearization, port: torch.Tensor):
        """Each zone's inequality rows (J, bound): every segment's clearance stays above its margin, approached at rate η."""
        c, jac = self.distance(lin)
        margins = torch.tensor([z.margin for z in self.keep_out.zones], dtype=c.dtype, device=c.device)
        margins = margins.repeat_interleave(c.shape[1] // margins.numel())
        return -jac, self.gain * (c - margins)


class JointLimitVFI:
    """Each joint approaches its limits no faster than η times its distance to them:
    η (lower − θ) ≤ Δθ ≤ η (upper − θ); within the control step's velocity box when ``dt`` is set."""

    def __init__(self, lower: torch.Tensor, upper: torch.Tensor, gain: float = 0.5) -> None:
        self.lower, self.upper, self.gain = lower, upper, vfi_gain("controller.joint_gain", gain)

    def box(self, theta: torch.Tensor, bounds=None):
        """→ (lower, upper) (B, m) on Δθ; ``bounds`` (lower, upper) on θ, the velocity box, if given."""
        low, high = self.gain * (self.lower - theta), self.gain * (self.upper - theta)
        if bounds is not None:
            low, high = torch.maximum(low, bounds[0] - theta), torch.minimum(high, bounds[1] - theta)
        return low, high

"""Keep-out zones (the paper's future work): spheres and half-spaces the arm's links must stay clear of.

The arm is the polyline P_1 → … → P_m → flange → tip. Its last segment is the tool. A zone's
clearance is the smallest signed distance from any checked segment to the zone (negative: inside).
Its penalty, (max(0, margin − clearance))², enters g (weighted), so the if-gate refuses to move a
link further in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from .errors import ConfigError, finite_vector, require


@dataclass
class Sphere:
    center: tuple
    radius: float
    margin: float = 0.0
    include_tool: bool = True  # an obstacle: the tool must avoid it too

    def __post_init__(self) -> None:
        self.center = tuple(finite_vector("sphere center", self.center))
        require(math.isfinite(self.radius) and self.radius > 0, ConfigError, f"sphere radius must be > 0 m, got {self.radius!r}")
        require(self.margin >= 0, ConfigError, f"keep-out margin must be >= 0 m, got {self.margin!r}")

    def clearance(self, start: torch.Tensor, end: torch.Tensor) -> torch.Tensor:
        """Signed clearance of segments (..., S, 3) → (..., S)."""
        c = torch.tensor(self.center, dtype=start.dtype, device=start.device)
        seg = end - start
        t = (((c - start) * seg).sum(-1) / seg.square().sum(-1).clamp_min(1e-18)).clamp(0.0, 1.0)
        closest = start + t.unsqueeze(-1) * seg
        return (closest - c).norm(dim=-1) - self.radius


@dataclass
class HalfSpace:
    """The allowed side is where (x − point)·normal ≥ 0 (e.g. above the patient's body surface)."""

    point: tuple
    normal: tuple
    margin: float = 0.0
    include_tool: bool = False  # the body surface: only the tool may cross it

    def __post_init__(self) -> None:
        self.point = tuple(finite_vector("half-space point", self.point))
        n = torch.tensor(finite_vector("half-space normal", self.normal), dtype=torch.float64)
        require(float(n.norm()) > 0, ConfigError, f"half-space normal must be non-zero, got {list(self.normal)}")
        self.normal = tuple((n / n.norm()).tolist())
        require(self.margin >= 0, ConfigError, f"keep-out margin must be >= 0 m, got {self.margin!r}")

    def clearance(self, start: torch.Tensor, end: torch.Tensor) -> torch.Tensor:
        p = torch.tensor(self.point, dtype=start.dtype, device=start.device)
        n = torch.tensor(self.normal, dtype=start.dtype, device=start.device)
        # a segment is closest to a plane at one of its ends
        return torch.minimum(((start - p) * n).sum(-1), ((end - p) * n).sum(-1))


ZONES = {"sphere": Sphere, "halfspace": HalfSpace}


def make_zone(kind: str, **params):
    require(kind in ZONES, ConfigError, f"keep-out kind must be one of {sorted(ZONES)}, got {kind!r}")
    return ZONES[kind](**params)


class KeepOut(nn.Module):
    """Penalty and clearance of arm polylines against a set of zones.

    Args:
        zones: :class:`Sphere` / :class:`HalfSpace` objects.
        weight: weight of the summed squared penetration in g [per m²].
    """

    def __init__(self, zones, weight: float = 100.0) -> None:
        super().__init__()
        require(len(zones) > 0, ConfigError, "KeepOut needs at least one zone")
        require(math.isfinite(weight) and weight > 0, ConfigError, f"keep-out weight must be > 0, got {weight!r}")
        self.zones = list(zones)
        self.weight = float(weight)

    def forward(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """points (..., n, 3) (joint origins, flange, tip) → penalty (...,), min clearance (...,) [m]."""
        start, end = points[..., :-1, :], points[..., 1:, :]
        penalty = torch.zeros(points.shape[:-2], dtype=points.dtype, device=points.device)
        clearance = torch.full_like(penalty, float("inf"))
        for zone in self.zones:
            c = zone.clearance(start, end)  # (..., S)
            if not zone.include_tool:
                c = c[..., :-1]
            penalty = penalty + torch.relu(zone.margin - c).square().sum(-1)
            clearance = torch.minimum(clearance, c.min(-1).values)
        return self.weight * penalty, clearance

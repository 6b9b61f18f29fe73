"""Keep-out zones (the paper's future work): spheres, half-spaces and capsules the arm must stay clear of.

The arm is the polyline P_1 → … → P_m → flange → tip. Its last segment is the tool. Each segment has
a thickness (``radii``: a link as a capsule, its segment joint-to-joint plus a radius; the tool its own
radius), zero unless given. A zone's clearance is the smallest signed distance from any checked
segment's surface to the zone (negative: inside). Its penalty, (max(0, margin − clearance))², enters g
(weighted), so the if-gate refuses to move a link further in. A zone marked ``fixture`` is a virtual
fixture: the same zone, which the pre-flight check lets a path cross (the controller keeps the tool out).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from .errors import ConfigError, finite_vector, require


@dataclass
class Sphere:
    """A sphere the arm keeps out of (an obstacle: the tool too, unless ``include_tool`` is False)."""

    center: tuple
    radius: float
    margin: float = 0.0
    include_tool: bool = True  # an obstacle: the tool must avoid it too

    def __post_init__(self) -> None:
        self.center = tuple(finite_vector("sphere center", self.center))
        require(math.isfinite(self.radius) and self.radius > 0, ConfigError, f"sphere radius must be > 0 m, got {self.radius!r}")
        require(self.margin >= 0, ConfigError, f"keep-out margin must be >= 0 m, got {self.margin!r}")

    def _closest(self, start: torch.Tensor, end: torch.Tensor):
        c = torch.tensor(self.center, dtype=start.dtype, device=start.device)
        seg = end - start
        t = (((c - start) * seg).sum(-1) / seg.square().sum(-1).clamp_min(1e-18)).clamp(0.0, 1.0)
        return t, start + t.unsqueeze(-1) * seg - c

    def clearance(self, start: torch.Tensor, end: torch.Tensor) -> torch.Tensor:
        """Signed clearance of segments (..., S, 3) → (..., S)."""
        return self._closest(start, end)[1].norm(dim=-1) - self.radius

    def witness(self, start: torch.Tensor, end: torch.Tensor):
        """Clearance (..., S), where along each segment it is attained (s ∈ [0, 1]) and the unit normal
        (..., S, 3) from the zone towards that point: the clearance's rate is normal · ṗ(s)."""
        t, away = self._closest(start, end)
        distance = away.norm(dim=-1)
        return distance - self.radius, t, away / distance.clamp_min(1e-12).unsqueeze(-1)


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
        """Signed clearance of segments (..., S, 3) → (..., S): the nearer end's distance to the plane."""
        p = torch.tensor(self.point, dtype=start.dtype, device=start.device)
        n = torch.tensor(self.normal, dtype=start.dtype, device=start.device)
        # a segment is closest to a plane at one of its ends
        return torch.minimum(((start - p) * n).sum(-1), ((end - p) * n).sum(-1))

    def witness(self, start: torch.Tensor, end: torch.Tensor):
        """As :meth:`Sphere.witness`: the nearer end, and the plane's normal."""
        p = torch.tensor(self.point, dtype=start.dtype, device=start.device)
        n = torch.tensor(self.normal, dtype=start.dtype, device=start.device)
        at_start, at_end = ((start - p) * n).sum(-1), ((end - p) * n).sum(-1)
        return torch.minimum(at_start, at_end), (at_end < at_start).to(start.dtype), n.expand_as(start)


def segment_distance(p1: torch.Tensor, q1: torch.Tensor, p2: torch.Tensor, q2: torch.Tensor, eps: float = 1e-18) -> torch.Tensor:
    """Distance between segments p1q1 and p2q2, (..., 3) each, broadcast → (...,): the clamped closest
    points of the two lines (Ericson, Real-Time Collision Detection, 5.1.9), a point-like segment included."""
    return segment_closest(p1, q1, p2, q2, eps)[2].norm(dim=-1)


def segment_closest(p1: torch.Tensor, q1: torch.Tensor, p2: torch.Tensor, q2: torch.Tensor, eps: float = 1e-18):
    """The closest points of segments p1q1 and p2q2 → (s, t, gap): their parameters along each (...,) and
    the vector (..., 3) from the second's closest point to the first's."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e = d1.square().sum(-1), d2.square().sum(-1)
    b, c, f = (d1 * d2).sum(-1), (d1 * r).sum(-1), (d2 * r).sum(-1)
    a_safe, e_safe = a.clamp_min(eps), e.clamp_min(eps)
    denom = a * e - b * b
    # closest point on line 1 to line 2, clamped to the segment (any s where the lines are parallel)
    s = torch.where(denom > eps * a_safe * e_safe, ((b * f - c * e) / denom.clamp_min(eps)).clamp(0.0, 1.0), torch.zeros_like(a))
    s = torch.where(a <= eps, torch.zeros_like(a), s)
    t = (b * s + f) / e_safe
    # t outside [0, 1]: clamp it and recompute s for that end
    t_low, t_high = t < 0, t > 1
    t = t.clamp(0.0, 1.0)
    s = torch.where(t_low, (-c / a_safe).clamp(0.0, 1.0), torch.where(t_high, ((b - c) / a_safe).clamp(0.0, 1.0), s))
    s = torch.where(a <= eps, torch.zeros_like(a), s)
    t = torch.where(e <= eps, torch.zeros_like(t), t)
    return s, t, (p1 + s.unsqueeze(-1) * d1) - (p2 + t.unsqueeze(-1) * d2)


@dataclass
class Capsule:
    """A segment from ``start`` to ``end`` with a ``radius``: a second instrument's shaft, a vessel, an arm."""

    start: tuple
    end: tuple
    radius: float
    margin: float = 0.0
    include_tool: bool = True

    def __post_init__(self) -> None:
        self.start = tuple(finite_vector("capsule start", self.start))
        self.end = tuple(finite_vector("capsule end", self.end))
        length = math.dist(self.start, self.end)
        require(length > 0, ConfigError, f"capsule start and end must differ (a length > 0 m), both are {list(self.start)}")
        require(math.isfinite(self.radius) and self.radius > 0, ConfigError, f"capsule radius must be > 0 m, got {self.radius!r}")
        require(self.margin >= 0, ConfigError, f"keep-out margin must be >= 0 m, got {self.margin!r}")

    def clearance(self, start: torch.Tensor, end: torch.Tensor) -> torch.Tensor:
        """Signed clearance of segments (..., S, 3) → (..., S): segment-to-segment distance less the radius."""
        a = torch.tensor(self.start, dtype=start.dtype, device=start.device)
        b = torch.tensor(self.end, dtype=start.dtype, device=start.device)
        return segment_distance(start, end, a.expand_as(start), b.expand_as(start)) - self.radius

    def witness(self, start: torch.Tensor, end: torch.Tensor):
        """As :meth:`Sphere.witness`, against the capsule's segment."""
        a = torch.tensor(self.start, dtype=start.dtype, device=start.device)
        b = torch.tensor(self.end, dtype=start.dtype, device=start.device)
        s, _, gap = segment_closest(start, end, a.expand_as(start), b.expand_as(start))
        distance = gap.norm(dim=-1)
        return distance - self.radius, s, gap / distance.clamp_min(1e-12).unsqueeze(-1)


ZONES = {"sphere": Sphere, "halfspace": HalfSpace, "capsule": Capsule}


def make_zone(kind: str, **params):
    """A zone of ``kind`` (sphere, halfspace, capsule) from its parameters; an unknown kind is one line."""
    require(kind in ZONES, ConfigError, f"keep-out kind must be one of {sorted(ZONES)}, got {kind!r}")
    return ZONES[kind](**params)


class KeepOut(nn.Module):
    """Penalty and clearance of arm polylines against a set of zones.

    Args:
        zones: :class:`Sphere` / :class:`HalfSpace` / :class:`Capsule` objects.
        weight: weight of the summed squared penetration in g [per m²].
        radii: the thickness [m] of each segment of the polyline (the links', then the tool's), or None
            (lines of no thickness).
        names: a name per zone, for messages (default ``kind #i``).
        fixtures: per zone, whether it is a virtual fixture (a path may cross it; see the module docstring).
    """

    def __init__(self, zones, weight: float = 100.0, radii=None, names=None, fixtures=None) -> None:
        super().__init__()
        require(len(zones) > 0, ConfigError, "KeepOut needs at least one zone")
        require(math.isfinite(weight) and weight > 0, ConfigError, f"keep-out weight must be > 0, got {weight!r}")
        self.zones = list(zones)
        self.weight = float(weight)
        self.names = list(names) if names is not None else [f"{type(z).__name__.lower()} #{i}" for i, z in enumerate(self.zones)]
        if radii is not None:
            radii = finite_vector("link radii", radii, size=None)
            require(all(r >= 0 for r in radii), ConfigError, f"link radii must be >= 0 m, got {radii}")
        self.radii = radii
        self.fixtures = [bool(f) for f in fixtures] if fixtures is not None else [False] * len(self.zones)
        # the capsules' segments stacked, so that their clearances are one pass of segment_closest, not one a zone
        self._capsules = [i for i, zone in enumerate(self.zones) if isinstance(zone, Capsule)]
        ends = [[self.zones[i].start, self.zones[i].end] for i in self._capsules]
        self._capsule_ends = torch.tensor(ends, dtype=torch.float64).reshape(len(ends), 2, 3)
        self._capsule_radii = torch.tensor([self.zones[i].radius for i in self._capsules], dtype=torch.float64)

    def _thickness(self, points: torch.Tensor):
        """Each segment's radius (S,), or 0.0 for lines; the radii must match the polyline's segments."""
        segments = points.shape[-2] - 1
        if self.radii is None:
            return 0.0
        require(
            len(self.radii) == segments,
            ConfigError,
            f"link radii: {len(self.radii)} given, the arm has {segments} segments ({segments - 1} links and the tool)",
        )
        return torch.tensor(self.radii, dtype=points.dtype, device=points.device)

    def clearances(self, points: torch.Tensor) -> torch.Tensor:
        """points (..., n, 3) → each zone's clearance (Z, ..., S) of each segment's surface [m] (+inf where
        a zone exempts the tool)."""
        start, end = points[..., :-1, :], points[..., 1:, :]
        thickness = self._thickness(points)
        stacked = dict(zip(self._capsules, self._capsule_clearances(start, end), strict=True)) if self._capsules else {}
        found = []
        for i, zone in enumerate(self.zones):
            c = (stacked[i] if i in stacked else zone.clearance(start, end)) - thickness  # (..., S)
            if not zone.include_tool:
                c = torch.cat([c[..., :-1], torch.full_like(c[..., -1:], float("inf"))], dim=-1)
            found.append(c)
        return torch.stack(found)

    def _capsule_clearances(self, start: torch.Tensor, end: torch.Tensor) -> torch.Tensor:
        """Every capsule's :meth:`Capsule.clearance` of segments (..., S, 3) at once → (C, ..., S): the same
        operations on each element as one capsule at a time."""
        ends = self._capsule_ends.to(start)
        shape = (len(self._capsules),) + (1,) * (start.dim() - 1) + (3,)
        a, b = ends[:, 0].reshape(shape), ends[:, 1].reshape(shape)
        gap = segment_closest(start.unsqueeze(0), end.unsqueeze(0), a.expand((-1, *start.shape)), b.expand((-1, *start.shape)))[2]
        return gap.norm(dim=-1) - self._capsule_radii.to(start).reshape(shape[:-1])

    def slack(self, points: torch.Tensor) -> torch.Tensor:
        """points (..., n, 3) → each zone's slack (Z, ...) [m]: its least clearance over the segments less its
        margin (negative: inside the margin)."""
        least = self.clearances(points).amin(-1)  # (Z, ...)
        return least - self._margins(least)

    def _margins(self, per_zone: torch.Tensor) -> torch.Tensor:
        """Each zone's margin, shaped (Z, 1, ..., 1) to broadcast against ``per_zone`` (Z, ...)."""
        margins = torch.tensor([z.margin for z in self.zones], dtype=per_zone.dtype, device=per_zone.device)
        return margins.reshape((-1,) + (1,) * (per_zone.dim() - 1))

    def depths(self, clearances: torch.Tensor) -> torch.Tensor:
        """How deep each segment is inside each zone's margin (Z, ..., S) [m], 0 outside it, from
        :meth:`clearances`: the penalty in g is ``weight`` times the sum of their squares."""
        return torch.relu(self._margins(clearances) - clearances)

    def witnesses(self, points: torch.Tensor):
        """As :meth:`clearances`, with where each is attained: → clearance (Z, ..., S) [m] (+inf where a zone
        exempts the tool), s (Z, ..., S) along each segment, unit normal (Z, ..., S, 3) from the zone. A
        zone's clearance changes at the rate normal · ((1 − s) ṗ_start + s ṗ_end) as the arm moves."""
        start, end = points[..., :-1, :], points[..., 1:, :]
        thickness = self._thickness(points)
        found = []
        for zone in self.zones:
            c, s, normal = zone.witness(start, end)
            c = c - thickness
            if not zone.include_tool:
                c = torch.cat([c[..., :-1], torch.full_like(c[..., -1:], float("inf"))], dim=-1)
            found.append((c, s, normal))
        return tuple(torch.stack(part) for part in zip(*found, strict=True))

    def tool_clearances(self, flange: torch.Tensor, tip: torch.Tensor) -> torch.Tensor:
        """The tool alone, from ``flange`` to ``tip`` (..., 3) → each zone's clearance (Z, ...) of its surface
        (+inf for a zone that exempts the tool)."""
        thickness = 0.0 if self.radii is None else self.radii[-1]
        found = [
            zone.clearance(flange.unsqueeze(-2), tip.unsqueeze(-2))[..., 0] - thickness
            if zone.include_tool
            else torch.full(flange.shape[:-1], float("inf"), dtype=flange.dtype, device=flange.device)
            for zone in self.zones
        ]
        return torch.stack(found)

    def following_clearances(self, target: torch.Tensor, port: torch.Tensor, tool_length: float) -> torch.Tensor:
        """Each zone's clearance (Z, ...) of the tool where following ``target`` (..., 3) exactly puts it: the
        tip at the target, the shaft through ``port`` (broadcast), ``tool_length`` long. Inside the body the
        tool's line is fixed by the port and the tip, so no pose does better."""
        along = port - target
        flange = target + tool_length * along / torch.linalg.vector_norm(along, dim=-1, keepdim=True).clamp_min(1e-12)
        return self.tool_clearances(flange, target)

    def forward(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """points (..., n, 3) (joint origins, flange, tip) → penalty (...,), min clearance (...,) [m]."""
        c = self.clearances(points)  # (Z, ..., S)
        penalty = self.depths(c).square().sum(-1).sum(0)
        return self.weight * penalty, c.amin(dim=(0, -1))

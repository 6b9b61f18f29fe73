"""The pre-flight check of a run: can the arm follow this path through this incision at all?

Every point the run will command (the lead-in's and the T recorded steps') must be reachable: some
pose within the joint limits puts the tip on it with the tool through the incision
(:func:`~baornn_torch.planning.search.search_reach`). The path is sampled every ``spacing`` metres of
arc length, and checked at every step wherever a sample is unreachable or close to a joint limit
(``refine_margin``) or where reachability changes between two samples, so the first unreachable step is
found exactly (the inside of an unreachable stretch is only sampled). A path can still fail in ways a
pointwise check does not see (reachable points whose poses are not connected without a jump); this
check rules out the plainly impossible, which otherwise runs to its end and looks like a controller's
fault.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import torch

from ..errors import ConfigError, require
from ..kinematics import Kinematics
from .search import ReachOptions, search_reach


@dataclass
class FeasibilityVerdict:
    """What the check found; ``record()`` is what metrics.json stores under ``feasibility``."""

    feasible: bool
    points: int  # path points in the run (lead-in, start and recorded)
    checked: int  # of them, how many were checked
    unreachable: int  # of the checked, how many no start reached
    starts: int
    wall_s: float
    first: dict | None  # the first unreachable point: step, point, tip/d⊥ [mm], what binds
    fixture: dict | None = None  # the first point whose exact following crosses a virtual fixture (a warning)
    fixture_points: int = 0  # path points whose exact following crosses a virtual fixture
    sampled: torch.Tensor | None = None  # (S,) the path points the search solved (spacing apart)
    poses: torch.Tensor | None = None  # (S, m) its pose at each (NaN where none was found)

    def record(self, check: str) -> dict:
        """The verdict as metrics.json stores it under ``feasibility`` (``check``: refuse, warn or off)."""
        return {
            "check": check,
            "feasible": self.feasible,
            "points": self.points,
            "checked": self.checked,
            "unreachable": self.unreachable,
            "starts": self.starts,
            "wall_s": self.wall_s,
            "first_unreachable": self.first,
            "fixture_points": self.fixture_points,
            "first_fixture_point": self.fixture,
        }

    def fixture_reason(self) -> str:
        """One line naming the first point whose exact following crosses a virtual fixture."""
        f = self.fixture
        return (
            f"the path crosses virtual fixture {f['zone']!r}: {f['step_label']}, following it exactly puts the tool "
            f"{-f['clearance_mm']:.3f} mm inside; {self.fixture_points} path points do"
        )

    def reason(self) -> str:
        """One line naming the first unreachable point, how close the best pose got and what binds."""
        f = self.first
        if "zone" in f:
            return (
                f"the path is not reachable outside the keep-out zones: {f['step_label']}, x_r = "
                f"({', '.join(f'{v:.4f}' for v in f['point'])}) m: following it exactly puts the tool {-f['clearance_mm']:.3f} mm "
                f"inside zone {f['zone']!r}; {self.unreachable} of {self.checked} checked points are unreachable"
            )
        x = ", ".join(f"{v:.4f}" for v in f["point"])
        closest = (
            ""
            if f["tip_error_mm"] is None or f["d_perp_mm"] is None
            else f"the best of {self.starts} starts left the tip {f['tip_error_mm']:.3f} mm and d⊥ {f['d_perp_mm']:.3f} mm off, "
        )
        return (
            f"the path is not reachable through the incision: {f['step_label']}, x_r = ({x}) m: {closest}"
            f"{f['binding']}; {self.unreachable} of {self.checked} checked points are unreachable"
        )


def sample_path(points: torch.Tensor, spacing: float) -> torch.Tensor:
    """Indices of ``points`` (N, 3) at least ``spacing`` apart along the path, its first and last included."""
    require(math.isfinite(spacing) and spacing > 0, ConfigError, f"feasibility.spacing must be a finite length > 0 m, got {spacing!r}")
    steps = (points[1:] - points[:-1]).norm(dim=-1)
    arc = torch.cat([steps.new_zeros(1), steps.cumsum(0)])
    chosen, last = [0], 0.0
    for i, s in enumerate(arc.tolist()):
        if s - last >= spacing:
            chosen.append(i)
            last = s
    if chosen[-1] != points.shape[0] - 1:
        chosen.append(points.shape[0] - 1)
    return torch.tensor(chosen, dtype=torch.long, device=points.device)


def check_path(
    kinematics: Kinematics,
    rcm_point: torch.Tensor,
    path: torch.Tensor,
    home: torch.Tensor | None = None,
    lead_steps: int = 0,
    spacing: float = 0.002,
    refine_margin: float = 0.05,
    options: ReachOptions = ReachOptions(),
    keep_out=None,
) -> FeasibilityVerdict:
    """Check every point of ``path`` (N, 3): its first ``lead_steps`` are the lead-in's, the next the start x_r(0),
    the rest the run's recorded steps (``first["step"]`` counts those from 0; the lead-in's and the start's are < 0).
    ``rcm_point`` is the port, (3,), or one port per path point, (N, 3), for a port that moves.

    With ``keep_out`` zones, every point is also checked where the tool must be to follow it exactly: its
    line is fixed by the port and the tip, so a point that puts the tool into a zone cannot be followed
    (a virtual fixture's zone is reported as ``fixture`` instead, and does not make the path infeasible).
    The links are not checked against the zones: outside the body the self-motion may clear them."""
    require(
        math.isfinite(refine_margin) and refine_margin >= 0,
        ConfigError,
        f"feasibility.refine_margin must be >= 0 rad, got {refine_margin!r}",
    )
    started = time.perf_counter()
    n = path.shape[0]
    reachable = torch.ones(n, dtype=torch.bool)
    checked = torch.zeros(n, dtype=torch.bool)
    found = {}
    samples = sample_path(path, spacing)
    moving = rcm_point.dim() == 2
    if moving:
        require(rcm_point.shape[0] == n, ConfigError, f"a moving port needs one point per path point: {rcm_point.shape[0]} for {n}")

    def search(indices: torch.Tensor):
        ports = rcm_point[indices] if moving else rcm_point
        return search_reach(kinematics, ports, path[indices], home, options, paired=moving)

    result = search(samples)
    _collect(kinematics, result, samples, reachable, checked, found)
    # every step between two samples where reachability changes, or where both are reachable but one is
    # close to a joint limit (an unreachable stretch can hide between them); not inside an unreachable stretch
    ok = result.reachable[0].cpu()
    near = ok & (result.joint_margin[0].cpu().nan_to_num(0.0) < refine_margin)
    refine = (ok[:-1] != ok[1:]) | (ok[:-1] & ok[1:] & (near[:-1] | near[1:]))
    between = [
        torch.arange(a + 1, b) for a, b, flag in zip(samples[:-1].tolist(), samples[1:].tolist(), refine.tolist(), strict=True) if flag
    ]
    between = torch.cat(between) if between else torch.zeros(0, dtype=torch.long)
    if between.numel():
        refined = search(between.to(path.device))
        _collect(kinematics, refined, between, reachable, checked, found)
    recorded = n - lead_steps - 1

    def label(k: int) -> str:
        return (
            f"lead-in step {k + 1} of {lead_steps}"
            if k < lead_steps
            else "the start x_r(0)"
            if k == lead_steps
            else f"step {k - lead_steps - 1} of {recorded}"
        )

    fixture, fixture_points = None, 0
    if keep_out is not None:
        crossing = keep_out.following_clearances(path, rcm_point.to(path), kinematics.tool_length).cpu()  # (Z, N) [m]
        fixtures = torch.tensor(keep_out.fixtures, dtype=torch.bool)
        hard = torch.where(fixtures[:, None], float("inf"), crossing)
        soft = torch.where(fixtures[:, None], crossing, float("inf"))
        for k in (hard.min(0).values < 0).nonzero().squeeze(-1).tolist():
            z = int(hard[:, k].argmin())
            checked[k], reachable[k] = True, False
            found[k] = {
                "zone": keep_out.names[z],
                "clearance_mm": float(hard[z, k]) * 1e3,
                "tip_error_mm": None,
                "d_perp_mm": None,
                "binding": f"keep-out zone {keep_out.names[z]!r}",
            }
        inside = soft.min(0).values < 0
        fixture_points = int(inside.sum())
        if fixture_points:
            k = int(inside.nonzero()[0])
            z = int(soft[:, k].argmin())
            fixture = {
                "zone": keep_out.names[z],
                "clearance_mm": float(soft[z, k]) * 1e3,
                "step": k - lead_steps - 1,
                "point": path[k].tolist(),
                "step_label": label(k),
            }
    bad = (~reachable).nonzero().squeeze(-1)
    first = None
    if bad.numel():
        k = int(bad[0])
        first = found[k] | {"step": k - lead_steps - 1, "point": path[k].tolist(), "step_label": label(k)}
    return FeasibilityVerdict(
        feasible=first is None,
        points=n,
        checked=int(checked.sum()),
        unreachable=int(bad.numel()),
        starts=options.starts,
        wall_s=time.perf_counter() - started,
        first=first,
        fixture=fixture,
        fixture_points=fixture_points,
        sampled=samples.cpu(),
        poses=result.theta[0].cpu(),
    )


def joint_speeds(
    kinematics, path: torch.Tensor, rcm_point: torch.Tensor, sampled: torch.Tensor, poses: torch.Tensor, dt: float
) -> torch.Tensor:
    """The joint speeds (S, m) [rad/s] the path needs at its sampled points: at each sampled pose, the
    least-norm joint velocity that moves the tip along the path (central differences of ``path`` (N, 3)
    over ``dt``) while the tool's point at the port moves only along the tool (its velocity across the
    tool held at 0: the line keeps passing through the port). The Jacobians are the kinematics' own
    (:meth:`~baornn_torch.kinematics.Kinematics.point_jacobians`). NaN where the search found no pose.
    Another solution can need more on one joint and less on another: this is the motion the path asks
    for at the least total speed."""
    n = path.shape[0]
    before, after = (sampled - 1).clamp(min=0), (sampled + 1).clamp(max=n - 1)
    velocity = (path[after] - path[before]).double() / ((after - before).clamp(min=1).double() * dt)[:, None]
    ports = (rcm_point[sampled] if rcm_point.dim() == 2 else rcm_point.expand(len(sampled), 3)).double()
    found = torch.isfinite(poses).all(-1)
    speeds = torch.full(poses.shape, float("nan"), dtype=torch.float64)
    if not bool(found.any()):
        return speeds
    points, jac = kinematics.point_jacobians(poses[found].to(kinematics.lower))
    (flange, tip), (j_flange, j_tip) = (points[:, -2:].double().unbind(1), jac[:, -2:].double().unbind(1))
    tool = tip - flange
    length = tool.norm(dim=-1)
    axis = tool / length[:, None]
    kappa = ((ports[found] - flange) * axis).sum(-1) / length  # where along the tool the port is
    across = torch.eye(3, dtype=torch.float64) - axis[:, :, None] * axis[:, None, :]
    j_port = across @ (j_flange + kappa[:, None, None] * (j_tip - j_flange))  # (F, 3, m), rank 2
    wanted = torch.cat([velocity[found], torch.zeros(int(found.sum()), 3, dtype=torch.float64)], dim=-1)
    speeds[found] = (torch.linalg.pinv(torch.cat([j_tip, j_port], dim=1), rtol=1e-9) @ wanted[..., None])[..., 0].abs()
    return speeds


def _collect(kinematics, result, indices: torch.Tensor, reachable, checked, found) -> None:
    """Copy one search's verdicts on path points ``indices`` into the per-point records."""
    verdicts = result.reachable[0].cpu()
    for j, k in enumerate(indices.tolist()):
        checked[k], reachable[k] = True, bool(verdicts[j])
        if not reachable[k]:
            found[k] = {
                "tip_error_mm": _mm(result.tip_error[0, j]),
                "d_perp_mm": _mm(result.d_perp[0, j]),
                "binding": result.binding(0, j, kinematics),
            }


def _mm(metres: torch.Tensor) -> float | None:
    value = float(metres) * 1e3
    return value if math.isfinite(value) else None

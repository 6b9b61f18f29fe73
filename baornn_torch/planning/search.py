"""Reachability under an incision: is there a pose that puts the tool tip on a target while the shaft
passes through a port, within the joint limits? Batched over ports × targets × starting poses, and
answered by the project's own search: BAORNN's virtual robots, objective neurons and if-gate, with a
model robot as the candidate (values of the tool's pose only; no analytic Jacobian).

"Reachable" means a pose θ inside the joint limits with ||x_t − f(θ)|| ≤ ``tolerance``, d⊥ ≤
``tolerance`` and κ ∈ [0, 1] (eq. 5, 9, 10): the same geometry the controller is held to.

Facts of the geometry answer pairs before any search. With the tip at the target and the tool line
through the port, the tool's direction u is fixed (from the port to the target) and κ = 1 − depth/L,
where depth = |x_t − P_rcm|: a target deeper than the tool length L is unreachable from that port, and
the smallest tip error any admissible pose can have is depth − L (the tip is at most L beyond the
flange, and the flange must stay outside the port). The flange must then sit at x_t − L u: no pose
puts it farther from the first joint than the sum of the arm's link lengths (each the fixed distance
between consecutive joint origins), the arm's reach. And on an arm with a spherical shoulder and wrist
(the iiwa), the wrist point is fixed too, which bounds joints 2, 4 and 6 from below in every pose
(:mod:`~baornn_torch.planning.proofs`): a pair whose bound exceeds a limit is proven unreachable.

The search runs jobs (one port–target pair from one starting pose) in a pool of at most ``batch``
trials. Every pair first tries its first start (the home pose when given); the pairs that did not reach
their target then try the other starts, and a pair's remaining jobs end as soon as one of them gets
there. Each iteration offers a job's cell one candidate, the minimiser of the tool's local linear model
fitted by 2m virtual robots (:class:`~baornn_torch.plus.model_robot.ModelRobot`, damped as in
Levenberg–Marquardt: less after an accepted step, more after a rejected one), then runs
``antenna_iterations`` BAORNN iterations with antennae shaped by g's probed curvature. A job ends when
it reaches the target (checked every iteration, so the pool refills at once), when it stalls (g fell by
less than ``stall_ratio`` in ``patience`` iterations in a row: a local minimum, in practice a joint
limit) or after ``iterations``. A pair that failed every start but came within ``retry_within`` of a
valid pose, a near miss at the edge of the reachable set, gets ``retry_starts`` more.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import NamedTuple

import torch

from .. import presets
from ..errors import ConfigError, NonFiniteError, ShapeError, require
from ..kinematics import Kinematics
from ..objective import evaluate, kappa_violation
from ..plus.model_robot import DAMPING_MAX, DAMPING_MIN, ModelRobot
from ..state import CellState
from .proofs import SphericalArm

#: a joint this close to a limit [rad] at the best pose found is named as what binds
AT_LIMIT = 1e-3


@dataclass(frozen=True)
class ReachOptions:
    """How hard the search tries; the defaults are what the benchmark's agreement figures were measured with."""

    starts: int = 16  # starting poses per pair: the home pose (if given), then uniform draws in the limits
    iterations: int = 60  # the most iterations one job runs (each a model step, then the antennae's)
    tolerance: float = 1e-5  # [m], on the tip error and on d⊥
    pairs: int = 8  # antenna pairs of the search cell
    rcm_weight: float = 2.5  # Λ of the search's objective
    antenna_iterations: int = 0  # BAORNN iterations after each model step, antennae shaped to g's curvature
    damping: float = 1e-3  # the model step's first Levenberg–Marquardt damping, relative to its stiffest curvature
    stall_ratio: float = 0.99  # an iteration that leaves g above this factor of its value before makes no progress
    patience: int = 6  # iterations in a row without progress after which a job has stalled
    proofs: bool = True  # rule pairs out by the S-R-S arm's joint-angle bounds (planning.proofs) before any search
    retry_starts: int = 48  # more uniform starts for a pair that failed all ``starts`` but came within ``retry_within``
    retry_within: float = 1e-3  # [m] of a valid pose (max(tip error, d⊥) plus L·dist(κ, [0, 1]))
    batch: int = 8192  # the most trials in one FK batch
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("starts", "iterations", "pairs", "patience", "batch"):
            value = getattr(self, name)
            require(int(value) == value and value >= 1, ConfigError, f"reach search: {name} must be an integer >= 1, got {value!r}")
        for name in ("antenna_iterations", "retry_starts"):
            value = getattr(self, name)
            require(int(value) == value and value >= 0, ConfigError, f"reach search: {name} must be an integer >= 0, got {value!r}")
        require(
            math.isfinite(self.retry_within) and self.retry_within >= 0,
            ConfigError,
            f"reach search: retry_within must be a finite length >= 0 m, got {self.retry_within!r}",
        )
        require(
            math.isfinite(self.damping) and self.damping > 0,
            ConfigError,
            f"reach search: damping must be finite and > 0, got {self.damping!r}",
        )
        require(
            math.isfinite(self.tolerance) and self.tolerance > 0,
            ConfigError,
            f"reach search: tolerance must be a finite length > 0 m, got {self.tolerance!r}",
        )
        require(
            math.isfinite(self.rcm_weight) and self.rcm_weight > 0,
            ConfigError,
            f"reach search: rcm_weight must be finite and > 0, got {self.rcm_weight!r}",
        )
        require(0 < self.stall_ratio <= 1, ConfigError, f"reach search: stall_ratio must be in (0, 1], got {self.stall_ratio!r}")

    @classmethod
    def from_config(cls, node, **overrides) -> ReachOptions:
        """From a ``ReachSearchConfig`` node (starts, iterations, pairs, antenna_iterations, proofs, retry_starts, batch, seed)."""
        keys = ("starts", "iterations", "pairs", "antenna_iterations", "proofs", "retry_starts", "batch", "seed")
        return cls(**{key: node[key] for key in keys}, **overrides)


class ReachResult(NamedTuple):
    """The search's answer per port–target pair, each (N_p, N_t, ...), at the best pose found."""

    reachable: torch.Tensor  # bool
    theta: torch.Tensor  # (N_p, N_t, m) the pose (NaN where the depth alone rules the pair out)
    tip_error: torch.Tensor  # [m]; where too deep, the lower bound depth − L
    d_perp: torch.Tensor  # [m] (0 where too deep: the bound assumes the line through the port)
    kappa: torch.Tensor
    joint_margin: torch.Tensor  # [rad] the smallest distance of any joint to its limit (NaN where too deep)
    tightest_joint: torch.Tensor  # long: the joint with that margin, 0-based (−1 where too deep)
    at_upper: torch.Tensor  # bool: that joint's nearer limit is its upper one
    too_deep: torch.Tensor  # bool: depth |x_t − P_rcm| exceeds the tool length
    flange_distance: torch.Tensor  # [m] from the first joint to where the flange must be, x_t − L u
    beyond_reach: torch.Tensor  # bool: that is farther than the arm's reach (tip error, d⊥, κ and θ are NaN)
    arm_reach: float  # [m] the sum of the arm's link lengths, first joint to flange
    proven: torch.Tensor  # bool: ruled out by an S-R-S bound (planning.proofs; tip error, d⊥, κ and θ are NaN)
    proof_joint: torch.Tensor  # long: the joint whose limit proves it, 0-based (−1: none; a wrist beyond the stretch)
    proof_angle: torch.Tensor  # [rad] the least angle that joint would need (inf: the wrist beyond the arm's stretch)
    starts_used: torch.Tensor  # long: starting poses tried before the pair was reached (or all of them)
    starts: int  # the starting poses a "no" failed from (a near miss: starts + retry_starts; see starts_used)
    iterations: int  # the most iterations per start

    def binding(self, port: int, target: int, kinematics: Kinematics) -> str:
        """What stops pair (``port``, ``target``), in words ('' where it is reachable)."""
        if bool(self.reachable[port, target]):
            return ""
        if bool(self.too_deep[port, target]):
            return f"the insertion depth exceeds the tool length by {float(self.tip_error[port, target]) * 1e3:.1f} mm"
        if bool(self.beyond_reach[port, target]):
            return (
                f"the flange would have to be {float(self.flange_distance[port, target]):.3f} m from the first joint, "
                f"beyond the arm's reach of {self.arm_reach:.3f} m"
            )
        if bool(self.proven[port, target]):
            joint = int(self.proof_joint[port, target])
            angle = float(self.proof_angle[port, target])
            if not math.isfinite(angle):
                return "the wrist would have to be farther from the shoulder than the upper arm and forearm reach"
            limit = max(abs(float(kinematics.lower[joint])), abs(float(kinematics.upper[joint])))
            return (
                f"joint {joint + 1} would need at least {math.degrees(angle):.2f}° in every pose (its limit is ±{math.degrees(limit):.2f}°)"
            )
        joint = int(self.tightest_joint[port, target])
        if float(self.joint_margin[port, target]) <= AT_LIMIT:
            side, limits = ("upper", kinematics.upper) if bool(self.at_upper[port, target]) else ("lower", kinematics.lower)
            return f"joint {joint + 1} at its {side} limit ({math.degrees(float(limits[joint])):.1f}°)"
        return "no joint at a limit: the arm cannot place the tool there (out of its workspace)"


class PoseVerdict(NamedTuple):
    """How far a tool pose is from reaching its target through its port, each (N,)."""

    reached: torch.Tensor  # bool: tip error ≤ tolerance, d⊥ ≤ tolerance and κ ∈ [0, 1]
    tip_error: torch.Tensor  # [m]
    d_perp: torch.Tensor  # [m]
    kappa: torch.Tensor
    residual: torch.Tensor  # [m] max(tip error, d⊥) + L·dist(κ, [0, 1]): how far from a valid pose


def pose_verdict(flange, tip, targets, ports, tolerance: float, tool_length: float) -> PoseVerdict:
    """The definition of "reachable" that the search, the Jacobian peer and the Drake peer all apply."""
    geometry = evaluate(flange, tip, targets, ports, 0.0)
    tip_error, d_perp = geometry.tracking_sq.sqrt(), geometry.d_perp_sq.sqrt()
    outside = kappa_violation(geometry.kappa)
    reached = (tip_error <= tolerance) & (d_perp <= tolerance) & (outside == 0)
    return PoseVerdict(reached, tip_error, d_perp, geometry.kappa, torch.maximum(tip_error, d_perp) + tool_length * outside)


def _points(name: str, value, like: torch.Tensor) -> torch.Tensor:
    points = torch.as_tensor(value, dtype=like.dtype, device=like.device)
    if points.dim() == 1:
        points = points.unsqueeze(0)
    require(points.dim() == 2 and points.shape[-1] == 3, ShapeError, f"{name} must have shape (N, 3), got {tuple(points.shape)}")
    require(points.shape[0] >= 1, ConfigError, f"{name} is empty: give at least one point")
    bad = ~torch.isfinite(points).all(-1)
    if bool(bad.any()):
        raise NonFiniteError(f"{name} must be finite: point {int(bad.nonzero()[0])} is {points[bad][0].tolist()}")
    return points


def search_reach(
    kinematics: Kinematics,
    ports,
    targets,
    home: torch.Tensor | None = None,
    options: ReachOptions = ReachOptions(),
    paired: bool = False,
) -> ReachResult:
    """Decide reachability of every target (N_t, 3) from every port (N_p, 3) → :class:`ReachResult`.

    ``paired``: target i through port i only (N_p = N_t = N; a port that moves along a path); the
    result's grids are then (1, N).

    ``home`` (m,) is every pair's first start when given (a run's home pose), else all starts are drawn.
    The search runs in float64 whatever the model's dtype: a float32 search cannot resolve the 0.01 mm
    tolerance (its curvature probe steps ε^(1/4) = 0.018 rad), and would call reachable targets
    unreachable. Results are float64.
    """
    if kinematics.lower.dtype != torch.float64:
        kinematics = copy.deepcopy(kinematics).double()
    like = kinematics.lower
    if home is not None:
        home = torch.as_tensor(home).to(like)
    ports, targets = _points("ports", ports, like), _points("targets", targets, like)
    n_ports, n_targets = ports.shape[0], targets.shape[0]
    if paired:
        require(n_ports == n_targets, ShapeError, f"paired ports and targets must be as many, got {n_ports} ports and {n_targets} targets")
        pair_port = pair_target = torch.arange(n_targets, device=like.device)
    else:
        pair_port = torch.arange(n_ports, device=like.device).repeat_interleave(n_targets)
        pair_target = torch.arange(n_targets, device=like.device).repeat(n_ports)
    depth = (targets[pair_target] - ports[pair_port]).norm(dim=-1)
    too_deep = depth > kinematics.tool_length
    shoulder, arm_reach = arm_reach_sphere(kinematics)
    direction = (targets[pair_target] - ports[pair_port]) / depth.clamp_min(1e-12)[:, None]
    flange_distance = (targets[pair_target] - kinematics.tool_length * direction - shoulder).norm(dim=-1)
    beyond_reach = ~too_deep & (flange_distance > arm_reach)
    arm = SphericalArm.of(kinematics) if options.proofs else None
    if arm is not None:
        proof = arm.prove(ports[pair_port], targets[pair_target], kinematics.tool_length, options.tolerance)
        proven = proof.ruled_out & ~too_deep & ~beyond_reach
    else:
        proven = torch.zeros_like(too_deep)
        proof = None
    ruled_out = too_deep | beyond_reach | proven
    unknown = beyond_reach | proven  # no pose to report

    generator = torch.Generator(device=like.device).manual_seed(int(options.seed))
    search = _Search(kinematics, ports[pair_port], targets[pair_target], home, options, generator)
    # first every pair from its first start (the home pose), then the pairs not reached yet from the rest
    candidates = (~ruled_out).nonzero().squeeze(-1)
    search.run([(0, candidates)])
    search.run([(s, candidates) for s in range(1, options.starts)])
    # a near miss (within ``retry_within`` of a valid pose) is where more starts can still find one
    near = candidates[~search.reached[candidates] & (search.best.residual[candidates] <= options.retry_within)]
    if near.numel():
        search.run([(s, near) for s in range(options.starts, options.starts + options.retry_starts)])

    best = search.best
    margin_low, margin_high = best.theta - kinematics.lower, kinematics.upper - best.theta
    margins = torch.minimum(margin_low, margin_high)
    joint_margin, tightest = margins.min(dim=-1)
    at_upper = margin_high.gather(-1, tightest[:, None])[:, 0] < margin_low.gather(-1, tightest[:, None])[:, 0]
    nan = torch.full_like(depth, float("nan"))
    shape = (1, n_targets) if paired else (n_ports, n_targets)

    def grid(t):
        return t.reshape(shape + t.shape[1:])

    return ReachResult(
        reachable=grid(search.reached & ~ruled_out),
        theta=grid(torch.where(ruled_out[:, None], float("nan"), best.theta)),
        tip_error=grid(torch.where(too_deep, depth - kinematics.tool_length, torch.where(unknown, nan, best.tip_error))),
        d_perp=grid(torch.where(too_deep, 0.0, torch.where(unknown, nan, best.d_perp))),
        kappa=grid(torch.where(too_deep, 1.0 - depth / kinematics.tool_length, torch.where(unknown, nan, best.kappa))),
        joint_margin=grid(torch.where(ruled_out, nan, joint_margin)),
        tightest_joint=grid(torch.where(ruled_out, -1, tightest)),
        at_upper=grid(at_upper & ~ruled_out),
        too_deep=grid(too_deep),
        flange_distance=grid(flange_distance),
        beyond_reach=grid(beyond_reach),
        arm_reach=arm_reach,
        proven=grid(proven),
        proof_joint=grid(torch.where(proven, proof.joint, -1) if proof is not None else torch.full_like(pair_port, -1)),
        proof_angle=grid(torch.where(proven, proof.needed, nan) if proof is not None else nan),
        starts_used=grid(search.starts_used),
        starts=int(options.starts),
        iterations=int(options.iterations),
    )


def arm_reach_sphere(kinematics: Kinematics) -> tuple[torch.Tensor, float]:
    """(the first joint's origin (3,), the arm's reach [m]): no pose puts the flange farther from that origin.

    Each link's length, the distance between consecutive joint origins (and from the last to the flange),
    is the same in every pose, so their sum bounds the distance (triangle inequality).
    """
    zero = torch.zeros((1, kinematics.n_joints), dtype=kinematics.lower.dtype, device=kinematics.lower.device)
    pose = kinematics(zero)
    chain = torch.cat([pose.joints[0], pose.flange], dim=0)  # (m + 1, 3)
    return chain[0], float((chain[1:] - chain[:-1]).norm(dim=-1).sum())


class _Best(NamedTuple):
    theta: torch.Tensor  # (N, m)
    tip_error: torch.Tensor  # (N,)
    d_perp: torch.Tensor
    kappa: torch.Tensor
    residual: torch.Tensor  # max(tip error, d⊥) + L·dist(κ, [0, 1]): how far from a valid pose


class _Search:
    """The job pool behind :func:`search_reach`: one BAORNN cell over the active jobs, refilled as they end."""

    def __init__(self, kinematics, rcm_points, targets, home, options: ReachOptions, generator) -> None:
        self.kinematics, self.options, self.generator = kinematics, options, generator
        self.rcm_points, self.targets, self.home = rcm_points, targets, home
        n, m = targets.shape[0], kinematics.n_joints
        like = kinematics.lower
        self.reached = torch.zeros(n, dtype=torch.bool, device=like.device)
        self.starts_used = torch.zeros(n, dtype=torch.long, device=like.device)
        inf = torch.full((n,), float("inf"), dtype=like.dtype, device=like.device)
        self.best = _Best(
            torch.full((n, m), float("nan"), dtype=like.dtype, device=like.device), inf.clone(), inf.clone(), inf.clone(), inf
        )
        self.model = ModelRobot(kinematics, options.rcm_weight)
        self.cell = presets.compose(
            kinematics,
            rcm_points[:1],
            options.rcm_weight,
            pairs=options.pairs,
            adaptive_step=True,
            shaped_antennae=True,
            kappa_mode="penalty",
            seed=options.seed,
        )

    def _starting_poses(self, start: int, count: int) -> torch.Tensor:
        kin = self.kinematics
        if start == 0 and self.home is not None:
            return self.home.to(kin.lower).expand(count, -1).clone()
        u = torch.rand((count, kin.n_joints), generator=self.generator, dtype=kin.lower.dtype, device=kin.lower.device)
        return kin.lower + u * (kin.upper - kin.lower)

    def run(self, queue: list[tuple[int, torch.Tensor]]) -> None:
        options = self.options
        device = self.reached.device
        pairs = torch.zeros(0, dtype=torch.long, device=device)  # the pair of each active job
        age = torch.zeros(0, dtype=torch.long, device=device)
        slow = torch.zeros(0, dtype=torch.long, device=device)  # iterations in a row without progress
        damping = torch.zeros(0, dtype=self.kinematics.lower.dtype, device=device)
        state: CellState | None = None
        queue = list(queue)
        while True:
            # refill: the next starts of pairs not reached yet, up to the batch size
            while queue and pairs.numel() < options.batch:
                start, waiting = queue[0]
                waiting = waiting[~self.reached[waiting]]
                room = options.batch - pairs.numel()
                taken, rest = waiting[:room], waiting[room:]
                if rest.numel():
                    queue[0] = (start, rest)
                else:
                    queue.pop(0)
                if taken.numel() == 0:
                    continue
                self.starts_used[taken] = start + 1
                fresh = self._initial(self._starting_poses(start, taken.numel()), taken)
                state = (
                    fresh
                    if state is None
                    else CellState(*(None if a is None else torch.cat([a, b]) for a, b in zip(state, fresh, strict=True)))
                )
                zeros = torch.zeros_like(taken)
                pairs, age, slow = torch.cat([pairs, taken]), torch.cat([age, zeros]), torch.cat([slow, zeros])
                damping = torch.cat([damping, torch.full(taken.shape, options.damping, dtype=damping.dtype, device=device)])
            if pairs.numel() == 0:
                return
            self._point_cell(pairs)
            x, ports = self.targets[pairs], self.rcm_points[pairs]
            g_before = state.g
            candidate = self.model.propose(state.theta, state.flange, state.tip, x, ports, damping)
            state, accepted = self.cell.gate(state, x, candidate)
            damping = torch.where(accepted, damping / 3, damping * 8).clamp(DAMPING_MIN, DAMPING_MAX)
            if options.antenna_iterations:
                state, _ = self.cell.begin_control_step(state, x)  # the antennae shaped to g's curvature here
                for _ in range(options.antenna_iterations):
                    state, _ = self.cell(state, x)
            age = age + 1
            reached, _ = self._record(state, pairs)
            # the model step converges quadratically near a solution, so a job that makes no progress for
            # ``patience`` iterations in a row sits in a local minimum (in practice at a joint limit)
            slow = torch.where(state.g > options.stall_ratio * g_before, slow + 1, 0)
            done = reached | (slow >= options.patience) | (age >= options.iterations) | self.reached[pairs]
            keep = ~done
            pairs, age, slow, damping, state = pairs[keep], age[keep], slow[keep], damping[keep], state.index(keep)
            if pairs.numel() == 0:
                state = None

    def _point_cell(self, pairs: torch.Tensor) -> None:
        self.cell.objective.rcm_point = self.rcm_points[pairs]

    def _initial(self, theta: torch.Tensor, pairs: torch.Tensor) -> CellState:
        self._point_cell(pairs)
        state = self.cell.initial_state(theta, self.targets[pairs])
        return state._replace(
            antennae=torch.eye(theta.shape[1], dtype=theta.dtype, device=theta.device).expand(theta.shape[0], -1, -1).clone()
        )

    def _record(self, state: CellState, pairs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Keep each pair's best pose so far; mark the jobs that reached their target → (reached, residual)."""
        verdict = pose_verdict(
            state.flange, state.tip, self.targets[pairs], self.rcm_points[pairs], self.options.tolerance, self.kinematics.tool_length
        )
        reached, tip_error, d_perp, residual = verdict.reached, verdict.tip_error, verdict.d_perp, verdict.residual
        # each pair's best among its active jobs (ties: the first job), where it beats the best so far
        n, rows = self.reached.numel(), torch.arange(pairs.numel(), device=pairs.device)
        smallest = self.best.residual.scatter_reduce(0, pairs, residual, "amin")
        improves = (residual == smallest[pairs]) & (residual < self.best.residual[pairs])
        first = torch.full((n,), pairs.numel(), device=pairs.device).scatter_reduce(0, pairs[improves], rows[improves], "amin")
        better = (first < pairs.numel()).nonzero().squeeze(-1)
        if better.numel():
            chosen = first[better]
            for field, value in (
                ("theta", state.theta),
                ("tip_error", tip_error),
                ("d_perp", d_perp),
                ("kappa", verdict.kappa),
                ("residual", residual),
            ):
                getattr(self.best, field)[better] = value[chosen]
        self.reached |= torch.zeros_like(self.reached).index_fill(0, pairs[reached], True)
        return reached, residual

"""Port placement by gradient (``plan=port_gradient``): the port P_rcm on the body-surface disc that
minimises a joint-space cost of the whole path, found by a torch optimiser through the controller's
implicit backward (:mod:`baornn_torch.grad`), and beside it the best port of a dense grid of the same
disc under the same cost, each rollout counted and timed.

The cost of a port is that of the rollout through it: each joint's limit barrier
r²/((θ − θ_min)(θ_max − θ)) − 1 (0 mid-range, r the half-range, infinite at a limit) summed over the
joints and averaged over the path, plus ``motion_weight`` times the joint motion's squared norm
Σ_t |θ_{t+1} − θ_t|². The path stays where it is (the anatomy does not move with the port); the arm
settles through each port from the home pose and follows the path.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import NamedTuple

import torch

from ..errors import ConfigError, require
from .sets import port_disc, surface_frame


def joint_cost(theta: torch.Tensor, lower: torch.Tensor, upper: torch.Tensor, motion_weight: float) -> torch.Tensor:
    """The cost (B,) of joint trajectories ``theta`` (T, B, m): the limit barrier averaged over the path plus
    ``motion_weight`` × Σ_t |θ_{t+1} − θ_t|² (see the module)."""
    half = (upper - lower) / 2
    gap = ((theta - lower) * (upper - theta)).clamp_min(1e-12)  # finite at a limit, so no NaN reaches a gradient
    barrier = (half.square() / gap - 1.0).sum(-1).mean(0)
    barrier = torch.where(((theta > lower) & (theta < upper)).all(-1).all(0), barrier, math.inf)  # a limit reached
    motion = (theta[1:] - theta[:-1]).square().sum(-1).sum(0)
    return barrier + motion_weight * motion


class Evaluation(NamedTuple):
    """One batch of ports' rollouts."""

    cost: torch.Tensor  # (B,) with its graph back to the ports where they require grad
    solved: torch.Tensor  # (B,) bool: every step of the rollout was solved (its implicit gradient exact)


class PortProblem:
    """The ports of a disc and the cost of the path through each: ``evaluate`` runs one rollout per port,
    batched, and counts them.

    Args:
        experiment: a built :class:`~baornn_torch.experiment.Experiment` with one trial (its network,
            path, lead-in and home pose are used; the port is replaced).
        center, normal, radius: the disc [m].
        motion_weight: the joint motion's weight in the cost.
        chunk: ports per batched rollout at most (memory).
    """

    def __init__(self, experiment, center, normal, radius: float, motion_weight: float, chunk: int = 256) -> None:
        require(math.isfinite(radius) and radius > 0, ConfigError, f"plan.surface.radius must be a finite length > 0 m, got {radius!r}")
        require(
            math.isfinite(motion_weight) and motion_weight >= 0,
            ConfigError,
            f"plan.gradient.motion_weight must be finite and >= 0, got {motion_weight!r}",
        )
        self.experiment, self.radius, self.motion_weight, self.chunk = experiment, float(radius), float(motion_weight), int(chunk)
        like = experiment.home
        u, v, _ = surface_frame(normal)
        self.normal = [float(x) for x in normal]
        self.center = torch.as_tensor(center, dtype=like.dtype, device=like.device)
        self.axes = torch.stack([u, v]).to(like)  # (2, 3): the disc's in-plane directions
        self.rollouts = 0

    def ports(self, coords: torch.Tensor) -> torch.Tensor:
        """Disc coordinates (B, 2) [m] → ports (B, 3)."""
        return self.center + coords @ self.axes

    def evaluate(self, ports: torch.Tensor) -> Evaluation:
        """The cost of the path through each port (B, 3), by rollouts of ``chunk`` ports at most."""
        costs, solved = [], []
        for part in ports.split(self.chunk):
            cost, ok = self._rollout(part)
            costs.append(cost)
            solved.append(ok)
        return Evaluation(torch.cat(costs), torch.cat(solved))

    def _rollout(self, ports: torch.Tensor):
        exp, network = self.experiment, self.experiment.network
        batch = ports.shape[0]
        self.rollouts += batch
        network.rest_port = ports.detach()  # settling meets each trial's own port
        reference = exp.reference[:, :1].expand(-1, batch, 3)
        port = ports.unsqueeze(0).expand(reference.shape[0], batch, 3)
        lead_in = None if exp.lead_in is None else exp.lead_in[:, :1].expand(-1, batch, 3)
        lead_in_port = None if lead_in is None else ports.detach().unsqueeze(0).expand(lead_in.shape[0], batch, 3)
        rollout = network(
            exp.home[:1].expand(batch, -1),
            reference,
            start_reference=exp.start,
            lead_in=lead_in,
            port=port,
            lead_in_port=lead_in_port,
        )
        kin = exp.kinematics
        solved = network.converged.all(0) if network.converged is not None else torch.ones(batch, dtype=torch.bool)
        return joint_cost(rollout.theta, kin.lower, kin.upper, self.motion_weight), solved


def to_disc(free: torch.Tensor, radius: float) -> torch.Tensor:
    """Unconstrained coordinates (B, 2) → points of the open disc of ``radius``, smoothly (w ↦ R w/√(1+|w|²))."""
    return radius * free / (1.0 + free.square().sum(-1, keepdim=True)).sqrt()


def from_disc(coords: torch.Tensor, radius: float) -> torch.Tensor:
    """The inverse of :func:`to_disc` for points strictly inside the disc."""
    scaled = coords / radius
    return scaled / (1.0 - scaled.square().sum(-1, keepdim=True)).sqrt()


class GradientResult(NamedTuple):
    """What :func:`search_by_gradient` reached, and what it took."""

    coords: torch.Tensor  # (2,) the best port's disc coordinates [m]
    port: torch.Tensor  # (3,)
    cost: float
    rollouts: int
    wall_s: float
    history: list  # [(rollouts so far, best cost so far)] after each evaluation
    unsolved_evaluations: int  # evaluations whose rollout had a step not solved (its gradient approximate)


def search_by_gradient(problem: PortProblem, starts: torch.Tensor, budget: int, iterations: int) -> GradientResult:
    """L-BFGS (strong Wolfe line search) over the disc from each start (S, 2) [m], the starts batched in
    one rollout per evaluation, until ``budget`` rollouts or ``iterations`` L-BFGS iterations. The result is
    the best port any evaluation reached (each one a real rollout's cost)."""
    require(
        int(budget) >= starts.shape[0], ConfigError, f"plan.gradient.budget ({budget}) must allow one rollout per start ({starts.shape[0]})"
    )
    started, before = time.perf_counter(), problem.rollouts
    free = from_disc(starts, problem.radius).clone().requires_grad_(True)
    evaluations = max(1, int(budget) // starts.shape[0])
    optimiser = torch.optim.LBFGS([free], lr=1.0, max_iter=int(iterations), max_eval=evaluations, line_search_fn="strong_wolfe")
    best = {"cost": math.inf, "coords": starts[0].clone()}
    history, unsolved = [], [0]

    def closure():
        optimiser.zero_grad()
        coords = to_disc(free, problem.radius)
        result = problem.evaluate(problem.ports(coords))
        cost = result.cost
        unsolved[0] += int((~result.solved).any())
        finite = torch.isfinite(cost)
        # a start whose port lets a joint reach its limit has an infinite cost: the others carry the step
        total = torch.where(finite, cost, 0.0).sum() + (~finite).sum() * 1e6
        total.backward()
        values = torch.where(finite, cost.detach(), math.inf)
        index = int(values.argmin())
        if float(values[index]) < best["cost"]:
            best.update(cost=float(values[index]), coords=coords[index].detach().clone())
        history.append((problem.rollouts - before, best["cost"]))
        return total

    optimiser.step(closure)
    coords = best["coords"]
    return GradientResult(
        coords,
        problem.ports(coords[None])[0].detach(),
        best["cost"],
        problem.rollouts - before,
        time.perf_counter() - started,
        history,
        unsolved[0],
    )


class GridResult(NamedTuple):
    """The grid's costs, its best port, and what it took."""

    coords: torch.Tensor  # (N, 2)
    costs: torch.Tensor  # (N,)
    best: int
    rollouts: int
    wall_s: float


def search_grid(problem: PortProblem, n: int) -> GridResult:
    """The cost of ``n`` ports spread evenly over the disc (the sunflower of ``plan=port``), without gradients."""
    started, before = time.perf_counter(), problem.rollouts
    coords = port_disc(problem.center.tolist(), problem.normal, problem.radius, n)[1].to(problem.center)
    with torch.no_grad():
        costs = problem.evaluate(problem.ports(coords)).cost
    best = int(torch.where(torch.isfinite(costs), costs, math.inf).argmin())
    return GridResult(coords, costs, best, problem.rollouts - before, time.perf_counter() - started)


def experiment_config(cfg):
    """The run that defines the cost: conf/config.yaml with ``plan.gradient.experiment``'s overrides, on the
    plan's robot, scene, dtype and device, one trial."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    from ..kinematics import PROJECT_ROOT

    overrides = [str(o) for o in cfg.plan.gradient.experiment] + ["trials=1"]
    if GlobalHydra.instance().is_initialized():  # inside baornn-plan (or a test's compose context)
        run = compose("config", overrides=overrides)
    else:
        with initialize_config_dir(config_dir=str(PROJECT_ROOT / "conf"), version_base="1.3"):
            run = compose("config", overrides=overrides)
    run.robot, run.scene, run.dtype, run.device = cfg.robot, cfg.scene, cfg.dtype, cfg.device
    return run


def port_problem(cfg) -> PortProblem:
    """The :class:`PortProblem` of ``cfg`` (a ``baornn-plan`` config): the experiment is built and settled
    once at the scene's port; each candidate port's rollout inserts from that pose with the Jacobian
    RCM controller as its settling cell (a few Gauss-Newton iterations through a port centimetres away)."""
    from ..baselines import ExtendedJacobianRCM
    from ..experiment import build_experiment
    from ..rollout.settle import settle

    task = cfg.plan.gradient
    for name in ("starts", "budget", "iterations", "grid", "chunk"):
        value = task[name]
        least = 0 if name == "grid" else 1
        require(int(value) == value and value >= least, ConfigError, f"plan.gradient.{name} must be an integer >= {least}, got {value!r}")
    experiment = build_experiment(experiment_config(cfg))
    network = experiment.network
    with torch.no_grad():
        state, _ = settle(network.settle_cell, experiment.home, experiment.start, network.settle_options)
    network.settle_cell = ExtendedJacobianRCM(experiment.kinematics, experiment.rcm_point, rcm_weight=1.0)
    # Gauss-Newton inserts in tens of iterations where a port is reachable; one that is not stays unsettled
    # (its path's cost says so) instead of holding the batch for the settling cap
    network.settle_options = dataclasses.replace(
        network.settle_options, tracking_tolerance=1e-9, rcm_tolerance=1e-9, max_iterations=200, check_every=20, restart_stalled=False
    )
    experiment = experiment._replace(home=state.theta)
    surface = cfg.plan.surface
    center = surface.center if surface.center is not None else cfg.scene.rcm_point
    problem = PortProblem(
        experiment, [float(c) for c in center], surface.normal, float(surface.radius), float(task.motion_weight), int(task.chunk)
    )
    return problem


def port_gradient_record(cfg) -> dict:
    """Run ``plan=port_gradient``: the grid, then the gradient search, on the same problem → the record."""
    import warnings

    task = cfg.plan.gradient
    problem = port_problem(cfg)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the grid's far ports leave the incision by design; the costs say so
        grid = search_grid(problem, int(task.grid)) if int(task.grid) > 0 else None
    starts = port_disc(problem.center.tolist(), problem.normal, problem.radius, int(task.starts))[1].to(problem.center)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        found = search_by_gradient(problem, starts, int(task.budget), int(task.iterations))
    record = {
        "controller": problem.experiment.network.cell.__class__.__name__,
        "steps": int(problem.experiment.reference.shape[0]),
        "cost": {
            "limit_barrier": "sum over joints of r^2/((q - q_min)(q_max - q)) - 1, mean over the path",
            "motion_weight": problem.motion_weight,
        },
        "surface": {"center": problem.center.tolist(), "normal": problem.normal, "radius": problem.radius},
        "gradient": {
            "port": found.port.tolist(),
            "coords": found.coords.tolist(),
            "cost": found.cost,
            "rollouts": found.rollouts,
            "wall_s": found.wall_s,
            "starts": int(task.starts),
            "history": [list(h) for h in found.history],
            "unsolved_evaluations": found.unsolved_evaluations,
            "warnings": sorted({str(w.message) for w in caught})[:5],
        },
    }
    if grid is not None:
        finite = torch.isfinite(grid.costs)
        record["grid"] = {
            "n": int(task.grid),
            "rollouts": grid.rollouts,
            "wall_s": grid.wall_s,
            "best": {
                "index": grid.best,
                "port": problem.ports(grid.coords[grid.best][None])[0].tolist(),
                "coords": grid.coords[grid.best].tolist(),
                "cost": float(grid.costs[grid.best]),
            },
            "finite": int(finite.sum()),
            "coords": grid.coords.tolist(),
            "costs": [float(c) if math.isfinite(c) else None for c in grid.costs.tolist()],
        }
        record["gradient_cost_over_grid_best"] = found.cost / float(grid.costs[grid.best])
        record["rollouts_over_grid"] = found.rollouts / grid.rollouts
    return record

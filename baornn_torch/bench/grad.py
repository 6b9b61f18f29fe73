"""Gradients through the controller: what a backward pass costs, and whether it is right.

Rows by ``kind``:

* ``backward`` {controller, backward ("implicit" | "unrolled"), iterations_per_step, pairs, steps, trials,
  forward_s (the whole forward call: settling, lead-in and the recorded steps), steps_s (the recorded steps
  alone), backward_s, backward_over_forward, backward_over_steps, peak_memory_mb, solved_fraction, gradient}: one rollout of
  the circle with an offset of the whole path requiring grad, then the backward pass of a joint-space loss
  (:func:`~baornn_torch.planning.port_gradient.joint_cost`, summed over the trials). The memory is the
  process's peak resident set above its level before the rollout (each row in a fresh process).
* ``agreement`` {controller, steps, trials, iterations_per_step, relative_difference, implicit, unrolled}:
  the offset's gradient by both modes on the same rollout's seed.
* ``finite_differences`` {robot, relative_error}: the implicit gradient against central differences of a
  min-norm Gauss-Newton re-solve (float64, h = 1e-5) at a solved pose, in x_r, P_rcm and the tool length.
* ``port_gradient`` {controller, steps, gradient_cost, gradient_rollouts, gradient_wall_s, grid, grid_cost,
  grid_rollouts, grid_wall_s, cost_ratio, rollout_ratio}: ``baornn-plan plan=port_gradient`` at its defaults.
"""

from __future__ import annotations

import json
import subprocess
import sys

from ..rollout.records import Observer
from .common import number

NAME = "grad"
HEADING = "## Gradients through the controller"

#: (controller overrides, label)
BAORNN_PLUS = ["controller=baornn_plus"]
JACOBIAN = ["controller=rcm_jacobian"]


def run(mode: str, select) -> list[dict]:
    """This section's rows at ``mode``'s sizes (``full``, ``quick`` or ``tiny``), the rows ``select`` wants."""
    tiny, quick = mode == "tiny", mode == "quick"
    steps, trials = (5, 2) if tiny else (200, 16) if quick else (1000, 64)
    # the unrolled rows are smaller: their graph grows with T·K·B (64 antenna pairs a trial, each an FK)
    short, few = (3, 2) if tiny else (10, 4) if quick else (20, 8)
    specs = [
        ("baornn_plus", "implicit", 10, steps, trials),
        ("baornn_plus", "implicit", 5, steps, trials),
        ("rcm_jacobian", "implicit", 1, steps, trials),
        ("baornn_plus", "unrolled", 10, short, few),
        ("baornn_plus", "unrolled", 5, short, few),
        ("baornn_plus", "implicit", 10, short, few),
    ]
    if tiny:
        specs = [specs[0], specs[3]]
    rows = []
    for controller, backward, k, t, b in specs:
        if select.wants(controller, backward):
            rows.append(_in_fresh_process("backward_row", controller, backward, k, t, b))
    for controller in ("baornn_plus",) if tiny else ("baornn_plus", "baornn"):
        if select.wants(controller, "agreement"):
            rows.append(_in_fresh_process("agreement_row", controller, 10, 2 if tiny else short, few))
    if select.wants("finite_differences"):
        rows += [finite_difference_row(robot) for robot in (("iiwa",) if tiny else ("iiwa", "ur5e"))]
    if select.wants("port_gradient"):
        rows.append(port_gradient_row(tiny))
    return rows


def _in_fresh_process(function: str, *args) -> dict:
    """``function(*args)`` of this module in a fresh interpreter (its peak memory is its own) → its row."""
    code = f"import json, sys; from baornn_torch.bench import grad; print(json.dumps(grad.{function}(*json.loads(sys.argv[1]))))"
    proc = subprocess.run([sys.executable, "-c", code, json.dumps(args)], capture_output=True, text=True, timeout=3600)
    if proc.returncode != 0:
        return {"kind": function.removesuffix("_row"), "args": list(args), "error": proc.stderr.strip().splitlines()[-1][-300:]}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _resident_mb() -> float:
    import os

    with open("/proc/self/statm") as statm:
        return int(statm.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def _peak_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


def _experiment(controller: str, k: int, steps: int, trials: int, backward: str):
    from .common import compose_config

    cfg = compose_config(
        "config",
        [
            f"controller={controller}",
            f"controller.iterations_per_step={k}",
            f"steps={steps}",
            f"trials={trials}",
            "kinematics.backend=fused",  # the forward's FK, as the accuracy section runs it
        ],
    )
    from ..experiment import build_experiment

    experiment = build_experiment(cfg)
    experiment.network.backward = backward
    return experiment


class _StepClock(Observer):
    """When the recorded steps ran: the time of each step's end (the first one's start is not observed, so
    the steps' time is the span from the first end to the last, scaled by T / (T − 1))."""

    def __init__(self) -> None:
        self.ends: list[float] = []

    def on_step(self, record) -> None:
        import time

        self.ends.append(time.perf_counter())

    def steps_s(self) -> float | None:
        n = len(self.ends)
        return None if n < 2 else (self.ends[-1] - self.ends[0]) * n / (n - 1)


def _rollout_and_backward(experiment):
    """→ (the forward call's s, its recorded steps' s, the backward's s, the offset's gradient, the solved fraction)."""
    import time
    import warnings

    import torch

    from ..planning.port_gradient import joint_cost

    kin, network = experiment.kinematics, experiment.network
    offset = torch.zeros(3, dtype=kin.lower.dtype, requires_grad=True)
    lead_in = None if experiment.lead_in is None else experiment.lead_in + offset
    clock = _StepClock()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        started = time.perf_counter()
        rollout = network(
            experiment.home, experiment.reference + offset, start_reference=experiment.start, lead_in=lead_in, observers=[clock]
        )
        loss = joint_cost(rollout.theta, kin.lower, kin.upper, 10.0).sum()
        forward = time.perf_counter() - started
        started = time.perf_counter()
        loss.backward()
        backward = time.perf_counter() - started
    solved = None if network.converged is None else float(network.converged.double().mean())
    return forward, clock.steps_s(), backward, offset.grad.tolist(), solved


def backward_row(controller: str, backward: str, k: int, steps: int, trials: int) -> dict:
    """One ``backward`` row (see the module), in this process."""
    experiment = _experiment(controller, k, steps, trials, backward)
    before = _resident_mb()
    forward_s, steps_s, backward_s, gradient, solved = _rollout_and_backward(experiment)
    cell = experiment.network.cell
    return {
        "kind": "backward",
        "controller": controller,
        "backward": backward,
        "iterations_per_step": k,
        "pairs": getattr(cell, "pairs", None),
        "steps": steps,
        "trials": trials,
        "forward_s": forward_s,
        "steps_s": steps_s,
        "backward_s": backward_s,
        "backward_over_forward": backward_s / forward_s,
        "backward_over_steps": None if not steps_s else backward_s / steps_s,
        "peak_memory_mb": _peak_mb() - before,
        "solved_fraction": solved,
        "gradient": gradient,
    }


def agreement_row(controller: str, k: int, steps: int, trials: int) -> dict:
    """The offset's gradient by the implicit and the unrolled backward, the same seed, in this process."""
    import torch

    grads = {}
    for mode in ("implicit", "unrolled"):
        grads[mode] = torch.tensor(_rollout_and_backward(_experiment(controller, k, steps, trials, mode))[3])
    difference = float((grads["unrolled"] - grads["implicit"]).norm() / grads["implicit"].norm())
    return {
        "kind": "agreement",
        "controller": controller,
        "iterations_per_step": k,
        "steps": steps,
        "trials": trials,
        "relative_difference": difference,
        "implicit": grads["implicit"].tolist(),
        "unrolled": grads["unrolled"].tolist(),
    }


def finite_difference_row(robot: str) -> dict:
    """The implicit gradient at a solved pose against central differences of a min-norm re-solve."""
    import torch

    from ..grad import implicit_joints, task_residual
    from ..kinematics import build_kinematics

    urdf, home, length = {
        "iiwa": ("urdf/iiwa14.urdf", (0.0, 0.5, 0.0, -1.2, 0.0, 0.9, 0.0), 0.30),
        "ur5e": ("urdf/ur5e.urdf", (0.0, -1.2, 1.6, -1.9, -1.57, 0.0), 0.20),
    }[robot]

    def solve(kin, theta, x, p, iterations=40):
        for _ in range(iterations):
            q = theta.detach().requires_grad_(True)
            c = task_residual(kin, q, x, p)
            jac = torch.stack([torch.autograd.grad(c[:, i].sum(), q, retain_graph=True)[0] for i in range(5)], 1)
            theta = (theta - (torch.linalg.pinv(jac) @ c.detach().unsqueeze(-1)).squeeze(-1)).detach()
        return theta

    kin = build_kinematics(urdf, tool_length=length)
    theta = torch.tensor([home], dtype=torch.float64)
    flange, tip = kin.tool_points(theta)
    port, target = flange + 0.6 * (tip - flange), tip + torch.tensor([[0.01, -0.02, 0.015]], dtype=torch.float64)
    theta = solve(kin, theta, target, port, 60)
    v = torch.randn(1, kin.n_joints, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    x, p = target.clone().requires_grad_(True), port.clone().requires_grad_(True)
    tool = torch.tensor(length, dtype=torch.float64, requires_grad=True)
    (implicit_joints(kin, theta, x, p, tool).theta * v).sum().backward()
    analytic = torch.cat([x.grad[0], p.grad[0], tool.grad[None]])
    h, numeric = 1e-5, []
    for which in range(7):
        plus_minus = []
        for sign in (1.0, -1.0):
            xs, ps, k = target.clone(), port.clone(), kin
            if which < 3:
                xs[0, which] += sign * h
            elif which < 6:
                ps[0, which - 3] += sign * h
            else:
                k = build_kinematics(urdf, tool_length=length + sign * h)
            plus_minus.append(solve(k, theta, xs, ps))
        numeric.append(float(((plus_minus[0] - plus_minus[1]) * v).sum() / (2 * h)))
    numeric = torch.tensor(numeric, dtype=torch.float64)
    return {"kind": "finite_differences", "robot": robot, "relative_error": float((analytic - numeric).norm() / numeric.norm())}


def port_gradient_row(tiny: bool) -> dict:
    """``baornn-plan plan=port_gradient`` (its defaults; tiny: 8 grid ports, 8 rollouts, 20 steps)."""
    import tempfile

    from ..planning.app import plan
    from .common import compose_config

    overrides = ["plan=port_gradient", "figures=false"]
    if tiny:
        overrides += [
            "plan.gradient.grid=8",
            "plan.gradient.budget=8",
            "plan.gradient.starts=2",
            "plan.gradient.experiment=['controller=rcm_jacobian','steps=20']",
        ]
    with tempfile.TemporaryDirectory() as out:
        record = plan(compose_config("plan", overrides), out)
    found, grid = record["gradient"], record["grid"]
    return {
        "kind": "port_gradient",
        "controller": record["controller"],
        "steps": record["steps"],
        "gradient_cost": found["cost"],
        "gradient_rollouts": found["rollouts"],
        "gradient_wall_s": found["wall_s"],
        "gradient_port": found["port"],
        "grid": grid["n"],
        "grid_cost": grid["best"]["cost"],
        "grid_port": grid["best"]["port"],
        "grid_rollouts": grid["rollouts"],
        "grid_wall_s": grid["wall_s"],
        "cost_ratio": record["gradient_cost_over_grid_best"],
        "rollout_ratio": record["rollouts_over_grid"],
    }


def markdown(rows: list[dict]) -> list[str]:
    """This section's rows as Markdown lines, its heading first."""
    out = [
        HEADING + " (a joint-space loss of one rollout of the circle, its path offset requiring grad; times s, memory MB)",
        "",
        "| controller | backward | K | steps × trials | forward (settling, lead-in, steps) | the steps | backward | "
        "backward / the steps | peak memory | steps solved |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if r.get("kind") == "backward":
            if "error" in r:
                out.append(f"| {r['args'][0]} | {r['args'][1]} | failed: {r['error']} |")
                continue
            solved = "–" if r["solved_fraction"] is None else f"{100 * r['solved_fraction']:.1f} %"
            ratio = "–" if r["backward_over_steps"] is None else f"{100 * r['backward_over_steps']:.2f} %"
            out.append(
                f"| {r['controller']} | {r['backward']} | {r['iterations_per_step']} | {r['steps']} × {r['trials']} | {r['forward_s']:.2f} | "
                f"{number(r['steps_s'], '.2f')} | {r['backward_s']:.3f} | {ratio} | "
                f"{number(r['peak_memory_mb'], '.0f')} | {solved} |"
            )
    agreement = [r for r in rows if r.get("kind") == "agreement" and "error" not in r]
    checks = [r for r in rows if r.get("kind") == "finite_differences"]
    if agreement or checks:
        out += ["", "| check | value |", "|---|---|"]
        for r in agreement:
            out.append(
                f"| unrolled vs implicit gradient, {r['controller']} K={r['iterations_per_step']}, {r['steps']} × {r['trials']} | "
                f"{100 * r['relative_difference']:.2f} % apart |"
            )
        for r in checks:
            out.append(
                f"| implicit vs central differences of a converged solve, {r['robot']} (float64) | {r['relative_error']:.1e} relative |"
            )
    for r in rows:
        if r.get("kind") == "port_gradient":
            out += [
                "",
                "| port search | cost | rollouts | wall s |",
                "|---|---|---|---|",
                f"| by gradient (L-BFGS through the implicit backward, {r['controller']}, {r['steps']} steps) | {r['gradient_cost']:.5g} | "
                f"{r['gradient_rollouts']} | {r['gradient_wall_s']:.1f} |",
                f"| best of a grid of {r['grid']} | {r['grid_cost']:.5g} | {r['grid_rollouts']} | {r['grid_wall_s']:.1f} |",
            ]
    return out

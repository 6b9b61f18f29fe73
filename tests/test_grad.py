"""Gradients through the controller: the implicit backward against finite differences of a converged
solve written here (a min-norm Gauss-Newton on the task's equations), gradcheck, the per-step mask of
unsolved steps, the graph each mode keeps, truncation of the unrolled graph, and the Jacobian peers."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
import torch

from baornn_torch.baselines import ExtendedJacobianRCM
from baornn_torch.errors import ConfigError, ShapeError
from baornn_torch.grad import UnconvergedGradient, implicit_joints
from baornn_torch.kinematics import build_kinematics
from baornn_torch.pipeline import PathToJoints
from baornn_torch.presets import baornn_plus, paper
from baornn_torch.rollout import UnrolledNetwork
from baornn_torch.trajectories import Circle

from .conftest import RCM_POINT, READY, f64, make_config

UR5E_HOME = (0.0, -1.2, 1.6, -1.9, -1.57, 0.0)


def equations(kinematics, theta, reference, port):
    """The task's equations, written independently of the library: the tip on x_r, and the port on the
    tool's line (u × (P − flange) = 0, three rows of rank two)."""
    flange, tip = kinematics.tool_points(theta)
    axis = (tip - flange) / kinematics.tool_length
    return torch.cat([tip - reference, torch.linalg.cross(axis, port - flange, dim=-1)], dim=-1)


def solve(kinematics, theta, reference, port, iterations=40):
    """A min-norm Gauss-Newton from ``theta``: each step the least-norm joint change (pinv) that zeroes the
    linearised equations, so from a solved pose it moves only across the self-motion's complement."""
    for _ in range(iterations):
        q = theta.detach().requires_grad_(True)
        c = equations(kinematics, q, reference, port)
        jac = torch.stack([torch.autograd.grad(c[:, i].sum(), q, retain_graph=True)[0] for i in range(c.shape[1])], dim=1)
        theta = (theta - (torch.linalg.pinv(jac, rtol=1e-10) @ c.detach().unsqueeze(-1)).squeeze(-1)).detach()
    return theta


def solved_case(urdf, home, tool_length):
    """A solved pose off the home pose: the port 60 % along its tool, the target 2.6 cm from its tip."""
    kinematics = build_kinematics(urdf, tool_length=tool_length)
    theta = f64(*home).unsqueeze(0)
    flange, tip = kinematics.tool_points(theta)
    port = flange + 0.6 * (tip - flange)
    target = tip + f64(0.01, -0.02, 0.015)
    theta = solve(kinematics, theta, target, port, iterations=60)
    assert equations(kinematics, theta, target, port).abs().max() < 1e-12
    return kinematics, theta, target, port


@pytest.mark.parametrize(
    ("urdf", "home", "tool_length"), [("urdf/iiwa14.urdf", READY, 0.30), ("urdf/ur5e.urdf", UR5E_HOME, 0.20)], ids=["iiwa", "ur5e"]
)
@pytest.mark.slow
def test_the_implicit_gradient_equals_central_differences_of_a_converged_solve(urdf, home, tool_length):
    kinematics, theta, target, port = solved_case(urdf, home, tool_length)
    cotangent = torch.randn(1, kinematics.n_joints, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    x = target.clone().requires_grad_(True)
    p = port.clone().requires_grad_(True)
    length = torch.tensor(tool_length, dtype=torch.float64, requires_grad=True)
    solved = implicit_joints(kinematics, theta, x, p, length)
    assert bool(solved.converged.all())
    (solved.theta * cotangent).sum().backward()
    h = 1e-5

    def difference(plus, minus):
        return float(((plus - minus) * cotangent).sum() / (2 * h))

    for name, analytic, base in (("x_r", x.grad[0], target), ("P_rcm", p.grad[0], port)):
        numeric = []
        for axis in range(3):
            step = torch.zeros_like(base)
            step[0, axis] = h
            args = (lambda b: (b, port)) if name == "x_r" else (lambda b: (target, b))  # noqa: B023
            numeric.append(difference(solve(kinematics, theta, *args(base + step)), solve(kinematics, theta, *args(base - step))))
        numeric = torch.tensor(numeric, dtype=torch.float64)
        assert float((analytic - numeric).norm() / numeric.norm()) < 1e-5, (name, analytic, numeric)
    longer, shorter = (build_kinematics(urdf, tool_length=tool_length + s) for s in (h, -h))
    numeric = difference(solve(longer, theta, target, port), solve(shorter, theta, target, port))
    assert abs(float(length.grad) - numeric) < 1e-5 * abs(numeric)


@pytest.mark.slow
def test_gradcheck_of_a_solve_with_the_implicit_backward():
    kinematics, theta, target, port = solved_case("urdf/ur5e.urdf", UR5E_HOME, 0.20)

    def layer(x, p):
        return implicit_joints(kinematics, solve(kinematics, theta, x.detach(), p.detach(), 25), x, p).theta

    inputs = (target.clone().requires_grad_(True), port.clone().requires_grad_(True))
    assert torch.autograd.gradcheck(layer, inputs, eps=1e-6, atol=1e-5, rtol=1e-4)


def settled(kinematics, port, paths):
    from baornn_torch.presets import settling
    from baornn_torch.rollout.settle import SettleOptions, settle

    home = f64(*READY).expand(paths.shape[0], -1)
    return settle(settling(kinematics, port), home, paths[:, 0], SettleOptions())[0].theta


@pytest.mark.slow
def test_baornn_plus_in_the_layer_gets_the_gradient_of_each_solved_step_and_none_across_steps(iiwa):
    """At each solved step of BAORNN+ the layer's gradient is that step's finite difference (the re-solve
    from BAORNN+'s own pose), and a step's joints owe nothing to another step's reference (self-motion held)."""
    port = f64(*RCM_POINT)
    paths = Circle().reference(port, 200)[:6].unsqueeze(0)
    layer = PathToJoints(baornn_plus(iiwa, port, seed=0), iterations_per_step=30)
    x = paths.clone().requires_grad_(True)
    joints, _ = layer(x, settled(iiwa, port, paths))
    assert bool(layer.converged.all()), layer.converged
    cotangent = torch.randn(joints.shape, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    (joints * cotangent).sum().backward()
    h = 1e-6
    for t in (2, 5):
        theta, v = joints[:, t].detach(), cotangent[:, t]
        numeric = []
        for axis in range(3):
            step = torch.zeros(1, 3, dtype=torch.float64)
            step[0, axis] = h
            plus, minus = (solve(iiwa, theta, paths[:, t] + s, port, 20) for s in (step, -step))
            numeric.append(float(((plus - minus) * v).sum() / (2 * h)))
        numeric = torch.tensor(numeric, dtype=torch.float64)
        assert float((x.grad[0, t] - numeric).norm() / numeric.norm()) < 1e-5
    alone = x.detach().clone().requires_grad_(True)
    joints, _ = layer(alone, settled(iiwa, port, paths))
    joints[:, 4].sum().backward()
    assert alone.grad[0, 4].abs().sum() > 0 and alone.grad[0, [0, 1, 2, 3, 5]].abs().max() == 0


@pytest.mark.slow
def test_the_jacobian_peer_in_the_rollout_gets_the_same_implicit_gradient_from_its_own_solution(iiwa):
    """The gradient is the task's: the Jacobian peer's rollout, with a moving port given as an input,
    gets at each step the central difference of the re-solve from its own pose, in x_r and in P_rcm."""
    port = f64(*RCM_POINT)
    reference = Circle().reference(port, 200)[:4]
    network = UnrolledNetwork(ExtendedJacobianRCM(iiwa, port, rcm_weight=1.0), iterations_per_step=8)
    x = reference.clone().requires_grad_(True)
    ports = port.expand(4, 3).clone().requires_grad_(True)
    length = torch.tensor(0.30, dtype=torch.float64, requires_grad=True)
    rollout = network(f64(*READY).unsqueeze(0), x, port=ports, tool_length=length)
    assert rollout.theta.requires_grad and bool(network.converged.all())
    rollout.theta[3].sum().backward()
    theta, h = rollout.theta[3].detach(), 1e-6
    longer, shorter = (build_kinematics("urdf/iiwa14.urdf", tool_length=0.30 + s) for s in (h, -h))
    numeric = float((solve(longer, theta, reference[3:4], port, 20) - solve(shorter, theta, reference[3:4], port, 20)).sum() / (2 * h))
    assert abs(float(length.grad) - numeric) < 1e-5 * abs(numeric)
    for name, analytic in (("x_r", x.grad[3]), ("P_rcm", ports.grad[3])):
        numeric = []
        for axis in range(3):
            step = torch.zeros(1, 3, dtype=torch.float64)
            step[0, axis] = h
            args = (lambda s: (reference[3:4] + s, port)) if name == "x_r" else (lambda s: (reference[3:4], port + s))  # noqa: B023
            numeric.append(float((solve(iiwa, theta, *args(step), 20) - solve(iiwa, theta, *args(-step), 20)).sum() / (2 * h)))
        numeric = torch.tensor(numeric, dtype=torch.float64)
        assert float((analytic - numeric).norm() / numeric.norm()) < 1e-5, name
    assert x.grad[:3].abs().max() == 0 and ports.grad[:3].abs().max() == 0


@pytest.mark.slow
def test_unsolved_steps_are_flagged_warned_zeroed_or_refused(iiwa):
    port = f64(*RCM_POINT)
    paths = Circle().reference(port, 40)[:5].unsqueeze(0)  # big steps: one iteration of the paper's cell cannot follow
    start = settled(iiwa, port, paths)
    layer = PathToJoints(paper(iiwa, port, seed=0), iterations_per_step=1)
    x = paths.clone().requires_grad_(True)
    with pytest.warns(UserWarning, match=r"implicit gradient: \d+ of 5 steps are not solved"):
        joints, _ = layer(x, start)
    unsolved = ~layer.converged[0]
    assert bool(unsolved.any())
    zeroing = PathToJoints(paper(iiwa, port, seed=0), iterations_per_step=1, on_unconverged="zero")
    with pytest.warns(UserWarning, match="their gradient is set to zero"):
        joints, _ = zeroing(x, start)
    joints.sum().backward()
    assert x.grad[0, unsolved].abs().max() == 0
    refusing = PathToJoints(paper(iiwa, port, seed=0), iterations_per_step=1, on_unconverged="raise")
    with pytest.raises(UnconvergedGradient, match="steps are not solved"):
        refusing(x, start)
    with warnings.catch_warnings():  # no input asks for a gradient: nothing to warn about
        warnings.simplefilter("error")
        layer(paths, start)


def _graph_size(tensor) -> int:
    seen, todo = set(), [tensor.grad_fn]
    while todo:
        node = todo.pop()
        if node is None or node in seen:
            continue
        seen.add(node)
        todo.extend(child for child, _ in node.next_functions)
    return len(seen)


@pytest.mark.slow
def test_each_mode_keeps_the_graph_it_says(iiwa):
    """implicit: a graph that does not grow with K; unrolled: one that does; none: no graph at all."""
    port = f64(*RCM_POINT)
    paths = Circle().reference(port, 200)[:3].unsqueeze(0)
    start = settled(iiwa, port, paths)
    sizes = {}
    for mode in ("implicit", "unrolled"):
        for k in (2, 4):
            x = paths.clone().requires_grad_(True)
            joints, _ = PathToJoints(baornn_plus(iiwa, port, seed=0), k, backward=mode, on_unconverged="zero")(x, start)
            sizes[mode, k] = _graph_size(joints)
    assert sizes["implicit", 2] == sizes["implicit", 4] < 10
    assert sizes["unrolled", 4] > sizes["unrolled", 2] > 100
    joints, state = PathToJoints(baornn_plus(iiwa, port, seed=0), 2, backward="none")(paths.clone().requires_grad_(True), start)
    assert not joints.requires_grad and not state.theta.requires_grad


@pytest.mark.slow
def test_truncation_cuts_the_unrolled_graph_every_n_steps(iiwa):
    port = f64(*RCM_POINT)
    paths = Circle().reference(port, 200)[:4].unsqueeze(0)
    start = settled(iiwa, port, paths)
    grads = {}
    for truncate in (None, 2):
        x = paths.clone().requires_grad_(True)
        joints, _ = PathToJoints(baornn_plus(iiwa, port, seed=0), 3, backward="unrolled", truncate=truncate)(x, start)
        joints[:, 3].sum().backward()
        grads[truncate] = x.grad[0].abs().sum(-1)
    assert bool((grads[None] > 0).all())  # through the state, every earlier point reaches step 3
    assert grads[2][:2].max() == 0 and bool((grads[2][2:] > 0).all())  # the window of steps 2–3 only


@pytest.mark.slow
def test_the_unrolled_and_implicit_gradients_of_a_solved_path_are_close(iiwa):
    """BAORNN+ solves each point: its unrolled gradient of a path offset matches the implicit one to a few
    per cent (the self-motion it carries across steps is the difference); measured, not exact."""
    port = f64(*RCM_POINT)
    paths = Circle().reference(port, 200)[:5].unsqueeze(0)
    start = settled(iiwa, port, paths)
    grads = {}
    for mode in ("implicit", "unrolled"):
        offset = torch.zeros(3, dtype=torch.float64, requires_grad=True)
        layer = PathToJoints(baornn_plus(iiwa, port, seed=0), 30, backward=mode)
        joints, _ = layer(paths + offset, start)
        assert mode == "unrolled" or bool(layer.converged.all())
        joints.sum().backward()
        grads[mode] = offset.grad
    assert float((grads["unrolled"] - grads["implicit"]).norm() / grads["implicit"].norm()) < 0.1


def test_bad_gradient_settings_are_one_line_errors(iiwa):
    port = f64(*RCM_POINT)
    with pytest.raises(ConfigError, match=r"backward must be one of \['implicit', 'unrolled', 'none'\], got 'exact'"):
        PathToJoints(paper(iiwa, port), backward="exact")
    with pytest.raises(ConfigError, match="truncate=3 applies to backward='unrolled' only"):
        UnrolledNetwork(paper(iiwa, port), truncate=3)
    with pytest.raises(ConfigError, match="truncate must be None or a whole number of control steps >= 1, got 0"):
        PathToJoints(paper(iiwa, port), backward="unrolled", truncate=0)
    with pytest.raises(ConfigError, match="on_unconverged must be one of"):
        implicit_joints(iiwa, f64(*READY)[None], f64(0.5, 0, 0.2)[None], port, on_unconverged="ignore")
    with pytest.raises(ConfigError, match="tool_length must be a 0-d tensor equal to the kinematics' tool length 0.3 m"):
        implicit_joints(iiwa, f64(*READY)[None], f64(0.5, 0, 0.2)[None], port, tool_length=f64(0.25)[0])
    with pytest.raises(ShapeError, match=r"rcm_point must have shape \(3,\), \(1, 3\) or \(1, 2, 3\), got \(2, 3\)"):
        PathToJoints(paper(iiwa, port))(torch.zeros(1, 2, 3, dtype=torch.float64), f64(*READY)[None], rcm_point=torch.zeros(2, 3))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_the_implicit_gradient_on_cuda_equals_the_cpu_one():
    kinematics, theta, target, port = solved_case("urdf/iiwa14.urdf", READY, 0.30)
    grads = []
    for device in ("cpu", "cuda"):
        kin = kinematics.to(device)
        x = target.to(device).requires_grad_(True)
        implicit_joints(kin, theta.to(device), x, port.to(device)).theta.sum().backward()
        grads.append(x.grad.cpu())
    torch.testing.assert_close(grads[0], grads[1], rtol=1e-9, atol=1e-12)


def test_the_joint_cost_is_the_barrier_and_the_motion_worked_by_hand():
    from baornn_torch.planning.port_gradient import joint_cost

    lower, upper = f64(-1.0, 0.0), f64(1.0, 2.0)  # half-ranges r = 1
    mid, quarter = f64(0.0, 1.0), f64(0.5, 1.0)  # a quarter in: r²/((r/2)(3r/2)) − 1 = 1/3
    theta = torch.stack([mid, quarter])[:, None, :]  # (T=2, B=1, m=2)
    expected = (0.0 + 1.0 / 3.0) / 2 + 10.0 * 0.5**2  # the barrier's mean over the path, plus the motion
    assert float(joint_cost(theta, lower, upper, 10.0)[0]) == pytest.approx(expected, rel=1e-12)
    assert joint_cost(torch.stack([mid, f64(1.0, 1.0)])[:, None, :], lower, upper, 1.0)[0] == float("inf")  # a limit reached


@pytest.mark.slow
def test_the_port_search_by_gradient_descends_and_reports_the_cost_of_real_rollouts(tmp_path):
    from baornn_torch.planning.app import plan
    from baornn_torch.planning.port_gradient import port_problem

    overrides = [
        "plan=port_gradient",
        "figures=false",
        "plan.gradient.grid=6",
        "plan.gradient.budget=10",
        "plan.gradient.starts=2",
        "plan.gradient.experiment=['controller=rcm_jacobian','controller.iterations_per_step=3','steps=15']",
    ]
    cfg = make_config(overrides, "plan")
    with pytest.raises(ConfigError, match=r"plan.gradient.starts must be an integer >= 1, got 0"):
        plan(make_config([*overrides, "plan.gradient.starts=0"], "plan"), tmp_path / "bad")
    record = plan(cfg, tmp_path)
    assert json.loads((tmp_path / "ports_gradient.json").read_text())["gradient"]["cost"] == record["gradient"]["cost"]
    found, grid = record["gradient"], record["grid"]
    assert found["rollouts"] <= 10 and grid["rollouts"] == 6 and record["rollouts_over_grid"] == found["rollouts"] / 6
    best = [cost for _, cost in found["history"]]
    assert best == sorted(best, reverse=True) and best[-1] < best[0]  # the starts' cost, then lower
    assert float(torch.tensor(found["coords"]).norm()) <= cfg.plan.surface.radius
    again = port_problem(cfg).evaluate(torch.tensor([found["port"]], dtype=torch.float64)).cost
    assert float(again[0]) == pytest.approx(found["cost"], rel=1e-9)  # the reported cost is that port's rollout


@pytest.mark.slow
def test_a_module_upstream_of_baornn_plus_trains_on_its_gradients(tmp_path):
    """The docs' training example at a tiny size: the upstream module's last layer starts at zero and is moved
    by the controller's gradients; the losses are finite and on TensorBoard."""
    import sys

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from baornn_torch.kinematics import PROJECT_ROOT

    sys.path.insert(0, str(PROJECT_ROOT / "scripts"))
    import train_path_offset

    result = train_path_offset.train(epochs=2, batch=2, held_out=2, points=6, iterations=5, logdir=tmp_path / "tb")
    assert result["last_layer_norm"] > 0 and all(map(np.isfinite, [*result["train_loss"], result["held_out_after"]]))
    events = EventAccumulator(str(tmp_path / "tb"))
    events.Reload()
    assert [s.step for s in events.Scalars("train/loss")] == [0, 1] and len(events.Scalars("held_out/loss")) == 2
    train_path_offset.loss_figure(result, tmp_path / "loss.png")
    assert (tmp_path / "loss.png").stat().st_size > 1000

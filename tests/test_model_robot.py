"""BAORNN+'s model robot (issue 21): once per control step, the minimiser of the tool's local linear model is
offered to the if-gate. Checked against geometry worked out beforehand: from a pose on the path, a reference
moved by 1 mm is reached in one control step to the linear model's second-order remainder; Theorem 1 (g
never rises) where the model is poor; the step's joint box; a per-trial Λ equal to a model built with it."""

import pytest
import torch

from baornn_torch.objective import rcm_geometry
from baornn_torch.plus.model_robot import ModelRobot, ModelRobotStep
from baornn_torch.plus.per_step import PredictiveRobot
from baornn_torch.presets import baornn_plus, compose

from .conftest import READY, f64


def on_the_path(iiwa):
    """READY with P_rcm on its tool line a third of the way from the flange (d⊥ = 0) and the tip as the reference."""
    theta = f64(*READY)[None]
    pose = iiwa(theta)
    port = pose.flange[0] + (pose.tip[0] - pose.flange[0]) / 3
    return theta, port, pose.tip[0]


def model_cell(iiwa, port, rcm_weight=2.5, **switches):
    return compose(iiwa, port, rcm_weight, model_robot=True, **switches)


def tracking(state, x_ref):
    return float(torch.linalg.vector_norm(state.tip - x_ref, dim=-1).max())


def test_a_reference_moved_by_a_millimetre_is_reached_in_one_control_step(iiwa_fused):
    theta, port, tip = on_the_path(iiwa_fused)
    cell = model_cell(iiwa_fused, port)
    moved = tip + f64(0.0006, -0.0005, 0.0006)  # 1 mm off, across and along the tool
    state = cell.initial_state(theta, moved)
    assert tracking(state, moved) == pytest.approx(1e-3, rel=0.02)
    after, _ = cell.begin_control_step(state, moved)  # the per-step layer alone: no antenna iteration
    # one Gauss–Newton step: the miss falls to the linear model's remainder, ~ |f''|·|Δθ|²/2 with |Δθ| ≈ 1.5 mrad
    # and the tip's ~1 m/rad² of curvature (7 µm here), and a second step squares it (quadratic convergence)
    assert tracking(after, moved) < 1e-5
    again, _ = cell.begin_control_step(after, moved)
    assert tracking(again, moved) < 1e-9
    # and the line through the port likewise: d⊥ 1 µm after one step, below a nanometre after two
    assert float(rcm_geometry(after.flange, after.tip, port).d_perp_sq.max()) < 1e-10
    assert float(rcm_geometry(again.flange, again.tip, port).d_perp_sq.max()) < 1e-18
    # without the part the per-step layer leaves the pose where it was (no motion to extrapolate yet)
    plain, _ = compose(iiwa_fused, port, 2.5, predictive=True).begin_control_step(state, moved)
    assert torch.equal(plain.theta, state.theta)


def test_the_if_gate_refuses_a_model_step_that_would_raise_g(iiwa_fused):
    theta, port, tip = on_the_path(iiwa_fused)
    cell = model_cell(iiwa_fused, port)
    far = tip + f64(0.25, -0.3, 0.2)  # far outside where the linear model holds
    state = cell.initial_state(theta, far)
    after, _ = cell.begin_control_step(state, far)
    assert float(after.g) <= float(state.g)  # Theorem 1
    # from many poses and targets, g after the step never exceeds g before
    generator = torch.Generator().manual_seed(3)
    thetas = f64(*READY) + 0.3 * (torch.rand(64, 7, generator=generator, dtype=torch.float64) - 0.5)
    targets = tip + 0.05 * (torch.rand(64, 3, generator=generator, dtype=torch.float64) - 0.5)
    states = cell.initial_state(thetas, targets)
    stepped, _ = cell.begin_control_step(states, targets)
    assert bool((stepped.g <= states.g).all()) and bool((stepped.g < states.g).any())
    assert bool(iiwa_fused.within_limits(stepped.theta).all())


def test_the_step_stays_in_its_joint_box_and_a_locked_joint_stays_put(iiwa_fused):
    theta, port, tip = on_the_path(iiwa_fused)
    cell = model_cell(iiwa_fused, port)
    moved = tip + f64(0.002, 0.0, 0.0)
    state = cell.initial_state(theta, moved)
    reach = torch.full((7,), 1e-4, dtype=torch.float64)
    lower, upper = theta[0] - reach, theta[0] + reach
    lower[2] = upper[2] = theta[0, 2]  # joint 3 locked
    after, _ = cell.begin_control_step(state, moved, bounds=(lower[None], upper[None]))
    assert bool((after.theta >= lower).all()) and bool((after.theta <= upper).all())
    assert float(after.theta[0, 2]) == float(theta[0, 2])
    assert tracking(after, moved) < tracking(state, moved)


def test_a_weight_per_trial_is_the_model_built_with_that_weight(iiwa_fused):
    theta, port, tip = on_the_path(iiwa_fused)
    moved = tip + f64(0.001, 0.001, 0.0)
    pose = iiwa_fused(theta)
    damping = torch.full((1,), 1e-6, dtype=torch.float64)
    for weight in (0.0, 2.5, 40.0):
        fixed = ModelRobot(iiwa_fused, weight).propose(theta, pose.flange, pose.tip, moved[None], port[None], damping)
        passed = ModelRobot(iiwa_fused, None).propose(
            theta, pose.flange, pose.tip, moved[None], port[None], damping, torch.tensor([weight])
        )
        torch.testing.assert_close(passed, fixed, rtol=0, atol=1e-15)


@pytest.mark.slow
def test_the_compiled_step_can_be_stored_and_equals_the_eager_one(iiwa_fused):
    """Compiled, the model robot's step is a graph Inductor can store (the solve's error check, a side
    effect in the graph, made Inductor store no BAORNN+ tick, and every start of the node compile it
    anew), and it gives the eager step's candidate."""
    from baornn_torch.compiled import measured_build

    torch._dynamo.reset()
    theta, port, tip = on_the_path(iiwa_fused)
    moved = tip + f64(0.001, 0.001, 0.0)
    pose = iiwa_fused(theta)
    damping = torch.full((1,), 1e-6, dtype=torch.float64)
    robot = ModelRobot(iiwa_fused, 2.5)
    args = (theta, pose.flange, pose.tip, moved[None], port[None], damping)
    compiled, out = torch.compile(robot.propose, fullgraph=True), []
    build = measured_build(lambda: out.append(compiled(*args)))
    assert build.unstored == 0 and build.built + build.loaded == 1, build
    torch.testing.assert_close(out[0], robot.propose(*args), rtol=0, atol=1e-12)


def test_the_switch_puts_the_part_last_and_the_plus_preset_turns_it_on(iiwa_fused):
    _, port, _ = on_the_path(iiwa_fused)
    parts = [type(part) for part in baornn_plus(iiwa_fused, port, 2.5).per_step.parts]
    assert parts[-2:] == [PredictiveRobot, ModelRobotStep]
    assert ModelRobotStep not in [type(part) for part in baornn_plus(iiwa_fused, port, 2.5, model_robot=False).per_step.parts]
    alone = compose(iiwa_fused, port, 2.5, model_robot=True).per_step.parts  # without the other parts
    assert [type(part) for part in alone] == [ModelRobotStep]


def test_the_zone_residuals_squares_sum_to_the_keep_out_penalty(iiwa_fused):
    from baornn_torch.keepout import Capsule, KeepOut, Sphere
    from baornn_torch.plus.model_robot import zone_residual

    theta, port, tip = on_the_path(iiwa_fused)
    points = iiwa_fused.link_points(theta + f64(0.0, 0.02, 0.0, -0.02, 0.0, 0.01, 0.0))
    elbow = points[0, 3]
    # a sphere 5 mm into the elbow's capsule (margin 2 mm: 7 mm of penetration for the nearest segments)
    # and a capsule far from everything
    zones = [Sphere(tuple((elbow + f64(0.0, 0.0, 0.06)).tolist()), 0.02, margin=0.002), Capsule((2.0, 2.0, 0.0), (2.0, 2.0, 1.0), 0.01)]
    keep_out = KeepOut(zones, weight=1e4, radii=[0.07] * 7 + [0.004])
    penalty, _ = keep_out(points)
    r = zone_residual(keep_out, points)
    assert r.shape == (1, 2 * 8)
    assert float(penalty) > 0.01  # the sphere is inside the elbow's margin
    torch.testing.assert_close((r**2).sum(-1), penalty, rtol=1e-12, atol=0)
    assert bool((r[:, 8:] == 0).all())  # the far capsule adds nothing

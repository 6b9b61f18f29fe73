"""BAORNN+'s parts, each on its own (as mink tests each limit): step-size rules, step selection, the
per-step layer, and the presets that compose them."""

import pytest
import torch

from baornn_torch.errors import ConfigError
from baornn_torch.layers import Packing
from baornn_torch.plus.model_robot import ModelRobotStep
from baornn_torch.plus.per_step import CurvatureProbe, PerStepLayer, PredictiveRobot, SelfMotionFilter, ShapedAntennae
from baornn_torch.plus.selection import BestStep, LimitAwareStep
from baornn_torch.plus.step_size import AdaptiveStepSize, PaperStepSize
from baornn_torch.plus.zone_motion import ZoneSelfMotion
from baornn_torch.presets import PAPER_SWITCHES, PLUS_SWITCHES, baornn_plus, compose, paper

from .conftest import RCM_POINT, READY, f64

RCM = f64(*RCM_POINT)
X_REF = f64(0.58, 0.02, 0.24)


def test_paper_step_size_is_sqrt_g_and_never_rescales():
    rule = PaperStepSize(antenna_gain=2.0)
    g, scale = f64(0.04, 0.25), f64(1.0, 0.5)
    torch.testing.assert_close(rule.antenna_length(g, scale), f64(2 * 1.0 * 0.2, 2 * 0.5 * 0.5))  # c_λ s √g
    accepted = torch.tensor([True, False])
    assert torch.equal(rule.next_scale(scale, accepted), scale)
    assert rule.steps_to_antenna and not PaperStepSize(step_gain=0.5).steps_to_antenna
    with pytest.raises(ConfigError, match="antenna_gain must be finite and > 0, got 0"):
        PaperStepSize(antenna_gain=0)


def test_adaptive_step_size_grows_on_success_shrinks_on_failure_within_its_bounds():
    rule = AdaptiveStepSize(expand=1.5, shrink=0.5, minimum=0.01, maximum=4.0)
    scale = f64(1.0, 1.0)
    accepted = torch.tensor([True, False])
    scale = rule.next_scale(scale, accepted)
    torch.testing.assert_close(scale, f64(1.5, 0.5))
    for _ in range(20):
        scale = rule.next_scale(scale, accepted)
    torch.testing.assert_close(scale, f64(4.0, 0.01))  # both clamps reached: 1.5^21 > 4, 0.5^21 < 0.01
    for bad in (dict(expand=0.9), dict(shrink=0.0), dict(minimum=2.0), dict(maximum=0.5)):
        with pytest.raises(ConfigError, match="adaptive step needs"):
            AdaptiveStepSize(**bad)


def candidate_set(iiwa):
    """Three steps for two trials: the best (g 0.5) has joint 2 deep in its outer band; the next (0.6)
    and the worst (0.9) sit near every joint's centre; g_k = 1."""
    packing = Packing(7)
    steps = torch.zeros(3, 2, packing.width, dtype=torch.float64)
    steps[..., :7] = 0.1
    steps[0, :, 1] = 0.95 * iiwa.upper[1]
    steps[..., packing.g] = f64(0.5, 0.6, 0.9)[:, None]
    return packing, steps, f64(1.0, 1.0)


def test_best_step_takes_the_lowest_g(iiwa):
    packing, steps, g_k = candidate_set(iiwa)
    steps[..., packing.g] = f64(0.7, 0.6, 0.9)[:, None]
    assert BestStep().select(steps, packing, g_k).tolist() == [[1, 1]]


def test_limit_aware_step_takes_the_nearly_best_step_clear_of_the_bands(iiwa):
    packing, steps, g_k = candidate_set(iiwa)
    # within τ of the best improvement (g ≤ 0.5 + 0.3·0.5 = 0.65): step 1, clear of the bands
    assert LimitAwareStep(iiwa, tolerance=0.3, band=0.85).select(steps, packing, g_k).tolist() == [[1, 1]]
    # τ = 0.1: only g ≤ 0.55 is near enough, so the best is kept
    assert LimitAwareStep(iiwa, tolerance=0.1, band=0.85).select(steps, packing, g_k).tolist() == [[0, 0]]
    steps[0, :, 1] = 0.1  # nobody in a band: the best step, as without the part
    assert LimitAwareStep(iiwa, tolerance=0.3, band=0.85).select(steps, packing, g_k).tolist() == [[0, 0]]
    steps[..., packing.g] = 1.0  # no candidate improves g: the best index, which the if-gate then rejects
    assert LimitAwareStep(iiwa, tolerance=0.3).select(steps, packing, g_k).tolist() == [[0, 0]]
    for bad in (dict(tolerance=0.0), dict(tolerance=1.0), dict(band=1.0)):
        with pytest.raises(ConfigError, match="limit_"):
            LimitAwareStep(iiwa, **bad)


def test_per_step_layer_probes_g_once_per_control_step(iiwa, monkeypatch):
    cell = compose(iiwa, RCM, rcm_weight=2.5, shaped_antennae=True, predictive=True, self_motion_filter=True)
    calls = []
    real = CurvatureProbe.curvatures
    monkeypatch.setattr(CurvatureProbe, "curvatures", lambda self, c, s, with_task=False: calls.append(1) or real(self, c, s, with_task))
    state = cell.initial_state(f64(*READY).repeat(2, 1), X_REF)
    state, accepted = cell.begin_control_step(state, X_REF)  # first step: no motion yet, antennae shaped
    assert len(calls) == 1 and accepted is None and state.antennae is not None
    state, _ = cell(state, X_REF)
    state, accepted = cell.begin_control_step(state, X_REF)  # antennae, filter and prediction share one probe
    assert len(calls) == 2 and accepted is not None


def test_predictive_robot_remembers_each_steps_start_and_offers_its_motion(iiwa):
    layer = PerStepLayer([PredictiveRobot()], 7)
    cell = compose(iiwa, RCM, rcm_weight=2.5)
    cell.per_step = layer
    start = cell.initial_state(f64(*READY)[None], X_REF)
    first, accepted = cell.begin_control_step(start, X_REF)
    assert accepted is None and torch.equal(first.theta, start.theta) and torch.equal(first.last_theta, start.theta)
    moved = cell.initial_state(start.theta + 1e-3, X_REF)._replace(last_theta=first.last_theta)
    target = iiwa(start.theta + 2e-3).tip  # a reference one more such motion ahead
    predicted, accepted = cell.begin_control_step(moved, target)
    expected, taken = cell.gate(moved, target, iiwa.clamp(moved.theta + 1e-3))  # θ_k + (θ_k − last θ), gated
    assert bool(accepted) and bool(taken)
    assert torch.equal(predicted.theta, expected.theta) and torch.equal(predicted.last_theta, moved.theta)
    torch.testing.assert_close(predicted.theta, start.theta + 2e-3, atol=1e-12, rtol=0)


def test_self_motion_filter_without_motion_leaves_the_step_alone(iiwa):
    cell = compose(iiwa, RCM, rcm_weight=2.5)
    cell.per_step = PerStepLayer([SelfMotionFilter()], 7)
    state = cell.initial_state(f64(*READY)[None], X_REF)
    same, accepted = cell.begin_control_step(state, X_REF)
    assert same is state and accepted is None


def test_presets_compose_the_parts_their_switches_name(iiwa):
    cell = paper(iiwa, RCM, 2.5)
    assert cell.pairs == 1 and cell.per_step is None and type(cell.step_size) is PaperStepSize and type(cell.selector) is BestStep
    plus = baornn_plus(iiwa, RCM)
    assert plus.pairs == 64 and float(plus.rcm_weight) == 2.5 and isinstance(plus.step_size, AdaptiveStepSize)
    assert isinstance(plus.selector, LimitAwareStep) and (plus.selector.tolerance, plus.selector.band) == (0.3, 0.85)
    assert [type(p) for p in plus.per_step.parts] == [ShapedAntennae, SelfMotionFilter, ZoneSelfMotion, PredictiveRobot, ModelRobotStep]
    ablated = baornn_plus(iiwa, RCM, shaped_antennae=False, model_robot=False, limit_avoidance=0.0, pairs=16)
    assert [type(p) for p in ablated.per_step.parts] == [SelfMotionFilter, ZoneSelfMotion, PredictiveRobot]
    assert type(ablated.selector) is BestStep and ablated.pairs == 16
    everything_off = baornn_plus(iiwa, RCM, **PAPER_SWITCHES)
    assert everything_off.per_step is None and type(everything_off.step_size) is PaperStepSize
    assert set(PLUS_SWITCHES) == set(PAPER_SWITCHES)
    with pytest.raises(ConfigError, match="self_motion_filter=True needs predictive=True"):
        baornn_plus(iiwa, RCM, predictive=False)

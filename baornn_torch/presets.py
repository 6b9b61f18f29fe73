"""The controllers this project reports, each spelled out once: a preset is a composition of parts, an
ablation a keyword (as optax's ``adam`` is a chain of transforms).

* :func:`paper`: the paper's cell (eq. 17–24): one antenna pair, λ = √g, δ = λ.
* :func:`baornn_plus`: BAORNN+, every part on; ``baornn_plus(kin, rcm, shaped_antennae=False)`` is an
  ablation.
* :func:`settling`: the insertion cell that finds a valid start before a run.

:func:`compose` is the one mapping from switches to parts, all off by default (the paper); the app's
``controller=`` configs, the benchmark and the tests build through it.
"""

from __future__ import annotations

import math

from .cell import BAORNNCell
from .errors import ConfigError, require
from .plus.model_robot import ModelRobotStep
from .plus.per_step import PerStepLayer, PredictiveRobot, SelfMotionFilter, ShapedAntennae
from .plus.selection import BestStep, LimitAwareStep
from .plus.step_size import AdaptiveStepSize, PaperStepSize
from .plus.zone_motion import ZoneSelfMotion

#: BAORNN+'s switches as the preset sets them; each is an ablation keyword of :func:`baornn_plus`
PLUS_SWITCHES = dict(
    pairs=64,
    adaptive_step=True,
    shaped_antennae=True,
    predictive=True,
    self_motion_filter=True,
    zone_self_motion=True,
    model_robot=True,
    limit_avoidance=0.3,
    limit_band=0.85,
)
#: the budget BAORNN+'s figures use: K iterations per control step and a lead-in on the path before its start
#: (the unrolled network's settings, not the cell's)
PLUS_BUDGET = dict(iterations_per_step=10, lead_in_steps=50, lead_in_profile="ramp")
#: the switches' values in the paper's cell
PAPER_SWITCHES = dict(
    pairs=1,
    adaptive_step=False,
    shaped_antennae=False,
    predictive=False,
    self_motion_filter=False,
    zone_self_motion=False,
    model_robot=False,
    limit_avoidance=0.0,
    limit_band=0.85,
)


def compose(
    kinematics,
    rcm_point,
    rcm_weight=0.0,
    *,
    pairs: int = 1,
    adaptive_step: bool = False,
    shaped_antennae: bool = False,
    predictive: bool = False,
    self_motion_filter: bool = False,
    zone_self_motion: bool = False,
    model_robot: bool = False,
    limit_avoidance: float = 0.0,
    limit_band: float = 0.85,
    antenna_gain: float = 1.0,
    step_gain: float = 1.0,
    step_expand: float = 1.5,
    step_shrink: float = 0.85,
    scale_min: float = 1e-6,
    scale_max: float = 4.0,
    insertion_weight: float = 10.0,
    kappa_mode: str = "strict",
    keep_out=None,
    seed: int = 0,
    rng: str = "generator",
) -> BAORNNCell:
    """A BAORNN cell with the parts the switches name; with every switch off, the paper's cell with P pairs.

    Args:
        pairs: antenna pairs per iteration, one FK batch.
        adaptive_step: :class:`~baornn_torch.plus.step_size.AdaptiveStepSize` (``step_expand``,
            ``step_shrink``, ``scale_min``, ``scale_max``) instead of the paper's λ = c_λ√g.
        shaped_antennae: :class:`~baornn_torch.plus.per_step.ShapedAntennae`.
        predictive: :class:`~baornn_torch.plus.per_step.PredictiveRobot`.
        self_motion_filter: :class:`~baornn_torch.plus.per_step.SelfMotionFilter`, before the predictive robot
            (it filters what that robot extrapolates, so it needs ``predictive``).
        zone_self_motion: :class:`~baornn_torch.plus.zone_motion.ZoneSelfMotion`, after the filter and before
            the predictive robot (it steers what that robot extrapolates, so it needs ``predictive``); it acts
            only where ``keep_out`` zones are set.
        model_robot: :class:`~baornn_torch.plus.model_robot.ModelRobotStep`, last in the per-step layer
            (after the predictive robot, where there is one).
        limit_avoidance: τ > 0 selects among the pairs with
            :class:`~baornn_torch.plus.selection.LimitAwareStep` (``limit_band``); 0 takes the best step.
        antenna_gain, step_gain: c_λ and c_δ of the step-size rule (paper: 1, 1).
        insertion_weight, kappa_mode, keep_out, seed, rng: as :class:`~baornn_torch.cell.BAORNNCell`.
    """
    require(
        not self_motion_filter or predictive,
        ConfigError,
        "self_motion_filter=True needs predictive=True (it filters the predictive robot's extrapolated motion)",
    )
    require(
        not zone_self_motion or predictive,
        ConfigError,
        "zone_self_motion=True needs predictive=True (it steers the predictive robot's extrapolated motion)",
    )
    if adaptive_step:
        step_size = AdaptiveStepSize(antenna_gain, step_gain, step_expand, step_shrink, scale_min, scale_max)
    else:
        step_size = PaperStepSize(antenna_gain, step_gain)
    require(
        math.isfinite(limit_avoidance) and 0.0 <= limit_avoidance < 1.0,
        ConfigError,
        f"limit_avoidance (τ) must be in [0, 1), got {limit_avoidance!r}",
    )
    require(math.isfinite(limit_band) and 0.0 < limit_band < 1.0, ConfigError, f"limit_band must be in (0, 1), got {limit_band!r}")
    selector = LimitAwareStep(kinematics, limit_avoidance, limit_band) if limit_avoidance > 0 else BestStep()
    parts = [
        part
        for on, part in (
            (shaped_antennae, ShapedAntennae),
            (self_motion_filter, SelfMotionFilter),
            (zone_self_motion, ZoneSelfMotion),
            (predictive, PredictiveRobot),
            (model_robot, lambda: ModelRobotStep(kinematics)),
        )
        if on
    ]
    per_step = PerStepLayer([part() for part in parts], kinematics.n_joints) if parts else None
    return BAORNNCell(
        kinematics,
        rcm_point,
        rcm_weight,
        pairs=pairs,
        step_size=step_size,
        selector=selector,
        per_step=per_step,
        keep_out=keep_out,
        insertion_weight=insertion_weight,
        kappa_mode=kappa_mode,
        seed=seed,
        rng=rng,
    )


def paper(
    kinematics,
    rcm_point,
    rcm_weight=0.0,
    *,
    pairs: int = 1,
    antenna_gain: float = 1.0,
    step_gain: float = 1.0,
    keep_out=None,
    seed: int = 0,
    rng: str = "generator",
) -> BAORNNCell:
    """The paper's cell, Algorithm 1: λ_k = c_λ√g_k, δ_k = c_δλ_k (c = 1), the best of P pairs (P = 1)."""
    return compose(
        kinematics,
        rcm_point,
        rcm_weight,
        pairs=pairs,
        antenna_gain=antenna_gain,
        step_gain=step_gain,
        keep_out=keep_out,
        seed=seed,
        rng=rng,
    )


def baornn_plus(kinematics, rcm_point, rcm_weight=2.5, **ablations) -> BAORNNCell:
    """BAORNN+: :data:`PLUS_SWITCHES` on, any of them overridden by keyword (``pairs=16``,
    ``shaped_antennae=False`` ...), with every other keyword of :func:`compose`. Run it with
    :data:`PLUS_BUDGET` (K = 10 and a 50-step ramp lead-in) to get the benchmark's figures."""
    return compose(kinematics, rcm_point, rcm_weight, **{**PLUS_SWITCHES, **ablations})


def settling(kinematics, rcm_point, rcm_weight: float = 2.5, pairs: int = 8, keep_out=None, seed: int = 1) -> BAORNNCell:
    """The insertion cell: BAORNN with 8 antenna pairs, an adaptive step and κ as a penalty.

    Settling is not the experiment: it only has to find a valid start (tip at x_r(0), tool through the
    incision) quickly and reliably, from any home pose, whatever Λ the experiment then uses.
    """
    return compose(kinematics, rcm_point, rcm_weight, pairs=pairs, adaptive_step=True, kappa_mode="penalty", keep_out=keep_out, seed=seed)

"""BAORNN+ as small parts, one idea each, plugged into :class:`~baornn_torch.cell.BAORNNCell` where the
algorithm uses it: step-size rules, step selection among the pairs, and the per-step layer (the
zone-aware self-motion among its parts). :mod:`baornn_torch.presets` composes them."""

from .per_step import (
    ANTENNA_CONDITION_CAP,
    CurvatureProbe,
    PerStepLayer,
    PerStepPart,
    PredictiveRobot,
    SelfMotionFilter,
    ShapedAntennae,
)
from .selection import BestStep, LimitAwareStep
from .step_size import AdaptiveStepSize, PaperStepSize
from .zone_motion import ZoneSelfMotion

__all__ = [
    "ANTENNA_CONDITION_CAP",
    "AdaptiveStepSize",
    "BestStep",
    "CurvatureProbe",
    "LimitAwareStep",
    "PaperStepSize",
    "PerStepLayer",
    "PerStepPart",
    "PredictiveRobot",
    "SelfMotionFilter",
    "ShapedAntennae",
    "ZoneSelfMotion",
]

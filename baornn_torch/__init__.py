"""baornn_torch: the BAORNN controller of Khan, Li & Cao (2021) for RCM-constrained tracking, in PyTorch."""

import os

# MuJoCo picks its OpenGL backend when first imported, and pytorch-kinematics imports it: headless
# offscreen rendering (EGL) for the physics plant's pictures, unless the environment chose a backend.
os.environ.setdefault("MUJOCO_GL", "egl")

from . import presets
from .cell import BAORNNCell
from .controller import Controller
from .errors import BAORNNError, ConfigError, ModelError, NonFiniteError, RunInterrupted, SettleError, ShapeError
from .kinematics import ArmPose, Kinematics, build_kinematics, load_serial_chain
from .objective import Evaluation, RCMGeometry, combined_objective, evaluate, kappa_violation, rcm_geometry, tracking_sq
from .rollout import Observer, Rollout, SettleOptions, SettleReport, StepRecord, UnrolledNetwork, settle
from .state import CellState, StepInfo
from .trajectories import Circle, Hold, Line, Trajectory, make_trajectory

__version__ = "0.1.0"

__all__ = [
    "ArmPose",
    "BAORNNCell",
    "BAORNNError",
    "CellState",
    "Circle",
    "ConfigError",
    "Controller",
    "Evaluation",
    "Hold",
    "Kinematics",
    "Line",
    "ModelError",
    "NonFiniteError",
    "Observer",
    "RCMGeometry",
    "Rollout",
    "RunInterrupted",
    "SettleError",
    "SettleOptions",
    "SettleReport",
    "ShapeError",
    "StepInfo",
    "StepRecord",
    "Trajectory",
    "UnrolledNetwork",
    "build_kinematics",
    "combined_objective",
    "evaluate",
    "kappa_violation",
    "load_serial_chain",
    "make_trajectory",
    "presets",
    "rcm_geometry",
    "settle",
    "tracking_sq",
]

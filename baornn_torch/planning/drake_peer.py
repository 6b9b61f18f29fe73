"""The standard tool's verdict on reachability: Drake's ``InverseKinematics`` solved by SNOPT (IPOPT
where this Drake has no SNOPT), multi-start, on the same arm, tool, targets and tolerance as
:func:`~baornn_torch.planning.search.search_reach`. It is the planner's speed and agreement peer (the
benchmark's ``plan`` rows); pydrake comes with the ``dev`` extra and is imported only here.

Per port–target pair the program is: joint limits; the tool tip (L along the end link's tool axis) at
the target; and the port, expressed in the end link's frame, on the shaft between flange and tip (0 to
L along the tool axis). The tolerances are boxes inside the planner's balls (tol/√3 per coordinate for
the tip, tol/√2 across the shaft). A solve counts only when the returned pose passes the planner's own
test (tip error ≤ tolerance, d⊥ ≤ tolerance, κ ∈ [0, 1], within limits) by this project's FK, so both
sides are held to one definition of "reachable". Starts: the home pose first, then uniform draws in
the limits; a pair's remaining starts are skipped once one succeeds, as the planner does.
"""

from __future__ import annotations

import time
from pathlib import Path
from types import SimpleNamespace
from typing import NamedTuple

import numpy as np
import torch

from ..errors import ConfigError, require
from ..kinematics import Kinematics, resolve_path
from .search import _points, pose_verdict


class DrakeVerdict(NamedTuple):
    """The Drake peer's answer: verdicts (N_p, N_t), the solver calls made, the solver's name and the wall time."""

    reachable: torch.Tensor  # (N_p, N_t) bool
    solves: int  # SNOPT/IPOPT calls made
    solver: str
    wall_s: float  # the solves and their checks (the plant is built once, before)


def _require_drake():
    # only the modules the peer needs (pydrake.all loads all of Drake)
    try:
        from pydrake.multibody.inverse_kinematics import InverseKinematics
        from pydrake.multibody.parsing import Parser
        from pydrake.multibody.plant import MultibodyPlant
        from pydrake.solvers import IpoptSolver, SnoptSolver
    except ImportError as error:  # pragma: no cover - the dev extra installs it
        raise ConfigError("the Drake peer needs pydrake: pip install drake (it is in the dev extra)") from error
    return SimpleNamespace(
        InverseKinematics=InverseKinematics, Parser=Parser, MultibodyPlant=MultibodyPlant, IpoptSolver=IpoptSolver, SnoptSolver=SnoptSolver
    )


class DrakeReach:
    """Drake's model of ``urdf`` (base link welded to the world) and the solver, built once; ``solve`` decides pairs."""

    def __init__(self, urdf: str | Path, kinematics: Kinematics, tolerance: float = 1e-5) -> None:
        drake = _require_drake()
        self._drake = drake
        self.kinematics = kinematics.double() if kinematics.lower.dtype != torch.float64 else kinematics
        self.tolerance = float(tolerance)
        self.plant = drake.MultibodyPlant(0.0)
        drake.Parser(self.plant).AddModels(str(resolve_path(urdf)))
        self.plant.WeldFrames(self.plant.world_frame(), self.plant.GetFrameByName(kinematics.chain._root.name))
        self.plant.Finalize()
        require(
            self.plant.num_positions() == kinematics.n_joints,
            ConfigError,
            f"Drake's model of {urdf} has {self.plant.num_positions()} positions, the planner's {kinematics.n_joints}",
        )
        self.end = self.plant.GetFrameByName(kinematics.end_link)
        self.tool_offset = kinematics.tool_offset.cpu().numpy()
        snopt = drake.SnoptSolver()
        self.solver = snopt if snopt.available() and snopt.enabled() else drake.IpoptSolver()
        self.solver_name = "SNOPT" if self.solver is snopt else "IPOPT"

    def _program(self, port: np.ndarray, target: np.ndarray):
        drake, tol, length = self._drake, self.tolerance, self.kinematics.tool_length
        ik = drake.InverseKinematics(self.plant, with_joint_limits=True)
        # boxes inside the planner's balls (tol/√3 per coordinate for the tip, tol/√2 across the shaft), so
        # every pose Drake calls feasible passes the planner's test
        tip_box, shaft_box = tol / np.sqrt(3.0), tol / np.sqrt(2.0)
        ik.AddPositionConstraint(self.end, self.tool_offset, self.plant.world_frame(), target - tip_box, target + tip_box)
        # the port in the end link's frame: on the tool axis, between flange (0) and tip (L)
        axis = self.tool_offset / length
        require(np.allclose(np.abs(axis), [0, 0, 1]), ConfigError, "the Drake peer supports a tool along the end link's ±z only")
        along = (0.0, length) if axis[2] > 0 else (-length, 0.0)
        ik.AddPositionConstraint(
            self.plant.world_frame(), port, self.end, [-shaft_box, -shaft_box, along[0]], [shaft_box, shaft_box, along[1]]
        )
        return ik

    def solve(
        self, ports, targets, home: torch.Tensor | None = None, starts: int = 16, seed: int = 0, pairs: list[tuple[int, int]] | None = None
    ) -> DrakeVerdict:
        """Decide ``pairs`` (port index, target index; default every port × target) → :class:`DrakeVerdict`
        (pairs not asked about are False)."""
        like = self.kinematics.lower
        ports, targets = _points("ports", ports, like), _points("targets", targets, like)
        if pairs is None:
            pairs = [(i, j) for i in range(ports.shape[0]) for j in range(targets.shape[0])]
        lower, upper = self.kinematics.lower.cpu().numpy(), self.kinematics.upper.cpu().numpy()
        rng = np.random.default_rng(seed)
        draws = lower + rng.random((starts, lower.size)) * (upper - lower)
        if home is not None:
            draws[0] = torch.as_tensor(home).cpu().numpy()
        reachable = torch.zeros((ports.shape[0], targets.shape[0]), dtype=torch.bool)
        solves = 0
        started = time.perf_counter()
        ports_np, targets_np = ports.cpu().numpy(), targets.cpu().numpy()
        for i, j in pairs:
            ik = self._program(ports_np[i], targets_np[j])
            prog = ik.prog()
            for q0 in draws:
                result = self.solver.Solve(prog, q0, None)
                solves += 1
                if result.is_success() and self._passes(result.GetSolution(ik.q()), ports[i], targets[j]):
                    reachable[i, j] = True
                    break
        return DrakeVerdict(reachable, solves, self.solver_name, time.perf_counter() - started)

    def _passes(self, q: np.ndarray, port: torch.Tensor, target: torch.Tensor) -> bool:
        kin = self.kinematics
        theta = torch.as_tensor(q, dtype=kin.lower.dtype, device=kin.lower.device)[None]
        if not bool(kin.within_limits(theta)):
            return False
        flange, tip = kin.tool_points(theta)
        return bool(pose_verdict(flange, tip, target[None], port[None], self.tolerance, kin.tool_length).reached[0])

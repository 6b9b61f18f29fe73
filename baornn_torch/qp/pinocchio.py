"""The constrained peer's QP on Pinocchio's kinematics (numpy, one arm): the benchmark's tick row.

The same formulation as :class:`~baornn_torch.qp.controller.QPVFIController` without keep-out zones (the
default scene): the tip and RCM tasks, the incision's polygon of VFI rows and the joint box, the same
solver; the kinematics and Jacobians come from Pinocchio (``pin``, the dev extra) instead of
pytorch-kinematics. ``tests/test_qp_vfi.py`` checks that both give the same step to 1e-9 rad.
"""

from __future__ import annotations

import math

import numpy as np

from ..kinematics import resolve_path
from .solvers import QPSolver


def tool_jacobians(model, data, frame: int, tool: np.ndarray, q: np.ndarray):
    """FK of ``q`` on Pinocchio and the flange's and the tip's position Jacobians (3, m) in the base frame:
    → (flange, tip, j_flange, j_tip). The tip is ``tool`` (flange frame) beyond the flange."""
    import pinocchio as pin

    pin.computeJointJacobians(model, data, q)  # FK and every joint's Jacobian
    pin.updateFramePlacements(model, data)
    placement = data.oMf[frame]
    flange = placement.translation
    arm = placement.rotation @ tool
    jac = pin.getFrameJacobian(model, data, frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)  # (6, m): v, ω
    skew = np.array([[0.0, -arm[2], arm[1]], [arm[2], 0.0, -arm[0]], [-arm[1], arm[0], 0.0]])
    j_flange = jac[:3]
    return flange, flange + arm, j_flange, j_flange - skew @ jac[3:]  # v_tip = v_flange + ω × arm


class PinocchioQPVFI:
    """One arm's QP step on Pinocchio: ``step(q, x_ref, bounds)`` → (Δθ, solved)."""

    def __init__(
        self,
        urdf,
        flange: str,
        tool_length: float,
        rcm_point,
        gain: float = 1.0,
        damping: float = 1e-6,
        rcm_task_weight: float = 1.0,
        incision_bound: float = 0.001,
        incision_gain: float = 0.5,
        joint_gain: float = 0.5,
        sides: int = 8,
        solver: str = "daqp",
        tolerance: float = 1e-9,
        tool_axis=(0.0, 0.0, 1.0),
    ) -> None:
        import pinocchio as pin

        self.pin = pin
        self.model = pin.buildModelFromUrdf(str(resolve_path(urdf)))
        self.data = self.model.createData()
        self.frame = self.model.getFrameId(flange)
        axis = np.asarray(tool_axis, dtype=float)
        self.tool = axis / np.linalg.norm(axis) * tool_length
        self.rcm = np.asarray(rcm_point, dtype=float)
        self.gain, self.damping, self.rcm_task_weight = gain, damping, rcm_task_weight
        self.bound, self.incision_gain, self.joint_gain, self.sides = incision_bound, incision_gain, joint_gain, sides
        self.lower, self.upper = self.model.lowerPositionLimit.copy(), self.model.upperPositionLimit.copy()
        self.solver = QPSolver(solver, tolerance)
        angle = np.arange(sides) * (2 * math.pi / sides)
        self._cos, self._sin = np.cos(angle)[:, None], np.sin(angle)[:, None]

    def match_geometry(self, kinematics) -> PinocchioQPVFI:
        """Take the joint placements and the flange's from the project's ``kinematics`` (its fused tables: each
        joint's folded fixed transform, then the end link's) instead of Pinocchio's own URDF parse.

        pytorch-kinematics parses URDF origins in float32, Pinocchio in float64: the two arms differ by
        ~1e-8 m, which moves the QP's step by ~2e-8 rad (and by 1.2e-6 rad on a pose whose active set is near
        a switch, measured). With the same geometry the comparison is of the formulation alone. Checked
        against the project's FK to 1e-12 m."""
        pin = self.pin
        rot, trans = kinematics._fused_rot.cpu().numpy(), kinematics._fused_trans.cpu().numpy()
        for j in range(rot.shape[0]):
            self.model.jointPlacements[j + 1] = pin.SE3(rot[j], trans[j])
        parent = self.model.frames[self.frame].parentJoint
        self.model.frames[self.frame].placement = pin.SE3(
            kinematics._fused_end_rot.cpu().numpy(), kinematics._fused_end_trans.cpu().numpy()
        )
        self.data = self.model.createData()
        q = 0.5 * (self.lower + self.upper) + 0.3
        pin.framesForwardKinematics(self.model, self.data, q)
        import torch

        flange = kinematics.tool_points(torch.as_tensor(q, dtype=kinematics.lower.dtype).unsqueeze(0))[0][0].cpu().numpy()
        if parent != self.model.njoints - 1 or np.abs(self.data.oMf[self.frame].translation - flange).max() > 1e-12:
            raise ValueError("the Pinocchio model's joints do not match the project's chain one for one")
        return self

    def problem(self, q: np.ndarray, x_ref: np.ndarray, bounds=None):
        """P, q, G, h, lb, ub of the QP at ``q``, as the torch controller's ``problem`` for one trial."""
        flange, tip, j_flange, j_tip = tool_jacobians(self.model, self.data, self.frame, self.tool, q)
        tool = tip - flange
        kappa = (self.rcm - flange) @ tool / (tool @ tool)
        gap = self.rcm - (flange + kappa * tool)
        j_foot = j_flange + kappa * (j_tip - j_flange)
        u = tool / np.linalg.norm(tool)
        j_across = (np.eye(3) - np.outer(u, u)) @ j_foot
        m = q.shape[0]
        P = self.damping * np.eye(m) + j_tip.T @ j_tip + self.rcm_task_weight * j_across.T @ j_across
        lin = -(j_tip.T @ (self.gain * (x_ref - tip)) + self.rcm_task_weight * j_across.T @ (self.gain * gap))
        e1 = np.cross(u, np.eye(3)[np.argmin(np.abs(u))])
        e1 /= np.linalg.norm(e1)
        n = self._cos * e1 + self._sin * np.cross(u, e1)  # (sides, 3)
        G = -(n @ j_foot)
        h = self.incision_gain * (self.bound * math.cos(math.pi / self.sides) - n @ gap)
        lb, ub = self.joint_gain * (self.lower - q), self.joint_gain * (self.upper - q)
        if bounds is not None:
            lb, ub = np.maximum(lb, bounds[0] - q), np.minimum(ub, bounds[1] - q)
        return P, lin, G, h, lb, ub

    def step(self, q: np.ndarray, x_ref: np.ndarray, bounds=None):
        """→ (Δθ, solved): zero and False where the QP has no solution (the pose is held)."""
        x = self.solver.solve(*self.problem(q, x_ref, bounds))
        return (np.zeros_like(q), False) if x is None else (x, True)

"""The constrained peer (``controller=qp_vfi``): one quadratic program per control step, with the tip and
the RCM as weighted tasks and the incision, the keep-out zones and the joint limits as hard linear
inequalities, vector-field inequalities (Marinho, Adorno, Harada & Mitsuishi, IEEE T-RO 2019).

The parts, as mink and pink keep them: a task or a limit is a small class with one method
(:mod:`.tasks`: ``residual``; :mod:`.limits`: ``rows`` or ``box``), the controller loops over its lists
(:mod:`.controller`), and the solver is a well-kept QP solver behind one call (:mod:`.solvers`).
"""

from .controller import QPInfo, QPVFIController
from .limits import IncisionVFI, JointLimitVFI, ZoneVFI
from .solvers import QP_SOLVERS, QPSolver
from .tasks import ArmLinearization, RCMTask, TipTask, linearize

__all__ = [
    "ArmLinearization",
    "IncisionVFI",
    "JointLimitVFI",
    "QPInfo",
    "QPSolver",
    "QPVFIController",
    "QP_SOLVERS",
    "RCMTask",
    "TipTask",
    "ZoneVFI",
    "linearize",
]

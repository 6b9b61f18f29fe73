"""The QP solver behind one call: proxsuite (ProxQP), DAQP or OSQP, through qpsolvers.

Each solves min ½ xᵀ P x + qᵀ x subject to G x ≤ h and lb ≤ x ≤ ub for one problem (numpy, float64).
``None`` means no solution: infeasible, or the solver stopped without one.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from ..errors import ConfigError, require

#: the solver names ``controller.solver`` takes → (qpsolvers' name, the pip package, its tolerance keywords)
QP_SOLVERS = {
    "daqp": ("daqp", "daqp", lambda tol: {"primal_tol": tol}),
    "proxsuite": ("proxqp", "proxsuite", lambda tol: {"eps_abs": tol, "eps_rel": 0.0}),
    # OSQP's ρ is adapted every 25 iterations: by default it picks the interval from the time its setup took,
    # so the same problem ran differently on a busy machine (one ran 200000 iterations unsolved; 500 at 25)
    "osqp": ("osqp", "osqp", lambda tol: {"eps_abs": tol, "eps_rel": 0.0, "polish": True, "max_iter": 20000, "adaptive_rho_interval": 25}),
}


class QPSolver:
    """``name`` (one of :data:`QP_SOLVERS`) at ``tolerance`` (the primal feasibility it is asked for)."""

    def __init__(self, name: str = "daqp", tolerance: float = 1e-9) -> None:
        require(name in QP_SOLVERS, ConfigError, f"controller.solver must be one of {sorted(QP_SOLVERS)}, got {name!r}")
        require(
            math.isfinite(tolerance) and 0 < tolerance < 1e-2,
            ConfigError,
            f"controller.solver_tolerance must be in (0, 0.01), got {tolerance!r}",
        )
        self.name, self.tolerance = name, float(tolerance)
        backend, package, options = QP_SOLVERS[name]
        try:
            import qpsolvers
        except ImportError:
            raise ConfigError("controller=qp_vfi needs qpsolvers and a QP solver: pip install 'baornn_torch[qp]'") from None
        require(
            backend in qpsolvers.available_solvers,
            ConfigError,
            f"controller.solver={name} is not installed: pip install {package} (or the project's extra: pip install 'baornn_torch[qp]')",
        )
        self._solve_qp, self._backend, self._options = qpsolvers.solve_qp, backend, options(self.tolerance)
        self._sparse = None
        if name == "osqp":  # OSQP takes sparse matrices; qpsolvers would convert them, with a warning each call
            from scipy import sparse

            self._sparse = sparse.csc_matrix

    def solve(self, P: np.ndarray, q: np.ndarray, G: np.ndarray, h: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> np.ndarray | None:
        """min ½xᵀPx + qᵀx s.t. Gx ≤ h, lb ≤ x ≤ ub → x, or None where the solver found no solution."""
        if self._sparse is not None:
            P, G = self._sparse(P), self._sparse(G)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # an infeasible problem is an answer (None), not a warning
            x = self._solve_qp(P, q, G, h, lb=lb, ub=ub, solver=self._backend, verbose=False, **self._options)
        return None if x is None or not np.all(np.isfinite(x)) else x

    def describe(self) -> dict:
        """metrics.json's record of the solver."""
        return {"qp_solver": self.name, "qp_solver_tolerance": self.tolerance}

"""The conic solver every LMI of ``gcs.control`` is solved with, its tolerances and the LMI margin.

dkpy style: the solver is named explicitly (CLARABEL), the strictness margin of "< 0" is derived
from its tolerance, and a solve returns a status (never raises on a solver failure).
Pure: cvxpy (and the standard library).
"""

from __future__ import annotations

import time
from typing import Any

import cvxpy as cp

from gcs.control.design.designs import SolverStats

__all__ = ["LMI_MARGIN", "SOLVER", "SOLVER_TOL", "solve"]

SOLVER = "CLARABEL"
# Clarabel's primal/dual feasibility and duality-gap tolerances (absolute and relative).
SOLVER_TOL = 1e-8
# Strictness margin of every "< 0" LMI. It has to dominate what the solver may violate (SOLVER_TOL,
# scaled by the data, entries up to ~1e2 here), hence 1e3 x. The FRFTC problem asks the solver for
# 2 x margin so that the certificate, recomputed in numpy, still clears -margin.
LMI_MARGIN = 1e3 * SOLVER_TOL
_SOLVER_OPTS: dict[str, Any] = {
    "tol_gap_abs": SOLVER_TOL,
    "tol_gap_rel": SOLVER_TOL,
    "tol_feas": SOLVER_TOL,
    "max_iter": 200,
}


def solve(problem: cp.Problem) -> SolverStats:
    """Solve with :data:`SOLVER`; a solver failure becomes status ``"solver_error"``.

    ``setup_time_s`` is the wall time not spent in the solver (cvxpy's parameter mapping, which is
    large only on the first solve of a problem).
    """
    t0 = time.perf_counter()
    try:
        problem.solve(solver=SOLVER, **_SOLVER_OPTS)
        status = str(problem.status)
    except cp.error.SolverError:
        status = "solver_error"
    wall = time.perf_counter() - t0
    st = problem.solver_stats
    solve_t = float(st.solve_time) if st is not None and st.solve_time is not None else wall
    iters = int(st.num_iters) if st is not None and st.num_iters is not None else None
    return SolverStats(SOLVER, status, solve_t, max(wall - solve_t, 0.0), iters)

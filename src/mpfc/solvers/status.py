"""The outcome of one OCP solve, in mpfc's own words (below the controller and every back-end).

Every native outcome of every back-end maps to one :class:`SolverStatus`; the tables below
are the mapping (the reliability documentation prints them). A code no table knows maps
to ``SOLVER_INTERNAL`` with the raw value in the message, and never raises.
"""

from __future__ import annotations

import enum

__all__ = ["SolverStatus", "ipopt_status", "fatrop_status", "sqpmethod_status", "hpipm_status", "STATUS_TABLES"]


class SolverStatus(enum.Enum):
    """Outcome of one OCP solve (mapped from the solver's own status).

    ``INFEASIBLE_INITIAL_STATE``: the first solve of a closed loop failed from a measured state
    outside a hard state bound (the message names it). ``INVALID_INPUT``: the input guard
    (:mod:`mpfc.control.guard`) refused to solve, or the solver rejected the problem's definition.
    ``SOLVER_INTERNAL``: the back-end raised, or returned a code no table knows (kept in the
    message).
    """

    SUCCESS = "success"
    ACCEPTABLE = "acceptable"
    MAX_ITER = "max_iter"
    TIME_LIMIT = "time_limit"
    INFEASIBLE = "infeasible"
    NUMERICAL_ERROR = "numerical_error"
    FAILED = "failed"
    INFEASIBLE_INITIAL_STATE = "infeasible_initial_state"
    INVALID_INPUT = "invalid_input"
    SOLVER_INTERNAL = "solver_internal"

    @property
    def ok(self) -> bool:
        """True for a converged (or acceptably converged) solve."""
        return self in (SolverStatus.SUCCESS, SolverStatus.ACCEPTABLE)


S = SolverStatus
_IPOPT_STATUS = {  # IPOPT's ApplicationReturnStatus, as CasADi's return_status strings
    "Solve_Succeeded": S.SUCCESS,
    "Solved_To_Acceptable_Level": S.ACCEPTABLE,
    "Feasible_Point_Found": S.ACCEPTABLE,
    "Maximum_Iterations_Exceeded": S.MAX_ITER,
    "Maximum_CpuTime_Exceeded": S.TIME_LIMIT,
    "Maximum_WallTime_Exceeded": S.TIME_LIMIT,
    "Infeasible_Problem_Detected": S.INFEASIBLE,
    "Restoration_Failed": S.FAILED,
    "Error_In_Step_Computation": S.NUMERICAL_ERROR,
    "Invalid_Number_Detected": S.NUMERICAL_ERROR,
    "Search_Direction_Becomes_Too_Small": S.FAILED,
    "Diverging_Iterates": S.FAILED,
    "User_Requested_Stop": S.FAILED,
    "Not_Enough_Degrees_Of_Freedom": S.INVALID_INPUT,
    "Invalid_Problem_Definition": S.INVALID_INPUT,
    "Invalid_Option": S.INVALID_INPUT,
    "Insufficient_Memory": S.SOLVER_INTERNAL,
    "Internal_Error": S.SOLVER_INTERNAL,
    "Unrecoverable_Exception": S.SOLVER_INTERNAL,
    "NonIpopt_Exception_Thrown": S.SOLVER_INTERNAL,
}
_FATROP_STATUS = {  # FATROP's IpSolverReturnFlag codes (CasADi reports the number)
    0: ("success", S.SUCCESS),
    1: ("max_iter_exceeded", S.MAX_ITER),
    2: ("stop_at_tiny_step", S.FAILED),
    3: ("stop_at_acceptable_point", S.ACCEPTABLE),
    4: ("local_infeasibility", S.INFEASIBLE),
    5: ("feasible_point_found", S.ACCEPTABLE),
    6: ("diverging_iterates", S.FAILED),
    7: ("error_in_step_computation", S.NUMERICAL_ERROR),
    8: ("invalid_option", S.INVALID_INPUT),
    9: ("internal_error", S.SOLVER_INTERNAL),
    10: ("unknown", S.SOLVER_INTERNAL),
}
_SQPMETHOD_STATUS = {  # the return_status strings of CasADi's sqpmethod (3.6-3.8)
    "Solve_Succeeded": S.SUCCESS,
    "Maximum_Iterations_Exceeded": S.MAX_ITER,
    "Search_Direction_Becomes_Too_Small": S.FAILED,
    "User_Requested_Stop": S.FAILED,
    "Non_Regular_Sensitivities": S.NUMERICAL_ERROR,
}
_HPIPM_STATUS = {  # hpipm_status codes of the QP (active-set rti's QP solver)
    0: ("success", S.SUCCESS),
    1: ("max_iter", S.MAX_ITER),
    2: ("min_step", S.FAILED),
    3: ("nan_sol", S.NUMERICAL_ERROR),
    4: ("inconsistent_eq", S.INFEASIBLE),
}
_RICCATI_STATUS = {  # what mpfc's own Riccati interior point (riccati, rti) reports
    "converged": S.SUCCESS,
    "qp": S.SUCCESS,
    "max_iter": S.MAX_ITER,
    "max_time": S.TIME_LIMIT,
    "qp not solved": S.MAX_ITER,
    "non-finite QP solution": S.NUMERICAL_ERROR,
}

STATUS_TABLES: dict[str, dict[str, SolverStatus]] = {
    "ipopt": dict(_IPOPT_STATUS),
    "fatrop": {f"{c} ({n})": s for c, (n, s) in _FATROP_STATUS.items()},
    "sqpmethod": dict(_SQPMETHOD_STATUS),
    "hpipm": {f"{c} ({n})": s for c, (n, s) in _HPIPM_STATUS.items()},
    "riccati": dict(_RICCATI_STATUS),
}
"""Every native outcome per solver and its :class:`SolverStatus` (for docs and tests)."""


def ipopt_status(return_status: str) -> SolverStatus:
    """Map IPOPT's ``return_status`` string to a :class:`SolverStatus` (unknown: ``SOLVER_INTERNAL``)."""
    return _IPOPT_STATUS.get(return_status, S.SOLVER_INTERNAL)


def fatrop_status(code: int) -> tuple[SolverStatus, str]:
    """FATROP's return code: the status and ``"fatrop CODE (name)"``."""
    name, status = _FATROP_STATUS.get(code, ("unknown code", S.SOLVER_INTERNAL))
    return status, f"fatrop {code} ({name})"


def sqpmethod_status(return_status: str, success: bool) -> SolverStatus:
    """sqpmethod's ``return_status`` (``success`` is its stats flag; unknown: ``SOLVER_INTERNAL``)."""
    status = _SQPMETHOD_STATUS.get(return_status)
    if status is None:
        return S.SUCCESS if success else S.SOLVER_INTERNAL
    return status


def hpipm_status(code: object) -> tuple[SolverStatus, str]:
    """HPIPM's return code: the status and ``"hpipm CODE (name)"`` (unknown: ``SOLVER_INTERNAL``)."""
    try:
        key = int(code)  # type: ignore[call-overload]
    except (TypeError, ValueError):
        return S.SOLVER_INTERNAL, f"hpipm {code!r} (unknown)"
    name, status = _HPIPM_STATUS.get(key, ("unknown code", S.SOLVER_INTERNAL))
    return status, f"hpipm {key} ({name})"

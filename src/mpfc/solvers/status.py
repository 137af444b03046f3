"""The outcome of one OCP solve, in mpfc's own words (below the controller and every back-end)."""

from __future__ import annotations

import enum

__all__ = ["SolverStatus", "ipopt_status"]


class SolverStatus(enum.Enum):
    """Outcome of one OCP solve (mapped from the solver's own status)."""

    SUCCESS = "success"
    ACCEPTABLE = "acceptable"
    MAX_ITER = "max_iter"
    TIME_LIMIT = "time_limit"
    INFEASIBLE = "infeasible"
    NUMERICAL_ERROR = "numerical_error"
    FAILED = "failed"

    @property
    def ok(self) -> bool:
        """True for a converged (or acceptably converged) solve."""
        return self in (SolverStatus.SUCCESS, SolverStatus.ACCEPTABLE)


_IPOPT_STATUS = {
    "Solve_Succeeded": SolverStatus.SUCCESS,
    "Solved_To_Acceptable_Level": SolverStatus.ACCEPTABLE,
    "Feasible_Point_Found": SolverStatus.ACCEPTABLE,
    "Maximum_Iterations_Exceeded": SolverStatus.MAX_ITER,
    "Maximum_CpuTime_Exceeded": SolverStatus.TIME_LIMIT,
    "Maximum_WallTime_Exceeded": SolverStatus.TIME_LIMIT,
    "Infeasible_Problem_Detected": SolverStatus.INFEASIBLE,
    "Restoration_Failed": SolverStatus.FAILED,
    "Error_In_Step_Computation": SolverStatus.NUMERICAL_ERROR,
    "Invalid_Number_Detected": SolverStatus.NUMERICAL_ERROR,
    "Search_Direction_Becomes_Too_Small": SolverStatus.FAILED,
    "Diverging_Iterates": SolverStatus.FAILED,
    "User_Requested_Stop": SolverStatus.FAILED,
    "Not_Enough_Degrees_Of_Freedom": SolverStatus.FAILED,
    "Invalid_Problem_Definition": SolverStatus.FAILED,
    "Invalid_Option": SolverStatus.FAILED,
    "Insufficient_Memory": SolverStatus.FAILED,
    "Internal_Error": SolverStatus.FAILED,
    "Unrecoverable_Exception": SolverStatus.FAILED,
    "NonIpopt_Exception_Thrown": SolverStatus.FAILED,
}


def ipopt_status(return_status: str) -> SolverStatus:
    """Map IPOPT's ``return_status`` string to a :class:`SolverStatus`."""
    return _IPOPT_STATUS.get(return_status, SolverStatus.FAILED)

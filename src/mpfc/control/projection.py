"""theta(t_k) for the controller as compiled code: the projection (8a), and near the prediction
only the grid points that can win.

The controller projects every measurement onto the path (eq. (8a)). :class:`CompiledProjection`
generates that projection as C and calls it in place; after :meth:`CompiledProjection.prepare`
(run before the measurement, from the predicted output) a measurement near the prediction is
projected by a local search over the few grid points that can win and the projector's Newton
refinement (:class:`~mpfc.paths.projection.LocalSearch`), a farther one by the whole grid.
Without a C compiler the controller uses the projector's Python path instead.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from mpfc.control.guard import all_finite
from mpfc.ocp.codegen import BuildInfo, InPlaceCall, build_functions
from mpfc.paths.projection import LocalSearch, Projector, passes_over_itself, projection_reach
from mpfc.problem.model import Model

__all__ = ["CompiledProjection", "problem_projector"]


def problem_projector(problem: Any, grid: int | None) -> Projector:
    """The projector of a path-following problem: on its path and projection coordinates, and on a
    path that passes over itself (:func:`~mpfc.paths.projection.passes_over_itself`) after the
    last theta no farther than the timing law can take theta in one step
    (:func:`~mpfc.paths.projection.projection_reach`), and on a path of several laps
    (:meth:`mpfc.Path.laps`) its first projection on the first lap."""
    path, timing = problem.path, getattr(problem, "timing", None)  # a tracking problem has no timing law
    reach = None
    if timing is not None and (path.lap is not None or passes_over_itself(path, problem.projection_indices)):
        reach = projection_reach(timing, path.theta_start, path.theta_end, problem.dt)
    return Projector(path, indices=problem.projection_indices, grid=grid, reach=reach or None, lap=path.lap)


class CompiledProjection:
    """The projection (8a) of the measured state, as compiled code called in place.

    Built by :meth:`build`; ``local_call`` and ``newton_call`` exist only for a model without an
    output function (y = x), where the local search needs no evaluation of h(x).
    """

    def __init__(self, projector: Projector, theta_call: InPlaceCall, local_call: InPlaceCall | None,
                 newton_call: InPlaceCall | None, build: BuildInfo | None = None) -> None:
        self.projector = projector
        self.build_info = build  # how the projection's library was built (compiled, cache hit, seconds)
        self.theta_call = theta_call
        self.local_call = local_call
        self.newton_call = newton_call
        idx = list(projector.indices)
        self.local_index = np.asarray(idx, dtype=int)  # y = x[these] (no output function)
        # a slice where they are consecutive (a view: no fancy indexing)
        self.y_of: slice | np.ndarray = (slice(idx[0], idx[-1] + 1) if idx == list(range(idx[0], idx[-1] + 1))
                                         else self.local_index)
        pts = projector._points
        # how far a measurement may land from the predicted output for the local search
        # (LocalSearch; farther: the whole grid): 2 % of the path's extent in the projection's
        # coordinates (the robot: 6 cm, ~100 of its 2001 grid points)
        self.local_radius = 0.02 * float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0))) or 1e-3
        self.forget()

    @classmethod
    def build(cls, model: Model, projector: Projector, *, cache_dir: str | None,
              optimization: str) -> CompiledProjection | None:
        """The compiled projection of ``model``'s output onto ``projector``'s path, or ``None``
        when there is no C compiler."""
        fns = [_projection_function(model, projector)]
        if model.output is None:
            fns += [projector.local_function(), projector._solve]
        built, info = build_functions(fns, compiled=True, cache_dir=cache_dir, optimization=optimization)
        if not info.compiled:
            return None
        calls = [InPlaceCall(f) for f in built]
        local, newton = (calls[1], calls[2]) if len(calls) > 1 else (None, None)
        return cls(projector, calls[0], local, newton, info)

    def forget(self) -> None:
        """Drop the local search (the next projection searches the whole grid)."""
        self.local: LocalSearch | None = None
        self.local_fits = False  # whether the compiled local function took it (LocalSearch.fill)

    def prepare(self, z_pred: np.ndarray, theta_prev: float | None) -> None:
        """The grid points that can win for a measurement near the predicted state ``z_pred``
        (finite), written into the compiled local search's inputs (more than it takes: the
        whole grid is searched)."""
        self.local = None
        if self.local_call is None:
            return
        self.local = self.projector.local_search(z_pred[self.local_index], theta_prev, self.local_radius)
        self.local_fits = self.local.fill(self.local_call.args)

    def theta(self, x: np.ndarray, theta_prev: float | None) -> float:
        """theta(t_k) for the measured state ``x`` (a float vector) after ``theta_prev`` (NaN for
        a state or an output that is not finite: the input guard names it)."""
        if not all_finite(x):
            return float("nan")
        local, lcall, newton = self.local, self.local_call, self.newton_call
        if local is not None and lcall is not None and newton is not None and local.projector is self.projector \
                and local.theta_min == theta_prev:
            # near the predicted output: the grid points that can win and the Newton
            # refinement, one compiled call (Projector.local_function; prepare() filled its
            # other inputs), or for more grid points than it takes, LocalSearch.cell and the
            # compiled Newton refinement
            y = x[self.y_of]
            if self.local_fits:
                lcall.args[0][:] = y
                lcall.call()
                if lcall.res[1][0]:  # inside the local search's radius
                    return float(lcall.res[0][0])
            else:
                cell = local.cell(y)
                if cell is not None:
                    a = newton.args
                    a[0][0], a[1][0], a[2][0] = cell
                    a[3][:] = y
                    a[4][0] = local.lo
                    newton.call()
                    r = newton.res  # (theta, its squared distance, that of theta_min)
                    if local.theta_min is not None and r[2][0] <= r[1][0]:
                        return local.lo
                    return self.projector.keep_lap(float(r[0][0]), local.lo)  # (a closed path's seam)
        call = self.theta_call
        args = call.args
        args[0][:] = x
        args[1][0], args[2][0] = (0.0, 0.0) if theta_prev is None else (theta_prev, 1.0)
        call.call()
        return float(call.res[0][0])  # NaN where h(x) is not finite: the guard names theta


def _projection_function(model: Model, projector: Projector) -> ca.Function:
    """theta(t_k) from the measured state, ``(x, theta_prev, has_prev) -> theta``: the output
    h(x) and :meth:`Projector.closest_function` as one Function."""
    x, prev, has = ca.MX.sym("x", model.nx), ca.MX.sym("theta_prev"), ca.MX.sym("has_prev")
    y = model.h(x)[list(projector.indices)]
    theta = projector.closest_function()(y, prev, has)
    return ca.Function("mpfc_theta", [x, prev, has], [theta], ["x", "theta_prev", "has_prev"], ["theta"])

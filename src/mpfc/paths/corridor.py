"""Corridors around the path, speed along it, progress, and the contouring error model.

Everything here adds terms to the augmented OCP on z = (x, theta), w = (u, v) of a
:class:`~mpfc.PathFollowingProblem`, through :func:`stage_terms`:

* a :class:`Corridor` bounds the signed lateral error (:mod:`mpfc.paths.frame`),
  ``-w_right(theta) <= e_lat <= w_left(theta)``;
* a :class:`SpeedLimit` bounds the speed along the path, both the virtual one
  ``theta' |r'(theta)|`` and the output's own ``|d/dt h(x)|`` (the plant's speed, the one a
  feed-rate limit means), by ``s_max(theta)`` given, or computed from the curvature and a
  lateral-acceleration limit (``s^2 kappa(theta) <= a_lat``), or a feed rate;
* ``speed_reference`` adds ``speed_weight * (theta' |r'| - s_ref(theta))^2`` to the stage cost
  (the velocity-assignment variant), ``progress_weight`` subtracts ``progress_weight * theta' |r'|``
  (a reward for progress: "as fast as the constraints allow");
* ``error_model = "contouring"`` writes the position error as (e_lat, e_lag) at a free theta
  (no projection (8a): theta(t_k) is carried from the previous prediction).

The corridor and speed rows are general path constraints ``c(z_k, w_k) <= 0`` at stages
0..N-1, evaluated at the *end* of each interval (the RK4 step of the prediction model from
``(z_k, w_k)``, with the interval's input), so they hold at t_1..t_N and never at the
measured t_0, which the controller cannot change; the corridor's also at the end of each
RK4 substep inside the interval (``substeps`` points per interval); the speed rows that depend on the
interval's input (a speed input, theta') hold at its start as well. Every back-end takes such rows; the
progress reward is not a least-squares term but a linear function of theta' |r'|: the Gauss-Newton
back-ends (``sqp``, ``riccati``, ``rti`` and the C export) take its gradient exactly and its
curvature as zero (the generalized Gauss-Newton Hessian of a linear outer function), so that their
QPs stay convex on any path, and their converged iterates solve the same NLP as IPOPT's.

Widths and speeds are constants, functions of theta (CasADi-writable callables) or sampled
tables (theta, value), interpolated linearly and held constant beyond the ends.
"""

from __future__ import annotations

import csv
import hashlib
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from mpfc import _validate as val
from mpfc.errors import ConfigurationError
from mpfc.paths.frame import frame_components, frame_expressions
from mpfc.paths.path import Path
from mpfc.paths.piecewise import linear_table

__all__ = ["Corridor", "SpeedLimit", "StageTerms", "stage_terms", "ERROR_MODELS", "CURVATURES", "curvature_speed_limit",
           "interval_end"]

ERROR_MODELS = ("projection", "contouring")
"""The error models of :class:`~mpfc.PathFollowingProblem`."""
CURVATURES = ("path", "motion")
"""Whose curvature :attr:`SpeedLimit.lateral_acceleration` limits: the path's or the output's motion's."""
_SPEED_FLOOR = 1e-3  # m/s: the motion's lateral acceleration cross(p', p'') / |p'| is regularized below it

Profile = float | Callable[[Any], Any] | tuple[Sequence[float], Sequence[float]]
_SPREAD = 8  # grid cells (of 800 along the path) over which a curvature jump is ramped, conservatively


# -- profiles: a constant, a function of theta, or a sampled table -------------------------------------
@dataclass(frozen=True, eq=False)
class _Profile:
    """A scalar function of theta: constant, callable or (theta, values) table."""

    name: str
    constant: float | None = None
    function: Callable[[Any], Any] | None = None
    grid: np.ndarray | None = None
    values: np.ndarray | None = None
    _table: ca.Function | None = field(default=None, repr=False)

    def expression(self, theta: Any) -> Any:
        """The value at a CasADi theta."""
        if self.constant is not None:
            return ca.SX(self.constant)
        if self.function is not None:
            return val.symbolic(self.name, self.function, theta, scalar=True)
        assert self._table is not None and self.grid is not None
        return self._table(ca.fmin(ca.fmax(theta, float(self.grid[0])), float(self.grid[-1])))

    def __call__(self, theta: Any) -> np.ndarray:
        """The values at NumPy theta (an array like ``theta``)."""
        th = np.asarray(theta, dtype=float)
        if self.constant is not None:
            return np.full(th.shape, self.constant)
        if self.grid is not None and self.values is not None:
            return np.interp(th, self.grid, self.values)
        sym = ca.SX.sym("theta")
        fn = ca.Function("profile", [sym], [self.expression(sym)])
        return np.asarray(fn(th.reshape(1, -1))).reshape(th.shape)


def _profile(name: str, value: Any, *, nonnegative: bool = False, positive: bool = False) -> _Profile:
    """Check a constant, callable or (theta, values) table and make a :class:`_Profile`."""
    if isinstance(value, _Profile):
        return value
    if callable(value) and not isinstance(value, ca.DM):
        sym = ca.SX.sym("theta")
        val.symbolic(name, value, sym, scalar=True)  # fails here, not in the OCP
        return _Profile(name, function=value)
    if isinstance(value, tuple) and len(value) == 2:
        grid, values = _table(name, value[0], value[1])
        if positive and not (values > 0).all():
            raise ConfigurationError(f"{name}: expected positive values, got {values[values <= 0][0]:g}")
        if nonnegative and not (values >= 0).all():
            raise ConfigurationError(f"{name}: expected non-negative values, got {values[values < 0][0]:g}")
        # named by its numbers: distinct tables get distinct C symbols, and the same table the
        # same name in every transcription (so that its NLP serializes alike: the export's fingerprint)
        tag = hashlib.sha256(name.encode() + grid.tobytes() + values.tobytes()).hexdigest()[:12]
        raw = ca.interpolant(f"table_{tag}", "linear", [grid.tolist()], values.tolist())
        th = ca.MX.sym("theta")
        fn = ca.Function(f"profile_{tag}", [th], [raw(th)], {"never_inline": True})
        return _Profile(name, grid=grid, values=values, _table=fn)
    x = val.scalar(name, value, positive=positive, nonnegative=nonnegative)
    return _Profile(name, constant=x)


def _table(name: str, theta: Any, values: Any) -> tuple[np.ndarray, np.ndarray]:
    """A sampled table: strictly increasing finite theta and as many finite values."""
    th = val.vector(f"{name}.theta", theta)
    vv = val.vector(f"{name}.values", values)
    if th.size < 2:
        raise ConfigurationError(f"{name}.theta: expected at least 2 samples, got {th.size}")
    if vv.size != th.size:
        raise ConfigurationError(f"{name}.values: expected {th.size} entries (one per theta), got {vv.size}")
    bad = np.diff(th) <= 0
    if bad.any():
        k = int(np.argmax(bad))
        raise ConfigurationError(
            f"{name}.theta: expected strictly increasing values, got {th[k]:g} then {th[k + 1]:g} (entries {k}, {k + 1})"
        )
    return th, vv


# -- corridors ------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Corridor:
    """Bounds on the signed lateral error: ``-right(theta) <= e_lat <= left(theta)``.

    Parameters
    ----------
    left, right
        Widths (m) to the left and to the right of the path (seen in the direction of
        travel): a number, a function of theta written with CasADi operations, or a sampled
        table ``(theta, values)`` (linear interpolation, constant beyond the ends). A
        negative width moves that edge across the path; the corridor must be non-empty,
        ``-right(theta) < left(theta)`` (checked on the path's grid by :meth:`check`).
    soft
        ``None`` (default): a hard corridor. A positive number: a soft one, the L1 weight of
        its slacks (:mod:`mpfc.problem.soft`, per metre of violation and stage): every corridor row
        ``h <= 0`` becomes ``h - s <= 0`` with a slack ``s >= 0`` and ``soft * s`` in the cost.
        A start outside the corridor is then solved (the loop steers back in, the slack says
        how far out each plan goes; ``SimulationResult.slack`` column ``"corridor"``) where a
        hard corridor is infeasible; inside, with a weight above the rows' multipliers, the
        slacks are 0 and the solution is the hard one's. The back-ends that take soft
        constraints (``ipopt``, ``riccati``, ``rti`` on the Riccati QP, and the exported C package)
        accept a soft corridor; the others refuse it by name.

    See :meth:`from_csv` for widths sampled along the path in a file.
    """

    left: Any
    right: Any
    soft: float | None = None
    _left: _Profile = field(init=False, repr=False)
    _right: _Profile = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_left", _profile("corridor.left", self.left))
        object.__setattr__(self, "_right", _profile("corridor.right", self.right))
        if self.soft is not None:
            object.__setattr__(self, "soft", val.scalar("corridor.soft", self.soft, positive=True))

    @classmethod
    def from_csv(cls, file: str | os.PathLike[str], path: Path | None = None, *, key: str = "corridor.file",
                 soft: float | None = None) -> Corridor:
        """Widths sampled along the path, from a CSV file with a header.

        Columns ``theta, left, right``; or ``x, y, left, right`` (for instance the same file as a
        :func:`~mpfc.paths.splines.sample_path`), whose points are projected onto ``path`` to get their
        theta. Rows must advance along the path (strictly increasing theta). ``soft`` as in
        :class:`Corridor`.
        """
        rows = _read_table(key, file)
        head = rows[0]
        for name in ("left", "right"):
            if name not in head:
                raise ConfigurationError(f"{key}: {os.fspath(file)!r} has no column {name!r} (header: {', '.join(head)})")
        data = _numeric_rows(key, file, rows)
        col = {n: data[:, head.index(n)] for n in head}
        keep = np.ones(data.shape[0], dtype=bool)
        if "theta" in head:
            theta = col["theta"]
        elif "x" in head and "y" in head:
            if path is None:
                raise ConfigurationError(f"{key}: columns x, y need the path to project them onto (give path=)")
            theta, keep = _project_samples(key, path, np.column_stack([col["x"], col["y"]]))
        else:
            raise ConfigurationError(f"{key}: {os.fspath(file)!r} needs a column theta, or columns x and y")
        return cls(left=(theta, col["left"][keep]), right=(theta, col["right"][keep]), soft=soft)

    def widths(self, theta: Any) -> tuple[np.ndarray, np.ndarray]:
        """``(left, right)`` at NumPy theta."""
        return self._left(theta), self._right(theta)

    def bounds(self, theta: Any) -> tuple[Any, Any]:
        """``(lower, upper) = (-right(theta), left(theta))`` as CasADi expressions."""
        return -self._right.expression(theta), self._left.expression(theta)

    def check(self, path: Path, samples: int = 2001) -> None:
        """Raise :class:`~mpfc.ConfigurationError` where the corridor is empty on ``path``."""
        th = path.samples(samples)
        left, right = self.widths(th)
        bad = ~(np.isfinite(left) & np.isfinite(right)) | (left + right <= 0)
        if bad.any():
            k = int(np.argmax(bad))
            raise ConfigurationError(
                f"corridor: expected finite widths with -right < left (a non-empty corridor), got left = "
                f"{left[k]:g}, right = {right[k]:g} at theta = {th[k]:.6g}"
            )


def _read_table(key: str, file: str | os.PathLike[str]) -> list[list[str]]:
    try:
        with open(file, newline="") as fh:
            rows = [[c.strip().lower() for c in r] for r in csv.reader(fh) if r and any(c.strip() for c in r)]
    except OSError as exc:
        raise ConfigurationError(f"{key}: cannot read {os.fspath(file)!r} ({exc.strerror or exc})") from exc
    if len(rows) < 3:
        raise ConfigurationError(f"{key}: {os.fspath(file)!r} needs a header row and at least 2 rows of numbers")
    return rows


def _numeric_rows(key: str, file: str | os.PathLike[str], rows: list[list[str]]) -> np.ndarray:
    head = rows[0]
    out = []
    for n, r in enumerate(rows[1:], start=2):
        try:
            vals = [float(c) for c in r]
        except ValueError as exc:
            raise ConfigurationError(f"{key}: line {n} of {os.fspath(file)!r} is not a row of numbers: {r!r}") from exc
        if len(vals) != len(head) or not np.isfinite(vals).all():
            raise ConfigurationError(
                f"{key}: line {n} of {os.fspath(file)!r}: expected {len(head)} finite numbers ({', '.join(head)}), got {r!r}"
            )
        out.append(vals)
    return np.array(out, dtype=float)


def _project_samples(key: str, path: Path, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """theta of the sample points on ``path`` that advance along it, and which ones those are.

    Each search starts at the previous point's theta; points whose theta does not grow (a
    repeated closing point, noise) are dropped.
    """
    from mpfc.paths.projection import Projector

    proj = Projector(path, indices=(0, 1))
    out = np.zeros(points.shape[0])
    prev = None
    for k, p in enumerate(points):
        out[k] = proj.project(p, prev)
        prev = out[k]
    keep = np.r_[True, np.diff(out) > 0]
    if keep.sum() < 2:
        raise ConfigurationError(f"{key}: the points do not advance along the path")
    return out[keep], keep


# -- speed limits ---------------------------------------------------------------------------------------
def curvature_speed_limit(
    path: Path, lateral_acceleration: float, indices: Sequence[int] | None = None, *, samples: int = 801,
    cap: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """``(theta, s_max)``: the speed sqrt(a_lat / kappa(theta)) on a grid of the path.

    ``kappa`` is the curvature of the two planar components (:func:`mpfc.paths.frame.frame_components`);
    where it is 0 the limit is ``cap`` (default: 1e3 times the largest finite value, at least 1e3).
    """
    a = val.scalar("lateral_acceleration", lateral_acceleration, positive=True)
    th, kappa = _planar_curvature(path, indices, samples, spread=_SPREAD)
    with np.errstate(divide="ignore"):
        s = np.sqrt(a / kappa)
    finite = s[np.isfinite(s)]
    top = cap if cap is not None else max(1e3, 1e3 * float(finite.max()) if finite.size else 1e3)
    return th, np.minimum(s, top)


def _planar_curvature(path: Path, indices: Sequence[int] | None, samples: int, *, spread: int = 0
                      ) -> tuple[np.ndarray, np.ndarray]:
    """(theta grid, |kappa|) of the two planar components.

    ``spread > 0``: an upper envelope instead, the largest |kappa| within ``spread`` grid
    cells, then averaged over as many: a ramp of 2 * spread cells in place of each jump
    (a line meeting an arc), never below |kappa| itself, so that the limit it gives is
    conservative and its derivative in theta stays moderate.
    """
    i, j = frame_components(path, indices)
    th = path.samples(samples)
    d1, d2 = path.tangent(th)[:, [i, j]], path.second_derivative(th)[:, [i, j]]
    kappa = np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / np.linalg.norm(d1, axis=1) ** 3
    if spread > 0:
        from numpy.lib.stride_tricks import sliding_window_view

        pad = np.pad(kappa, spread, mode="edge")
        kappa = sliding_window_view(pad, 2 * spread + 1).max(axis=1)
        pad = np.pad(kappa, spread, mode="edge")
        kappa = sliding_window_view(pad, 2 * spread + 1).mean(axis=1)
    return th, kappa


@dataclass(frozen=True, eq=False)
class SpeedLimit:
    """Upper limits on the speed along the path, s <= s_max(theta) (path-length units per s).

    They bound both the virtual path speed ``theta' |r'(theta)|`` and the speed of the output
    (the plant's, ``|d/dt h(x)|`` in the two planar components), at the end of every interval.

    Parameters
    ----------
    maximum
        ``s_max(theta)``: a number, a function of theta (CasADi operations) or a sampled table
        ``(theta, values)``; or ``None``.
    lateral_acceleration
        A lateral-acceleration limit a_lat (> 0): ``s^2 kappa(theta) <= a_lat``, i.e.
        ``s_max = sqrt(a_lat / kappa)`` from the path's curvature (sampled, see
        :func:`curvature_speed_limit`); or ``None``.
    feed_rate
        A constant limit on the tool's (output's) speed, e.g. a machine's feed rate; or ``None``.
    curvature_of
        Whose curvature ``lateral_acceleration`` limits: ``"path"`` (default) the centre line's
        kappa(theta), as above; ``"motion"`` the output's own motion's: its lateral
        acceleration ``|p' x p''| / |p'|`` (p the planar output, p' = dh/dx f(x, u), p'' its
        derivative along f with the interval's input held), i.e. ``|p'|^2`` times the
        curvature of the path the car actually drives, at the start and end of every interval.
        A car that cuts a corner inside its corridor is limited by its own, wider, arc.

    At least one must be given; all given limits hold together (the smallest one binds).
    """

    maximum: Any = None
    lateral_acceleration: float | None = None
    feed_rate: float | None = None
    curvature_of: str = "path"
    _maximum: _Profile | None = field(init=False, repr=False, default=None)

    def __post_init__(self) -> None:
        if self.maximum is None and self.lateral_acceleration is None and self.feed_rate is None:
            raise ConfigurationError("speed_limit: expected at least one of maximum, lateral_acceleration, feed_rate")
        if self.maximum is not None:
            object.__setattr__(self, "_maximum", _profile("speed_limit.maximum", self.maximum, positive=True))
        if self.lateral_acceleration is not None:
            object.__setattr__(self, "lateral_acceleration",
                               val.scalar("speed_limit.lateral_acceleration", self.lateral_acceleration, positive=True))
        if self.feed_rate is not None:
            object.__setattr__(self, "feed_rate", val.scalar("speed_limit.feed_rate", self.feed_rate, positive=True))
        if self.curvature_of not in CURVATURES:
            raise ConfigurationError(f"speed_limit.curvature_of: expected one of {list(CURVATURES)}, got {self.curvature_of!r}")
        if self.curvature_of == "motion" and self.lateral_acceleration is None:
            raise ConfigurationError("speed_limit.curvature_of: 'motion' limits the lateral acceleration: give lateral_acceleration")

    def profiles(self, path: Path, indices: Sequence[int] | None = None, *, curvature: bool = True) -> list[_Profile]:
        """Each limit as a profile s_max(theta) on ``path`` (the curvature one sampled; left out
        with ``curvature=False``)."""
        out = [] if self._maximum is None else [self._maximum]
        if self.feed_rate is not None:
            out.append(_Profile("speed_limit.feed_rate", constant=self.feed_rate))
        if curvature and self.lateral_acceleration is not None and self.curvature_of == "path":
            th, s = curvature_speed_limit(path, self.lateral_acceleration, indices)
            out.append(_profile("speed_limit.lateral_acceleration", (th, s), positive=True))
        return out

    def curvature(self, path: Path, indices: Sequence[int] | None = None, samples: int = 801) -> _Profile | None:
        """The planar curvature kappa(theta) of ``path`` as a sampled profile (None without a_lat).

        The OCP writes the lateral-acceleration limit as ``s^2 kappa(theta) <= a_lat``, which
        stays well scaled where kappa = 0 (s_max infinite).
        """
        if self.lateral_acceleration is None or self.curvature_of != "path":
            return None
        th, kappa = _planar_curvature(path, indices, samples, spread=_SPREAD)
        return _profile("speed_limit.lateral_acceleration", (th, kappa), nonnegative=True)

    def limit(self, path: Path, theta: Any, indices: Sequence[int] | None = None) -> np.ndarray:
        """The smallest of the limits at NumPy theta."""
        th = np.asarray(theta, dtype=float)
        return np.min([p(th) for p in self.profiles(path, indices)], axis=0)


# -- the OCP terms --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class StageTerms:
    """What :func:`stage_terms` adds to a problem's stage: least-squares rows, a non-LS cost, rows <= 0."""

    residual: Any  # SX column: its squared norm is added to the stage cost
    cost: Any  # SX scalar added to the stage cost (not least squares: the progress reward)
    rows: Any  # SX column of constraint rows c(z, w) <= 0
    least_squares: bool  # True when cost is zero
    soft_rows: Any = None  # SX column of the soft corridor's rows h(z, w) <= 0 (None: none)

    @property
    def n_rows(self) -> int:
        """Number of constraint rows."""
        return int(self.rows.numel())


def check_problem(problem: Any) -> dict[str, Any]:
    """Check the corridor, speed and error-model fields of a problem; returns normalized values."""
    out: dict[str, Any] = {}
    if problem.error_model not in ERROR_MODELS:
        raise ConfigurationError(f"error_model: expected one of {list(ERROR_MODELS)}, got {problem.error_model!r}")
    needs_frame = problem.corridor is not None or problem.speed_limit is not None or problem.error_model == "contouring"
    if needs_frame:
        frame_components(problem.path, problem.projection_indices)
    if problem.corridor is not None:
        if not isinstance(problem.corridor, Corridor):
            raise ConfigurationError(f"corridor: expected an mpfc.Corridor, got {type(problem.corridor).__name__}")
        problem.corridor.check(problem.path)
    if problem.speed_limit is not None and not isinstance(problem.speed_limit, SpeedLimit):
        raise ConfigurationError(f"speed_limit: expected an mpfc.SpeedLimit, got {type(problem.speed_limit).__name__}")
    out["speed_weight"] = val.scalar("speed_weight", problem.speed_weight, nonnegative=True)
    out["progress_weight"] = val.scalar("progress_weight", problem.progress_weight, nonnegative=True)
    if problem.speed_reference is not None:
        out["speed_reference"] = _profile("speed_reference", problem.speed_reference, nonnegative=True)
        if out["speed_weight"] == 0:
            raise ConfigurationError("speed_weight: expected a positive weight with speed_reference, got 0")
    if problem.lag_weight is not None:
        if problem.error_model != "contouring":
            raise ConfigurationError("lag_weight: only with error_model = 'contouring'")
        out["lag_weight"] = val.scalar("lag_weight", problem.lag_weight, positive=True)
    return out


def design_values(problem: Any) -> dict[str, np.ndarray]:
    """The numbers of the corridor, speed and progress terms that enter the generated code as
    design parameters (see :mod:`mpfc.problem.parameters`): the weights, the constant corridor widths and
    speed limits, and the tables (``NAME.theta`` and ``NAME.values``: a table of the same size
    keeps the code). Widths and limits given as functions of theta stay in the code (structure)."""
    out: dict[str, np.ndarray] = {}
    ex = problem._extras
    if ex.get("speed_reference") is not None:
        out["speed_weight"] = np.array([ex["speed_weight"]])
    if ex.get("progress_weight", 0.0) > 0:
        out["progress_weight"] = np.array([ex["progress_weight"]])
    if "lag_weight" in ex:
        out["lag_weight"] = np.array([ex["lag_weight"]])
    if problem.corridor is not None:
        for side, prof in (("left", problem.corridor._left), ("right", problem.corridor._right)):
            if prof.constant is not None:
                out[f"corridor.{side}"] = np.array([prof.constant])
            _table_values(out, f"corridor.{side}", prof)
        if problem.corridor.soft is not None:  # a soft corridor's L1 weight (mpfc.problem.soft's slice name)
            out["soft.corridor"] = np.array([problem.corridor.soft])
    limit = problem.speed_limit
    if limit is not None:
        if limit._maximum is not None and limit._maximum.constant is not None:
            out["speed_limit.maximum"] = np.array([limit._maximum.constant])
        if limit._maximum is not None:
            _table_values(out, "speed_limit.maximum", limit._maximum)
        if limit.feed_rate is not None:
            out["speed_limit.feed_rate"] = np.array([limit.feed_rate])
        if limit.lateral_acceleration is not None:
            out["speed_limit.lateral_acceleration"] = np.array([limit.lateral_acceleration])
    return out


Rates = Callable[[Any, Any, Any, Any], tuple[Any, Any]]


def _baked_rates(problem: Any) -> Rates:
    def rates(x: Any, u: Any, theta: Any, v: Any) -> tuple[Any, Any]:
        return problem.model.f(x, u), problem.timing.g(theta, v)

    return rates


def contouring_error(problem: Any, x: Any, theta: Any, y: Any, sym: Mapping[str, Any] | None = None) -> Any:
    """The residual y with its two planar position rows replaced by (e_lat, e_lag) (contouring model).

    The lag row is scaled by sqrt(lag_weight / Q_jj) when ``lag_weight`` is given, so that
    its weight in y' Q y is ``lag_weight``. With the design-parameter symbols ``sym``, both
    are parameters (Q_jj = |F e_j|^2 of the slice ``Q_sqrt``).
    """
    i, j = frame_components(problem.path, problem.projection_indices)
    hx = problem.model.h(x)
    lat, lag = frame_expressions(problem.path, ca.vertcat(hx[i], hx[j]), theta, problem.projection_indices)
    if problem.lag_weight is not None:
        if sym is not None and "Q_sqrt" in sym and "lag_weight" in sym:
            s = sym["Q_sqrt"]
            n = y.numel()
            col = s[j] if s.numel() == n else ca.norm_2(ca.reshape(s, n, n)[:, j])
            lag = lag * ca.sqrt(sym["lag_weight"]) / col
        else:
            lag = lag * float(np.sqrt(problem.lag_weight / problem.Qm[j, j]))
    rows = [y[k] for k in range(y.numel())]
    rows[i], rows[j] = lat, lag
    return ca.vertcat(*rows)


def _path_speed(problem: Any, theta: Any, v: Any, thetadot: Any) -> Any:
    """theta' |r'(theta)| in the planar components (the virtual speed along the path)."""
    i, j = frame_components(problem.path, problem.projection_indices)
    d = problem.path.dr(theta)
    return thetadot * ca.sqrt(d[i] ** 2 + d[j] ** 2)


def _substep_points(problem: Any, x: Any, theta: Any, u: Any, v: Any, rates: Rates) -> list[tuple[Any, Any]]:
    """(x, theta) at the end of each RK4 substep of an interval from (x, theta) under (u, v)."""
    m = problem.model
    z = ca.vertcat(x, theta)

    def fz(zz: Any) -> Any:
        return ca.vertcat(*rates(zz[: m.nx], u, zz[m.nx], v))

    h = problem.dt / problem.substeps
    out = []
    for _ in range(problem.substeps):
        k1 = fz(z)
        k2 = fz(z + h / 2 * k1)
        k3 = fz(z + h / 2 * k2)
        k4 = fz(z + h * k3)
        z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append((z[: m.nx], z[m.nx]))
    return out


def interval_end(problem: Any, x: Any, theta: Any, u: Any, v: Any, rates: Rates) -> Any:
    """The state x at the end of an interval from (x, theta) under (u, v): the RK4 substeps'."""
    return _substep_points(problem, x, theta, u, v, rates)[-1][0]


def _table_values(out: dict[str, np.ndarray], name: str, prof: _Profile) -> None:
    """A table profile's grid and values as the slices ``NAME.theta`` and ``NAME.values``."""
    if prof.grid is not None and prof.values is not None:
        out[f"{name}.theta"] = np.asarray(prof.grid, dtype=float)
        out[f"{name}.values"] = np.asarray(prof.values, dtype=float)


def _value(sym: Mapping[str, Any], name: str, prof: _Profile, theta: Any) -> Any:
    """A profile at a CasADi theta: its design parameter if it has one, else its expression."""
    if name in sym:
        return sym[name]
    if f"{name}.values" in sym:  # a table: interpolated between its parameters
        return linear_table(theta, sym[f"{name}.theta"], sym[f"{name}.values"])
    return prof.expression(theta)


def _speed_rows(problem: Any, x: Any, theta: Any, u: Any, v: Any, rates: Rates, sym: Mapping[str, Any]) -> list[Any]:
    """|d/dt h(x)|^2 <= s_max^2 and theta' |r'| <= s_max at (x, theta) under (u, v), one pair per limit."""
    i, j = frame_components(problem.path, problem.projection_indices)
    xs = ca.SX.sym("xs", problem.model.nx)
    jac = ca.Function("dh", [xs], [ca.jacobian(problem.model.h(xs), xs)])(x)
    xdot, thetadot = rates(x, u, theta, v)
    pdot = ca.mtimes(jac, xdot)
    out_sq = pdot[i] ** 2 + pdot[j] ** 2
    virt = _path_speed(problem, theta, v, thetadot)
    rows = []
    limit = problem.speed_limit
    for prof in limit.profiles(problem.path, problem.projection_indices, curvature=False):
        s = _value(sym, prof.name, prof, theta)
        rows += [out_sq - s**2, virt - s]
    kappa = limit.curvature(problem.path, problem.projection_indices)
    a_lat = sym.get("speed_limit.lateral_acceleration", limit.lateral_acceleration)
    if kappa is not None:
        k = kappa.expression(theta)
        rows += [out_sq * k - a_lat, virt**2 * k - a_lat]
    if limit.curvature_of == "motion":  # the output's own lateral acceleration cross(p', p'') / |p'|
        us = ca.SX.sym("us", problem.model.nu)
        pd = ca.mtimes(ca.jacobian(problem.model.h(xs), xs), rates(xs, us, theta, v)[0])
        pdd = ca.mtimes(ca.jacobian(pd, xs), rates(xs, us, theta, v)[0])
        lat = (pd[i] * pdd[j] - pd[j] * pdd[i]) / ca.sqrt(pd[i] ** 2 + pd[j] ** 2 + _SPEED_FLOOR**2)
        a_motion = ca.substitute(lat, ca.vertcat(xs, us), ca.vertcat(x, u))  # (x, u): expressions of the stage
        rows += [a_motion - a_lat, -a_motion - a_lat]
    return rows


def stage_terms(problem: Any, x: Any, u: Any, theta: Any, v: Any, *, rates: Rates | None = None,
                sym: Mapping[str, Any] | None = None) -> StageTerms:
    """The corridor, speed and progress terms of a :class:`~mpfc.PathFollowingProblem` stage.

    ``rates(x, u, theta, v) -> (x', theta')`` is the augmented dynamics (default: the model's
    and the timing law's, values substituted); ``sym`` the design-parameter symbols of the
    values in :func:`design_values` (default: the values themselves, as constants). A soft
    corridor's rows come back apart (``soft_rows``), for the problem's soft group.
    """
    rates = _baked_rates(problem) if rates is None else rates
    sym = {} if sym is None else sym
    res: list[Any] = []
    rows: list[Any] = []
    soft_rows = None
    cost = ca.SX(0)
    ref = problem._extras.get("speed_reference")
    thetadot = rates(x, u, theta, v)[1]
    if ref is not None:
        w = ca.sqrt(sym["speed_weight"]) if "speed_weight" in sym else float(np.sqrt(problem._extras["speed_weight"]))
        res.append(w * (_path_speed(problem, theta, v, thetadot) - ref.expression(theta)))
    rho = problem._extras.get("progress_weight", 0.0)
    if rho > 0:
        cost = cost - sym.get("progress_weight", rho) * _path_speed(problem, theta, v, thetadot)
    if problem.corridor is not None or problem.speed_limit is not None:
        points = _substep_points(problem, x, theta, u, v, rates)
        xe, the = points[-1]
        i, j = frame_components(problem.path, problem.projection_indices)
        if problem.corridor is not None:  # at every substep's end: t_k + dt / substeps, ..., t_k + dt
            cor = problem.corridor
            corridor_rows = []
            for xs, ths in points:
                hx = problem.model.h(xs)
                lat, _ = frame_expressions(problem.path, ca.vertcat(hx[i], hx[j]), ths, problem.projection_indices)
                lo = -_value(sym, "corridor.right", cor._right, ths)
                hi = _value(sym, "corridor.left", cor._left, ths)
                corridor_rows += [lat - hi, lo - lat]
            if cor.soft is None:
                rows += corridor_rows
            else:  # a soft group of its own (mpfc.problem.soft), built by the problem
                soft_rows = ca.vertcat(*corridor_rows)
        if problem.speed_limit is not None:
            rows += _speed_rows(problem, xe, the, u, v, rates, sym)
            # at the interval's start too, the rows the interval's input changes (a speed input)
            start = _speed_rows(problem, x, theta, u, v, rates, sym)
            wsym = ca.vertcat(u, v)
            rows += [r for r in start if ca.depends_on(r, wsym)]
    return StageTerms(
        residual=ca.vertcat(*res) if res else ca.SX(0, 1),
        cost=cost,
        rows=ca.vertcat(*rows) if rows else ca.SX(0, 1),
        least_squares=rho == 0,
        soft_rows=soft_rows,
    )

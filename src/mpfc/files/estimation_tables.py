"""The ``[measurement]``, ``[disturbance]`` and ``[estimator]`` tables of a problem file.

Together they make the closed loop's :class:`~mpfc.estimation.Estimation` (``ProblemFile.estimation``):
what the plant's sensors report, where the prediction's constant disturbance enters and the
estimator's noise model. A file without ``[measurement]`` has none (the controller is given
the plant's state, as before); ``[disturbance]`` and ``[estimator]`` need ``[measurement]``::

    [measurement]
    states = ["x1", "x2"]          # or outputs = ["x1", "x2 + 0.1*x3"] (expressions of the states)
    noise = 0.002                  # standard deviation: one for all, or one per output

    [disturbance]
    kind = "input"                 # "input", "state" or "output"
    targets = ["u1", "u2"]         # default: every input / the measured states / every output

    [estimator]
    kind = "ekf"
    state_noise = 0.002            # per interval; see mpfc.estimation.EKFSettings for all keys
    disturbance_noise = 0.01

``kind = "mhe"`` (the moving-horizon estimator, with the same noise keys) also reads
``horizon`` (the window's model steps M, default 10), ``arrival`` (``"ekf"`` or ``"fixed"``),
``backend`` (``"riccati"`` or ``"ipopt"``) and the bounds ``state_lower``, ``state_upper``,
``disturbance_lower``, ``disturbance_upper`` (one number for every entry or one per entry;
a side not given is unbounded); see :class:`mpfc.estimation.MheSettings`.
"""

from __future__ import annotations

from typing import Any

import casadi as ca

from mpfc.errors import ConfigurationError
from mpfc.estimation import (
    DISTURBANCE_KINDS,
    ESTIMATOR_KINDS,
    DisturbanceModel,
    EKFSettings,
    Estimation,
    Measurement,
    MheSettings,
)
from mpfc.estimation.mhe import ARRIVAL_COSTS, MHE_BACKENDS
from mpfc.files import expressions as expr
from mpfc.files.tables import _Table, _type_name, _wrap
from mpfc.problem.model import Model
from mpfc.solvers.options import SolverOptions

__all__ = ["ESTIMATION_TABLES", "estimation"]

ESTIMATION_TABLES = ("measurement", "disturbance", "estimator")
"""The tables this module reads."""

_NOISE_KEYS = ("state_noise", "input_noise", "disturbance_noise", "measurement_noise", "initial_state_std", "initial_disturbance_std")
_MHE_KEYS = ("horizon", "arrival", "backend", "state_lower", "state_upper", "disturbance_lower", "disturbance_upper")


def estimation(top: _Table, model: Model) -> Estimation | None:
    """The :class:`~mpfc.estimation.Estimation` of the file's three tables (``None`` without ``[measurement]``)."""
    mt = top.optional_table("measurement", ("states", "outputs", "names", "noise"))
    dt_ = top.optional_table("disturbance", ("kind", "targets"))
    et = top.optional_table("estimator", ("kind", "compiled", "check", *_NOISE_KEYS, *_MHE_KEYS))
    if mt is None:
        extra = [t.key for t in (dt_, et) if t is not None]
        if extra:
            raise ConfigurationError(f"{extra[0]}: expected a [measurement] table with it (what the estimator "
                                     "measures), got none")
        return None
    measurement = _measurement(mt, model)
    disturbance = None
    if dt_ is not None:
        targets = dt_.raw("targets", None)
        if targets is not None and (not isinstance(targets, list) or not targets):
            raise ConfigurationError(f"disturbance.targets: expected a non-empty array of names, got "
                                     f"{_type_name(targets)} {targets!r}")
        kind = dt_.string("kind", "input", choices=DISTURBANCE_KINDS)
        disturbance = _wrap("disturbance", lambda: DisturbanceModel(kind, None if targets is None else tuple(targets)))
    kind, check, settings, mhe = "ekf", True, EKFSettings(), MheSettings()
    if et is not None:
        kind = et.string("kind", "ekf", choices=ESTIMATOR_KINDS)
        check = et.boolean("check", True)
        values = {k: _one_or_many(et, k) for k in _NOISE_KEYS if et.has(k)}
        settings = _wrap("estimator", lambda: EKFSettings(compiled=et.boolean("compiled", True), **values))
        mhe = _mhe_settings(et, kind)
    est = Estimation(measurement, disturbance, kind=kind, settings=settings, check=check, mhe=mhe)
    _wrap("disturbance", lambda: est.augmented(model))  # targets and names checked now, not at the first run
    return est


def _one_or_many(t: _Table, key: str) -> Any:
    """A number for every entry, or an array of one per entry (standard deviations)."""
    return t.numbers(key) if isinstance(t.raw(key), list) else t.number(key)


def _mhe_settings(et: _Table, kind: str) -> MheSettings:
    """The moving-horizon estimator's keys of ``[estimator]`` (refused with another kind)."""
    given = [k for k in _MHE_KEYS if et.has(k)]
    if kind != "mhe":
        if given:
            raise ConfigurationError(f"estimator.{given[0]}: expected it with kind = 'mhe' only, got kind {kind!r}")
        return MheSettings()

    def side(name: str, default: float) -> object:
        return _one_or_many(et, name) if et.has(name) else default

    solver = SolverOptions(backend=et.string("backend", "riccati", choices=MHE_BACKENDS),
                           compiled=et.boolean("compiled", True), max_iter=20, tol_du=1e-9)
    bounds = {name: (side(f"{what}_lower", -float("inf")), side(f"{what}_upper", float("inf")))
              for name, what in (("state_bounds", "state"), ("disturbance_bounds", "disturbance"))}
    return _wrap("estimator", lambda: MheSettings(horizon=et.integer("horizon", 10),
                                                  arrival=et.string("arrival", "ekf", choices=ARRIVAL_COSTS),
                                                  solver=solver, **bounds))


def _measurement(t: _Table, model: Model) -> Measurement:
    if t.has("states") == t.has("outputs"):
        raise ConfigurationError(f"measurement: expected one of the keys states or outputs, got "
                                 f"{'both' if t.has('states') else 'neither'}")
    noise = _one_or_many(t, "noise") if t.has("noise") else 0.0
    if t.has("states"):
        states = t.raw("states")
        if not isinstance(states, list) or not all(isinstance(s, str) for s in states):
            raise ConfigurationError(f"measurement.states: expected an array of state names, got "
                                     f"{_type_name(states)} {states!r}")
        return _wrap("measurement", lambda: Measurement.of_states(model, states, noise=noise))
    xs = [ca.SX.sym(n) for n in model.state_names]
    y = expr.parse_vector(t.raw("outputs"), {**t.consts, **dict(zip(model.state_names, xs, strict=True))},
                          name="measurement.outputs")
    fn = ca.Function("mpfc_measurement", [ca.vertcat(*xs)], [y], ["x"], ["y"])
    names = t.raw("names", None)
    if names is not None and (not isinstance(names, list) or not all(isinstance(s, str) for s in names)):
        raise ConfigurationError(f"measurement.names: expected an array of names, got {_type_name(names)} {names!r}")
    labels = tuple(names) if names is not None else tuple(f"y{i + 1}" for i in range(int(y.numel())))
    return _wrap("measurement", lambda: Measurement(fn, labels, noise))

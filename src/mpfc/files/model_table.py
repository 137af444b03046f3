"""The ``[model]`` table of a problem file (and of its ``[plant]``): a catalogue model or one written as expressions.

::

    [model]  catalogue = "unicycle" | "bicycle" | ..., params? = {...}   (the factories of mpfc.models)
             or states = [...], inputs = [...], dynamics = ["expr", ...]   (one expression per state)
             or urdf = "arm.urdf" | "erd:NAME", base, tool, kind? = "kinematic" | "dynamic", joints?,
                acceleration_limits? (required by the kinematic kind), tool_offset?, orientation? = "rotation",
                posture?, limit_margin?   (mpfc.models.from_urdf; a relative file is read beside the problem file)
             all: output? = ["expr", ...], constraints? = ["c_i(x, u)", ...] (each <= 0),
                   state_lower?, state_upper?, input_lower?, input_upper?, name?

Expressions go through :mod:`mpfc.files.expressions`, in the file's ``[parameters]`` and
the model's state and input names.
"""

from __future__ import annotations

import dataclasses
import inspect
from collections.abc import Callable
from pathlib import Path as FilePath
from typing import Any

import casadi as ca

from mpfc.errors import ConfigurationError
from mpfc.files import expressions as expr
from mpfc.files.tables import _number, _numbers, _Table, _type_name, _wrap
from mpfc.problem.model import Model

__all__ = ["MODEL_KEYS", "URDF_KEYS", "catalogue", "model"]

#: The keys of a ``[model]`` table made from a URDF (besides ``name`` and the bounds).
URDF_KEYS = ("urdf", "base", "tool", "kind", "joints", "acceleration_limits", "tool_offset", "orientation", "posture",
             "limit_margin")
#: The keys of a ``[model]`` table.
MODEL_KEYS = ("catalogue", "params", "states", "inputs", "dynamics", "output", "constraints",
              "state_lower", "state_upper", "input_lower", "input_upper", "name", *URDF_KEYS)


def catalogue() -> dict[str, Callable[..., Model]]:
    """The models ``[model] catalogue = NAME`` accepts: the factories of :mod:`mpfc.models` by name."""
    from mpfc import models

    return {name: getattr(models, name) for name in models.CATALOGUE}


def model(t: _Table, base: FilePath | None = None) -> Model:
    """The model of the ``[model]`` table ``t``: its catalogue model, its URDF or its expressions, then its output,
    constraints and bounds; ``base`` is where a relative ``urdf`` file is read from."""
    if t.has("urdf"):
        m = _urdf_model(t, FilePath(".") if base is None else base)
    else:
        for k in URDF_KEYS:
            if t.has(k):
                raise ConfigurationError(f"{t.k(k)}: only for a model made from a URDF (give model.urdf)")
        m = _catalogue_model(t) if t.has("catalogue") else _expression_model(t)
    changes = _changes(t, m)
    if changes:
        m = _wrap("model", lambda: dataclasses.replace(m, **changes))
    return m


def _catalogue_model(t: _Table) -> Model:
    for k in ("states", "inputs", "dynamics"):
        if t.has(k):
            raise ConfigurationError(f"{t.k(k)}: not allowed together with model.catalogue (a catalogue model has its own)")
    factories = catalogue()
    which = t.string("catalogue", choices=tuple(factories))
    factory = factories[which]
    params = t.raw("params", {})
    if not isinstance(params, dict):
        raise ConfigurationError(f"model.params: expected a table, got {_type_name(params)} {params!r}")
    accepted = [p for p in inspect.signature(factory).parameters]
    kwargs: dict[str, Any] = {}
    for k, v in params.items():
        if k not in accepted:
            raise ConfigurationError(f"model.params.{k}: unknown parameter of {which} (allowed: {', '.join(accepted)})")
        if isinstance(v, int) and not isinstance(v, bool):
            kwargs[k] = v  # an integer stays one (double_integrator's axes)
        else:
            kwargs[k] = _numbers(f"model.params.{k}", v, None, t.consts) if isinstance(v, list) else _number(f"model.params.{k}", v, t.consts)
    m = _wrap("model.params", lambda: factory(**kwargs))
    if t.has("name"):
        m = dataclasses.replace(m, name=t.string("name"))
    return m


def _urdf_model(t: _Table, base: FilePath) -> Model:
    from mpfc.models.urdf import from_urdf

    for k in ("catalogue", "params", "states", "inputs", "dynamics"):
        if t.has(k):
            raise ConfigurationError(f"{t.k(k)}: not allowed together with model.urdf (a URDF gives the model)")
    urdf = t.string("urdf")
    if not urdf.startswith("erd:") and not FilePath(urdf).is_absolute():
        urdf = str(base / urdf)
    joints = t.raw("joints", None)
    if joints is not None and (not isinstance(joints, list) or not all(isinstance(j, str) for j in joints)):
        raise ConfigurationError(f"model.joints: expected an array of joint names, got {joints!r}")
    acc = t.raw("acceleration_limits", None)
    if acc is not None:
        acc = _numbers("model.acceleration_limits", acc, None, t.consts) if isinstance(acc, list) else \
            _number("model.acceleration_limits", acc, t.consts)
    vectors: dict[str, Any] = {k: None if not t.has(k) else _numbers(t.k(k), t.raw(k), None, t.consts)
                               for k in ("tool_offset", "posture")}
    return _wrap("model", lambda: from_urdf(
        urdf, base=t.string("base"), tool=t.string("tool"), kind=t.string("kind", "kinematic"), joints=joints,
        acceleration_limits=acc, orientation=t.string("orientation", None), limit_margin=t.number("limit_margin", 0.0),
        name=t.string("name", None), **vectors))


def _expression_model(t: _Table) -> Model:
    hint = "give model.catalogue, or model.states, model.inputs and model.dynamics"
    states = _names(t, "states", hint)
    inputs = _names(t, "inputs", hint)
    clash = set(states) & set(inputs)
    if clash:
        raise ConfigurationError(f"model.inputs: names also used as states: {sorted(clash)}")
    xs = [ca.SX.sym(n) for n in states]
    us = [ca.SX.sym(n) for n in inputs]
    env = {**t.consts, **dict(zip(states, xs, strict=True)), **dict(zip(inputs, us, strict=True))}
    f = expr.parse_vector(t.raw("dynamics", hint=hint), env, name="model.dynamics", size=len(states))
    x, u = ca.vertcat(*xs), ca.vertcat(*us)
    return _wrap("model", lambda: Model(dynamics=ca.Function("f", [x, u], [f]), states=states, inputs=inputs,
                                        name=t.string("name", "model")))


def _changes(t: _Table, m: Model) -> dict[str, Any]:
    """The table's output, constraints and bounds, as changes of ``m`` (``dataclasses.replace`` keywords)."""
    changes: dict[str, Any] = {}
    names_x = m.state_names
    xs = [ca.SX.sym(n) for n in names_x]
    us = [ca.SX.sym(n) for n in m.input_names]
    x, u = ca.vertcat(*xs), ca.vertcat(*us)
    env_x = {**t.consts, **dict(zip(names_x, xs, strict=True))}
    if t.has("output"):
        h = expr.parse_vector(t.raw("output"), env_x, name="model.output")
        changes["output"] = ca.Function("h", [x], [h])
    if t.has("constraints"):
        env_xu = {**env_x, **dict(zip(m.input_names, us, strict=True))}
        c = expr.parse_vector(t.raw("constraints"), env_xu, name="model.constraints")
        changes["constraints"] = ca.Function("c", [x, u], [c])
    for side, n, lo_attr, hi_attr in (("state", m.nx, "x_lb", "x_ub"), ("input", m.nu, "u_lb", "u_ub")):
        if t.has(f"{side}_lower") or t.has(f"{side}_upper"):
            what = f"one per {side}: " + ", ".join(names_x if side == "state" else m.input_names)
            lo = t.numbers(f"{side}_lower", n, None, what)
            hi = t.numbers(f"{side}_upper", n, None, what)
            lo = getattr(m, lo_attr) if lo is None else lo
            hi = getattr(m, hi_attr) if hi is None else hi
            changes[f"{side}_bounds"] = (lo.tolist(), hi.tolist())
    return changes


def _names(t: _Table, key: str, hint: str) -> tuple[str, ...]:
    v = t.raw(key, hint=hint)
    if not isinstance(v, list) or not v or not all(isinstance(s, str) and s.isidentifier() for s in v):
        raise ConfigurationError(f"{t.k(key)}: expected a non-empty array of identifier strings, got {v!r}")
    reserved = set(expr.FUNCTIONS) | set(expr.CONSTANTS) | set(t.consts)
    bad = [s for s in v if s in reserved or s.startswith("__")]
    if bad:
        raise ConfigurationError(f"{t.k(key)}: names clash with functions, constants or parameters: {bad}")
    if len(set(v)) != len(v):
        raise ConfigurationError(f"{t.k(key)}: names must be unique, got {v}")
    return tuple(v)

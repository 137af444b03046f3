"""Whether a change of a problem needs new code: :meth:`Controller.update <mpfc.Controller.update>`'s test.

A controller compiles its problem once; a change of weights, references or bound values only
changes the numbers its code reads (the design parameters, :mod:`mpfc.problem.parameters`).
A change of structure — a bound that becomes infinite, a path of another kind, a weight of
another shape, another horizon — needs the problem transcribed and built again. The test
compares what decides the generated code: the layout of the design parameters, which bounds
are finite, the horizon and sampling, and (for fields that can change structure) the OCP's
functions serialized.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from mpfc.errors import ConfigurationError
from mpfc.ocp.transcription import Transcription
from mpfc.problem.model import replace_model
from mpfc.problem.parameters import ParameterLayout
from mpfc.problem.problems import OCP, PathFollowingProblem, TrackingProblem

__all__ = ["VALUE_FIELDS", "code_of", "changed_problem", "same_code"]

VALUE_FIELDS = frozenset({"Q", "R", "terminal_weight", "u_ref", "v_ref", "terminal_level", "constraint_limits",
                          "schedule", "soft"})
"""The problem's fields whose changes are values only: the layout of the design parameters
(compared) is all their structure."""

MODEL_FIELDS = ("state_bounds", "input_bounds", "parameters")
"""The changes :meth:`Controller.update <mpfc.Controller.update>` applies to the problem's model."""


def code_of(ocp: OCP) -> tuple[str, ...]:
    """The parametric OCP's functions, serialized: equal means the same generated code."""
    fns = (ocp.fz, ocp.L, ocp.E, ocp.c, ocp.ce, ocp.Ls, ocp.Es, *(g.fn for g in ocp.soft))
    return tuple("" if f is None else f.serialize() for f in fns)


def _finite_bounds(p: PathFollowingProblem | TrackingProblem) -> tuple[bytes, ...]:
    m = p.model
    return tuple(np.isfinite(a).tobytes() for a in (m.x_lb, m.x_ub, m.u_lb, m.u_ub))


def changed_problem(p: Any, changes: dict[str, Any]) -> Any:
    """``p`` with ``changes`` (its fields, and the model's :data:`MODEL_FIELDS`, which are taken
    out of ``changes`` and replaced by ``model``), checked like a new problem."""
    model_changes = {k: changes.pop(k) for k in MODEL_FIELDS if k in changes}
    if model_changes:
        m = p.model
        if "parameters" in model_changes:
            new_params = model_changes.pop("parameters")
            if not isinstance(new_params, Mapping):
                raise ConfigurationError(f"parameters: expected a mapping of names to numbers, got {new_params!r}")
            m = m.with_parameters(**new_params)
        if model_changes:
            m = replace_model(m, **model_changes)
        changes["model"] = m
    return p.replace(**changes)


def same_code(old: Any, new: Any, tr: Transcription, code: tuple[str, ...], changed: set[str]) -> bool:
    """Whether ``new`` (``old`` with the fields ``changed``) runs on the code built for ``old``
    (its transcription ``tr`` and :func:`code_of` ``code``)."""
    same = ParameterLayout.of(new.design_values()) == tr.design and (
        new.model is old.model or _finite_bounds(new) == _finite_bounds(old))
    same = same and (new.horizon, new.dt, new.substeps) == (old.horizon, old.dt, old.substeps)
    if same and not changed <= VALUE_FIELDS:
        same = code_of(new.ocp(parametric=True)) == code
    return same

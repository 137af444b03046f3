""":class:`~mpfc.PathFollowingProblem`'s fields grouped by concern: read-only views of one problem.

A path-following problem is built from flat keywords (``Q=..., terminal_level=...,
corridor=...``), as the problem file's ``[path_following]`` table writes them and as
``problem.replace(Q=...)`` changes them. Reading a problem is easier by concern, so each
concern has a small frozen record, built on demand from the problem's checked values:

- :class:`Discretization` (``problem.discretization``): horizon, sampling time, RK4 steps,
- :class:`StageCost` (``problem.cost``): the weights and references of F, or the user's F,
  and the speed and progress terms,
- :class:`TerminalIngredients` (``problem.terminal``): E, the terminal region and the
  terminal constraints of Theorem 1,
- :class:`Constraints` (``problem.constraints``): soft constraints, constraint limits,
  corridor and speed limit,
- :class:`ErrorMeasure` (``problem.error_measure``): which path components are compared and
  how (the projection (8a) or the contouring errors).

Each record's ``SOURCES`` names the problem field behind each of its own; every field of
the problem but ``model``, ``path``, ``timing`` and ``validate`` is in exactly one record.
Matrices and vectors are the checked arrays (``StageCost.Q`` is the full matrix even where
the problem was given its diagonal).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, TypeVar

import numpy as np

from mpfc.problem.soft import SoftConstraints

if TYPE_CHECKING:
    from mpfc.problem.problems import PathFollowingProblem

__all__ = ["Discretization", "StageCost", "TerminalIngredients", "Constraints", "ErrorMeasure", "CONCERNS"]

#: The problem's fields whose checked value is stored under another attribute (the arrays of their given values).
CHECKED = {"Q": "Qm", "R": "Rm", "terminal_weight": "Pm", "u_ref": "u_refv", "constraint_limits": "constraint_limitsv"}

_V = TypeVar("_V", bound="_View")


class _View:
    SOURCES: ClassVar[Mapping[str, str]]

    @classmethod
    def of(cls: type[_V], problem: PathFollowingProblem) -> _V:
        """The record of ``problem``'s values (checked arrays where the problem keeps them)."""
        return cls(**{name: getattr(problem, CHECKED.get(src, src)) for name, src in cls.SOURCES.items()})


@dataclass(frozen=True, eq=False)
class Discretization(_View):
    """How the prediction is discretized: ``horizon`` intervals of ``dt`` seconds, ``substeps`` RK4 steps each."""

    SOURCES: ClassVar[Mapping[str, str]] = {"horizon": "horizon", "dt": "dt", "substeps": "substeps"}

    horizon: int
    dt: float
    substeps: int


@dataclass(frozen=True, eq=False)
class StageCost(_View):
    """The stage cost F: the quadratic default's weights and references (or the user's F) and the speed terms.

    Attributes
    ----------
    Q
        (ny+1) x (ny+1) weight of y = (h(x) - r(theta), theta - theta_end).
    R
        (nu+1) x (nu+1) weight of w = (u - u_ref, v - v_ref).
    u_ref, v_ref
        The input references (nu-vector, number).
    function
        The user's F(x, u, theta, v) replacing the quadratic default, or ``None``.
    speed_reference, speed_weight
        The desired path speed s_ref(theta) and the weight of ``(theta' |r'| - s_ref)^2``.
    progress_weight
        Weight of the progress reward ``-progress_weight * theta' |r'|`` (0: none).
    """

    SOURCES: ClassVar[Mapping[str, str]] = {
        "Q": "Q", "R": "R", "u_ref": "u_ref", "v_ref": "v_ref", "function": "stage_cost",
        "speed_reference": "speed_reference", "speed_weight": "speed_weight", "progress_weight": "progress_weight",
    }

    Q: np.ndarray
    R: np.ndarray
    u_ref: np.ndarray
    v_ref: float
    function: Callable[[Any, Any, Any, Any], Any] | None
    speed_reference: Any
    speed_weight: float
    progress_weight: float


@dataclass(frozen=True, eq=False)
class TerminalIngredients(_View):
    """The terminal penalty E and the terminal region of Theorem 1, and the constraints on the horizon's end.

    Attributes
    ----------
    weight
        (ny+1) x (ny+1) weight P of the default penalty E = y' P y.
    cost
        The user's E(x, theta) replacing the default, or ``None``.
    level
        The level alpha of the region {E <= alpha}, or ``None``.
    constraint
        The user's region {e(x, theta) <= 0}, or ``None``.
    on_path
        Whether h(x_N) = r(theta_N) is required.
    braking
        The braking ratio of the end's braking set (chains of integrators), or ``None``.
    """

    SOURCES: ClassVar[Mapping[str, str]] = {
        "weight": "terminal_weight", "cost": "terminal_cost", "level": "terminal_level",
        "constraint": "terminal_constraint", "on_path": "terminal_on_path", "braking": "terminal_braking",
    }

    weight: np.ndarray
    cost: Callable[[Any, Any], Any] | None
    level: float | None
    constraint: Callable[[Any, Any], Any] | None
    on_path: bool
    braking: float | None


@dataclass(frozen=True, eq=False)
class Constraints(_View):
    """What bounds the motion beyond the model's own bounds, and which constraints are soft.

    Attributes
    ----------
    soft
        The soft groups' weights (:class:`~mpfc.SoftConstraints`), or ``None``: all hard.
    limits
        The upper limits l of the model's constraints c(x, u) <= l, one per row.
    corridor
        The :class:`~mpfc.Corridor` of the lateral error, or ``None``.
    speed_limit
        The :class:`~mpfc.SpeedLimit`, or ``None``.
    """

    SOURCES: ClassVar[Mapping[str, str]] = {
        "soft": "soft", "limits": "constraint_limits", "corridor": "corridor", "speed_limit": "speed_limit",
    }

    soft: SoftConstraints | None
    limits: np.ndarray
    corridor: Any
    speed_limit: Any


@dataclass(frozen=True, eq=False)
class ErrorMeasure(_View):
    """How the error to the path is measured.

    Attributes
    ----------
    projection_indices
        The path components compared by the projection (8a) and the path error.
    model
        ``"projection"`` (the paper) or ``"contouring"`` (lateral and lag errors at a free theta).
    lag_weight
        Contouring only: the weight of the lag error, or ``None`` (Q's entry).
    """

    SOURCES: ClassVar[Mapping[str, str]] = {
        "projection_indices": "projection_indices", "model": "error_model", "lag_weight": "lag_weight",
    }

    projection_indices: tuple[int, ...]
    model: str
    lag_weight: float | None


#: Each view's property name on :class:`~mpfc.PathFollowingProblem` -> its record class.
CONCERNS: dict[str, type[_View]] = {
    "discretization": Discretization, "cost": StageCost, "terminal": TerminalIngredients,
    "constraints": Constraints, "error_measure": ErrorMeasure,
}


"""Soft constraints: an exact L1 penalty on slack variables, one weight per group.

A group is a vector of rows ``h(z) <= 0`` (a *state* group, imposed at stages 1..N) or
``h(z, w) <= 0`` (imposed at stages 0..N-1), on the OCP's augmented state z = (x, theta) and
input w. :class:`~mpfc.ocp.transcription.MultipleShooting` gives each row at each stage a slack
``s >= 0``, imposes ``h - s <= 0`` and adds ``weight * sum(s)`` to the cost. The penalty is
*exact*: where the hard problem is feasible and ``weight`` exceeds the largest multiplier of
the group's rows, the soft problem has the same solution (slacks 0); where it is not (a start
outside the state bounds), the solver returns the least violation it can reach and the slack
tells how much. The slack of each step is recorded (``ControlStep.slack``,
``SimulationResult.slack``).

The problems build their groups from :class:`SoftConstraints`: ``state_bounds`` (the
model's finite state bounds; theta's bounds stay hard) and ``constraints`` (the model's
``c(x, u) <= 0``). Other features (e.g. corridors) add their own :class:`SoftGroup`.
IPOPT takes the slacks as NLP variables; ``riccati`` and ``rti`` (and the exported C package)
inside their Riccati interior point (:mod:`mpfc.solvers.riccati_qp`: each soft row's slack is
eliminated in its stage, so the recursion keeps its size); the other back-ends refuse a
problem with soft groups by name. The weight must exceed the rows' multipliers for the
penalty to be exact: :func:`mpfc.control.soft_weight.suggest_soft_weights` measures them.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from mpfc import _validate as val
from mpfc.errors import ConfigurationError

__all__ = ["SoftConstraints", "SoftGroup"]


@dataclass(frozen=True)
class SoftConstraints:
    """Which constraints of a problem are soft, and their L1 weights (``None``: hard).

    Parameters
    ----------
    state_bounds
        Weight of the slacks of the model's finite state bounds (per unit of violation,
        per stage).
    constraints
        Weight of the slacks of the model's general constraints ``c(x, u) <= 0``.
    """

    state_bounds: float | None = None
    constraints: float | None = None

    def __post_init__(self) -> None:
        for name in ("state_bounds", "constraints"):
            w = getattr(self, name)
            if w is not None:
                object.__setattr__(self, name, val.scalar(name, w, positive=True))


@dataclass(frozen=True, eq=False)
class SoftGroup:
    """One group of soft rows ``h <= 0`` with one L1 weight.

    Attributes
    ----------
    name
        The group's name (``"state_bounds"``, ``"constraints"``, ...), the key of its slack.
    fn
        ``h(z)`` for a state group, ``h(z, w)`` otherwise: a CasADi function with one column output.
    weight
        L1 weight per unit of slack.
    state_only
        True: ``fn`` takes z only and the rows hold at stages 1..N; False: at stages 0..N-1.
    parametric
        True: ``fn`` takes the design parameters d as its last input (a parametric OCP, see
        :mod:`mpfc.problem.parameters`), and the weight is the slice ``soft.NAME`` of d when there is one.
    """

    name: str
    fn: ca.Function
    weight: float
    state_only: bool
    parametric: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise ConfigurationError(f"name: expected an identifier, got {self.name!r}")
        object.__setattr__(self, "weight", val.scalar(f"{self.name}.weight", self.weight, positive=True))
        args = ["z"] if self.state_only else ["z", "w"]
        if self.parametric:
            args.append("d")
        if not isinstance(self.fn, ca.Function) or self.fn.n_in() != len(args):
            raise ConfigurationError(f"{self.name}.fn: expected a CasADi Function of ({', '.join(args)}), got {self.fn!r}")

    @property
    def rows(self) -> int:
        """Number of rows of h."""
        return int(self.fn.size1_out(0))

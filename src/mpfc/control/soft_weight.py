"""The default L1 weights of soft constraints: a factor over the hard problem's multipliers.

An L1 penalty ``w * s`` on the slacks of rows ``h - s <= 0`` is *exact*: where the hard problem
is feasible and ``w`` exceeds the largest multiplier of the rows, the soft problem's solution
is the hard one's and every slack is 0 (:mod:`mpfc.problem.soft`). The multipliers depend on the
problem's scaling (the two-link arm's path weight 1e6 gives state-bound multipliers in the
thousands), and they grow with the start (the xy table's largest is 2.65 at rest on the path
and over 1e4 from a start moving at half its speed bound), so no one number fits every problem
or every start. The rule: solve the problem from the nominal start and the starts it must
take exactly (those where the hard problem is feasible: R2's near starts, the corners of the
operating region) with every soft group at a probe weight far above any multiplier
(``probe``, 1e6 by default: the slacks are then 0 and the rows' multipliers are the hard
problem's), and take ``factor`` (10) times each group's largest multiplier, at least ``floor``.
A group none of whose rows binds at any of the starts (the arm's joint-rate bounds near the
path) has multipliers 0 there, which say nothing of the weight its rows need once they bind:
it gets ``factor`` times the largest costate instead (the dynamics rows' multiplier, what a unit
change of a state is worth, the scale a state row's multiplier takes when it binds). The factor
leaves room for starts between the measured ones.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from mpfc import _validate as val
from mpfc.errors import ConfigurationError
from mpfc.problem.soft import SoftConstraints

__all__ = ["DEFAULT_FACTOR", "PROBE_WEIGHT", "suggest_soft_weights"]

DEFAULT_FACTOR = 10.0
"""The factor over the largest multiplier of the hard problem at the nominal solve."""
PROBE_WEIGHT = 1e6
"""The weight of the nominal solve (above the multipliers of every shipped example by 100x or more)."""
PROBE_SLACK = 1e-6  # a slack above this at the probe weight: the hard problem is not feasible from x0
BINDS = 1e-6  # a group's rows bind at some start when their largest multiplier exceeds this times the largest costate


def _probe(problem: Any, weight: float) -> Any:
    """``problem`` with each of its soft groups at ``weight``."""
    soft, corridor = problem.soft, problem.corridor
    changes: dict[str, Any] = {}
    if soft is not None:
        changes["soft"] = SoftConstraints(
            state_bounds=None if soft.state_bounds is None else weight,
            constraints=None if soft.constraints is None else weight)
    if corridor is not None and corridor.soft is not None:
        changes["corridor"] = dataclasses.replace(corridor, soft=weight)
    return dataclasses.replace(problem, **changes)


def suggest_soft_weights(problem: Any, starts: Any, *, factor: float = DEFAULT_FACTOR, probe: float = PROBE_WEIGHT,
                         floor: float = 1.0, skip_infeasible: bool = False) -> dict[str, float]:
    """The L1 weight of each soft group of ``problem``: ``factor`` times its rows' largest multiplier
    (the largest costate where none of its rows binds at any of the starts).

    The multipliers are IPOPT's at the solves from ``starts`` (one start, or a sequence of them:
    the nominal start and the starts the controller must take the hard solution from, where the
    hard problem is feasible) with every soft group at the weight ``probe``; the largest over
    the starts counts. Returns group name -> weight (``"state_bounds"``, ``"terminal_braking"``,
    ``"constraints"``, ``"corridor"``); ``SoftConstraints(state_bounds=w["state_bounds"])`` and
    ``Corridor(..., soft=w["corridor"])`` use them. Raises :class:`~mpfc.ConfigurationError`
    for a problem without soft groups, or a start from which the slacks at the probe weight are
    not 0 (the hard problem is infeasible there: its multipliers say nothing), unless
    ``skip_infeasible`` (then such starts are left out; at least one must remain).
    """
    from mpfc.control.controller import Controller
    from mpfc.solvers import SolverOptions

    factor = val.scalar("factor", factor, positive=True)
    probe = val.scalar("probe", probe, positive=True)
    floor = val.scalar("floor", floor, positive=True)
    if problem.soft is None and (problem.corridor is None or problem.corridor.soft is None):
        raise ConfigurationError("problem: expected soft constraints (problem.soft or a soft corridor), got none")
    nx = problem.model.nx
    arr = np.asarray(starts, dtype=float)
    xs = [val.vector("starts", arr, nx)] if arr.ndim == 1 else [val.vector(f"starts[{i}]", x, nx)
                                                                for i, x in enumerate(arr)]
    ctl = Controller(_probe(problem, probe), options=SolverOptions(backend="ipopt"))  # IPOPT's multipliers, as measured
    tr = ctl.transcription
    largest = {name: 0.0 for name, _ in tr.soft_row_index}
    used, costate = 0, 0.0
    for i, x in enumerate(xs):
        theta = ctl.initial_theta(x, 0.0)
        out = ctl.backend.solve_first(ctl._initial_guess(x, theta), ctl._parameters(x, theta, 0.0))
        if not out.status.ok and skip_infeasible:
            continue
        if not out.status.ok:
            raise ConfigurationError(f"starts[{i}]: expected a start the probe solve converges from, got status "
                                     f"{out.status.value}")
        over = {n: float(s.max()) for n, s in tr.slacks(out.x).items() if s.size and s.max() > PROBE_SLACK}
        if over and skip_infeasible:
            continue
        if over:
            raise ConfigurationError(f"starts[{i}]: expected a start where the hard problem is feasible (slacks 0 at "
                                     f"weight {probe:g}), got slacks {over}")
        lam = np.abs(np.asarray(out.lam_g, dtype=float))
        used += 1
        # the costates (the dynamics rows' multipliers): what a unit change of a state is worth,
        # the scale of a state row's multiplier once it binds (0 where no probed start makes it bind)
        costate = max(costate, float(np.max(lam[tr.g_dyn_index[1:].ravel()], initial=0.0)))
        for name, rows in tr.soft_row_index:
            largest[name] = max(largest[name], float(np.max(lam[rows], initial=0.0)))
    if not used:
        raise ConfigurationError(f"starts: expected at least one start where the hard problem is feasible, got none of {len(xs)}")
    # IPOPT's multiplier of a row that does not bind is ~mu / slack (1e-9), not 0
    binds = {name: m > BINDS * costate for name, m in largest.items()}
    return {name: max(factor * (m if binds[name] else costate), floor) for name, m in largest.items()}

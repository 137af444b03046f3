"""Braking sets and a braking stop for models made of bounded chains of integrators.

A *chain* is a run of states ``s_1' = s_2, ..., s_n' = u_k``: the two-link arm's joints
(angle, rate; acceleration input) and the xy table's axes (position, velocity,
acceleration; jerk input). Its last two states form a double integrator ``p' = r, r' = u``
with ``p`` bounded (the arm's angle, the table's velocity) and ``u`` bounded. Such a state
can be kept inside ``p``'s bounds only while the braking distance fits::

    p + max(r, 0)^2 / (2 b_lo) <= p_ub   and   p_lb <= p - max(-r, 0)^2 / (2 b_hi)

with ``b_lo = -u_lb`` and ``b_hi = u_ub`` the braking inputs. This set is the viability
kernel of the continuous double integrator, and it is control invariant for the sampled one
as well: full braking keeps ``p + r^2 / (2 b)`` constant, exactly, at every sample.

**Why a terminal constraint.** A controller whose horizon is shorter than the braking time
(the arm: 1.5 s against 2 s from the rate bound) can drive the state out of this set while
every stage of its plan is inside the bounds; from there no input keeps the bounds, and the
problem stays infeasible. Constraining the end of the horizon to the set makes the problem
recursively feasible: the shifted plan, extended by one braking step, is feasible again.

**Why a ratio below 1.** The set's boundary is invariant only under exact full braking: a
state just outside it (a real-time iteration's linearization, a model error) cannot return
while ``r > 0``. :func:`braking_rows` therefore assumes a fraction ``ratio`` of the braking
input (:data:`DEFAULT_RATIO`): under full braking ``p + r^2 / (2 ratio b)`` then *decreases*,
by ``(1/ratio - 1)`` times the distance travelled, so a plan can return into the set from a
state slightly outside it. The price is a longer assumed braking distance (by
``1/ratio``) near full speed.

:class:`BrakingStop` is the matching safe input of the failure policy (:mod:`mpfc.control.policy`):
it brings every chain to rest (all states but the first at 0) as fast as its input bound
allows, where the default safe input (the input nearest zero) would hold the chain's last
state and let, e.g., the table run away at constant acceleration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from mpfc.errors import ConfigurationError
from mpfc.problem.model import Model

__all__ = ["IntegratorChain", "integrator_chains", "braking_rows", "BrakingStop", "DEFAULT_RATIO", "SMOOTHING"]

#: The fraction of the braking input the terminal braking set assumes (see the module's text).
DEFAULT_RATIO = 0.8


@dataclass(frozen=True)
class IntegratorChain:
    """A chain of integrators ``x[states[0]]' = x[states[1]], ..., x[states[-1]]' = u[input]``.

    Attributes
    ----------
    states
        The chain's state indices, from the integrated end (e.g. the position) to the state
        the input drives.
    input
        The index of the input that drives the last state.
    """

    states: tuple[int, ...]
    input: int


def _exact_variable(expr: ca.SX, xu: ca.SX) -> int | None:
    """The index of the variable of ``xu`` that ``expr`` is exactly (a unit Jacobian, no
    offset), or None."""
    jac = ca.jacobian(expr, xu)
    if ca.depends_on(jac, xu):
        return None
    row = np.asarray(ca.evalf(jac), dtype=float).ravel()
    hits = np.nonzero(row)[0]
    if hits.size != 1 or row[hits[0]] != 1.0:
        return None
    if float(ca.evalf(ca.substitute(expr, xu, ca.DM.zeros(xu.numel())))) != 0.0:
        return None
    return int(hits[0])


def integrator_chains(model: Model) -> tuple[IntegratorChain, ...]:
    """The model's chains of integrators of length >= 2 ending in an input, one per input found.

    A state counts as ``x_i' = x_j`` (or ``= u_k``) only when its derivative is exactly that
    variable (a unit Jacobian and no offset, checked on the model's symbolic dynamics).
    """
    if not isinstance(model, Model):
        raise ConfigurationError(f"model: expected an mpfc.Model, got {type(model).__name__}")
    n, m = model.nx, model.nu
    x, u = ca.SX.sym("x", n), ca.SX.sym("u", m)
    xu = ca.vertcat(x, u)
    f = model.f(x, u)
    # parent[j] = i when x_i' = x_j; driven[k] = j when x_j' = u_k
    parent: dict[int, int] = {}
    driven: dict[int, int] = {}
    for i in range(n):
        j = _exact_variable(f[i], xu)
        if j is None or j == i:
            continue
        if j < n:
            parent.setdefault(j, i)
        else:
            driven.setdefault(j - n, i)
    chains = []
    for k in sorted(driven):
        states = [driven[k]]
        while states[0] in parent and parent[states[0]] not in states:
            states.insert(0, parent[states[0]])
        if len(states) >= 2:
            chains.append(IntegratorChain(tuple(states), k))
    return tuple(chains)


#: Width of the smoothed positive part in :func:`braking_rows`, as a fraction of the rate's bound
#: (or, for an unbounded rate, of the braking input times one second).
SMOOTHING = 0.05


def _positive(r: ca.SX, eps: float) -> ca.SX:
    """``max(r, 0)`` smoothed over ``eps``: ``(r + sqrt(r^2 + eps^2)) / 2``, above it by at most
    ``eps / 2`` (at r = 0) and by ``eps^2 / (4 |r|)`` far from 0. With ``max`` itself, a row
    linearized at a negative rate is the state bound itself, twice at one stage, which made the
    real-time iteration's interior point return non-finite steps (10 of 46 steps of a far arm start
    against 2 smoothed)."""
    return (r + ca.sqrt(r * r + eps * eps)) / 2


def _pairs(model: Model) -> list[tuple[int, int, int]]:
    """(bounded state p, its rate r, input u) of every chain's last two states."""
    return [(c.states[-2], c.states[-1], c.input) for c in integrator_chains(model)]


def braking_rows(model: Model, x: ca.SX, *, ratio: float = DEFAULT_RATIO, x_lb: ca.SX | None = None,
                 x_ub: ca.SX | None = None, u_lb: ca.SX | None = None, u_ub: ca.SX | None = None) -> ca.SX:
    """The rows ``g(x) <= 0`` of the braking set of every chain's last two states.

    Per chain with ``p' = r, r' = u``, a finite upper bound of ``p`` and a negative lower
    bound of ``u`` give ``p + max(r, 0)^2 / (2 ratio (-u_lb)) - p_ub``, and likewise for the
    lower side, with ``max(r, 0)`` smoothed over 5 % of the rate's bound (:data:`SMOOTHING`;
    the set shrinks by at most ``(0.05 r_max)^2 / (8 ratio b)``, 8e-4 rad on the arm). The rows
    are convex and smooth.

    Parameters
    ----------
    model
        The model (its bounds say which rows exist).
    x
        The state symbols.
    ratio
        Fraction of the braking input assumed, in (0, 1] (see the module's text).
    x_lb, x_ub, u_lb, u_ub
        Symbols (or values) to use for the bounds instead of the model's numbers (a
        parametric problem's bound slices); which bounds are finite is read from the model.

    Raises
    ------
    ConfigurationError
        If ``ratio`` is not in (0, 1] or the model has no chain with a bounded state and an
        input bound that can brake it.
    """
    if isinstance(ratio, bool) or not isinstance(ratio, (int, float)) or not 0.0 < float(ratio) <= 1.0:
        raise ConfigurationError(f"terminal_braking: expected a ratio in (0, 1], got {ratio!r}")
    xl = model.x_lb if x_lb is None else x_lb
    xh = model.x_ub if x_ub is None else x_ub
    ul = model.u_lb if u_lb is None else u_lb
    uh = model.u_ub if u_ub is None else u_ub
    rows = []
    for p, r, k in _pairs(model):
        rmax = max(abs(model.x_lb[r]), abs(model.x_ub[r]))
        if math.isfinite(model.x_ub[p]) and math.isfinite(model.u_lb[k]) and model.u_lb[k] < 0:
            eps = SMOOTHING * (rmax if math.isfinite(rmax) else -model.u_lb[k])
            rows.append(x[p] + _positive(x[r], eps) ** 2 / (-2.0 * ratio * ul[k]) - xh[p])
        if math.isfinite(model.x_lb[p]) and math.isfinite(model.u_ub[k]) and model.u_ub[k] > 0:
            eps = SMOOTHING * (rmax if math.isfinite(rmax) else model.u_ub[k])
            rows.append(xl[p] - x[p] + _positive(-x[r], eps) ** 2 / (2.0 * ratio * uh[k]))
    if not rows:
        raise ConfigurationError(
            f"terminal_braking: model {model.name!r} has no chain of integrators x_p' = x_r, x_r' = u "
            "with a finite bound on x_p and an input bound that brakes it (see mpfc.problem.viability)"
        )
    return ca.vertcat(*rows)


class BrakingStop:
    """A safe input that brings every integrator chain of ``model`` to rest: ``safe_input(x)``.

    Per chain (see :func:`integrator_chains`), with ``T = dt``:

    - two states (``p' = r, r' = u``, the arm's joint): ``u = -r / T``, clipped to the input
      bounds, which stops the rate as fast as the bound allows; from inside the braking set
      of :func:`braking_rows` it stops within the bounds (the last, partial step passes the
      exact braking point by at most ``b T^2 / 8``);
    - three or more (``..., v' = a, a' = j``, the table's axis): the last two states are
      driven to rest along the braking curve ``a_ref(v) = -sign(v) min(a_max, sqrt(2 b |v|))``
      with ``j = (a_ref - a) / T`` clipped, so the acceleration first returns to its
      reference and the velocity then falls to zero without crossing it; near rest, where
      its inputs are admissible, the two-step deadbeat law ``j = -(v / T^2 + 1.5 a / T)``
      ends exactly at rest;

    the other inputs are 0 (clipped to their bounds by the policy). Use it as
    ``FailurePolicy(safe_input=BrakingStop(model, dt))``, or ``safe_input = "brake"`` in a
    problem file's ``[failure_policy]`` table.

    Parameters
    ----------
    model
        The controller's model (its chains and bounds).
    dt
        The sampling time (s).
    """

    def __init__(self, model: Model, dt: float) -> None:
        if not isinstance(model, Model):
            raise ConfigurationError(f"model: expected an mpfc.Model, got {type(model).__name__}")
        if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not (math.isfinite(dt) and dt > 0):
            raise ConfigurationError(f"dt: expected a positive number, got {dt!r}")
        self.chains = integrator_chains(model)
        if not self.chains:
            raise ConfigurationError(
                f"safe_input: 'brake' needs chains of integrators x' = ..., x_n' = u; model {model.name!r} has none"
            )
        self.dt = float(dt)
        self.nu = model.nu
        self.u_lb = np.asarray(model.u_lb, dtype=float)
        self.u_ub = np.asarray(model.u_ub, dtype=float)
        self.x_lb = np.asarray(model.x_lb, dtype=float)
        self.x_ub = np.asarray(model.x_ub, dtype=float)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """The braking input at state ``x`` (nu,)."""
        x = np.asarray(x, dtype=float).ravel()
        u = np.clip(np.zeros(self.nu), self.u_lb, self.u_ub)
        T = self.dt
        for c in self.chains:
            k = c.input
            lo, hi = self.u_lb[k], self.u_ub[k]
            if len(c.states) == 2:
                want = -x[c.states[-1]] / T
            else:
                v, a = x[c.states[-2]], x[c.states[-1]]
                brake = hi if v < 0 else -lo  # the input that reduces |a_ref| towards 0 from v's side
                a_max = min(abs(self.x_lb[c.states[-1]]), abs(self.x_ub[c.states[-1]]))
                a_ref = -math.copysign(min(a_max, math.sqrt(2.0 * brake * abs(v))), v) if math.isfinite(brake) else 0.0
                want = (a_ref - a) / T
                # near rest: the two-step deadbeat law (rest exactly after two steps) where both of
                # its inputs and its intermediate acceleration are admissible
                j0, j1, a1 = -(v / T**2 + 1.5 * a / T), v / T**2 + 0.5 * a / T, -v / T - 0.5 * a
                if lo <= min(j0, j1) and max(j0, j1) <= hi and abs(a1) <= a_max:
                    want = j0
            u[k] = min(max(want, lo), hi)
        return u

    def __repr__(self) -> str:
        return f"BrakingStop(chains={[c.states for c in self.chains]}, dt={self.dt:g})"

"""What every row of ``mpfc stress`` shares: the problem file, its controllers built once per process,
and one closed loop run by the scenario runner (:class:`mpfc.scenario.Scenario`).

A problem is named by a key: ``"robot"`` (the paper's robot, the problem file shipped in the
package, :func:`mpfc.scenario.robot_file`) or the path of a problem file. The rows run the file's
path-following problem with their own back-end, time cap and plant; the file's ``[simulation]``
table gives the settle time and the end tolerance, its ``[failure_policy]`` and projection the
controller's. A process keeps what it built (:data:`_CACHE`): the rows run thousands of loops
of a few controllers.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from mpfc.errors import ConfigurationError
from mpfc.files.problem_file import PlantSettings, ProblemFile

__all__ = ["problem_file", "controller", "approach", "applies_approach", "run_loop", "CpuClock", "frac", "quantile"]

_CACHE: dict[Any, Any] = {}


def problem_file(key: str) -> ProblemFile:
    """The problem file of ``key`` (``"robot"`` or a path), read once per process."""
    if ("file", key) not in _CACHE:
        from mpfc import scenario
        from mpfc.files import problem_file as config

        _CACHE["file", key] = config.load(scenario.robot_file() if key == "robot" else key)
    out: ProblemFile = _CACHE["file", key]
    return out


def controller(key: str, backend: str, slot: str = "main", max_time: float | None = None,
               input_delay: int | None = None, estimated: bool = False) -> Any:
    """A cached controller of the file's path-following problem (reset before use) on ``backend``.

    ``slot`` separates the fresh-controller twin (R4's poisoning check); ``input_delay``: steps
    the controller compensates (default the file's ``[controller] input_delay``); ``estimated``:
    the controller of :func:`estimation`'s problem (it predicts with the disturbance estimate).
    """
    from mpfc.control.controller import Controller
    from mpfc.solvers import SolverOptions

    pf = problem_file(key)
    delay = pf.input_delay if input_delay is None else input_delay
    ck = ("ctl", key, backend, slot, max_time, delay, estimated)
    if ck not in _CACHE:
        problem = estimation(key).problem(pf.path_following) if estimated else pf.path_following
        _CACHE[ck] = Controller(problem, options=SolverOptions(backend=backend, max_time=max_time),
                                projection=pf.projection, policy=pf.policy, input_delay=delay)
    ctl = _CACHE[ck]
    base = getattr(ctl.backend, "backend", ctl.backend)  # unwrap a FaultyBackend of an earlier run
    ctl.backend = base
    ctl.reset()
    return ctl


MEASURED = {"unicycle": ("x1", "x2"), "two_link_arm": ("q1", "q2"), "xy_table": ("px", "py")}
"""What the rows with estimation measure of each catalogue model: the positions (the robot's
without its heading, the arm's joint angles without their velocities, the table's axes)."""

MEASUREMENT_NOISE = 0.002
"""The standard deviation of the measured outputs' noise in the rows with estimation (R3's sensor noise)."""


DISTURBANCE_NOISE = {"xy_table": 0.01}
"""The EKF's ``disturbance_noise`` (the disturbance's random walk per interval) of the rows with
estimation, per catalogue model where it is not :class:`~mpfc.estimation.EKFSettings`'s default
(25 times the sensor's sigma: 0.05). The xy table's jerk inputs change sign at every corner, and
a fast estimate of d follows the gain error's jumps with the sensor's noise, the controller with
it: 5 sigma (0.01 cm/s^3 a step) there (R3's first 8 plants on riccati: p50 0.69 cm with the
default, 0.12 cm with 0.01, 0.15 cm with 0.003). The robot and the arm are best at the default
(the arm: 2.8, 3.5 and 4.4 cm with 0.1, 0.02 and 0.01 against 2.8 cm)."""


def estimation(key: str) -> Any:
    """The estimation of the rows that run with one (cached): the problem file's ``[measurement]``,
    ``[disturbance]`` and ``[estimator]`` tables where it has them, else the model's positions
    (:data:`MEASURED`, every state for another model) with an input disturbance and an EKF (its
    ``disturbance_noise`` from :data:`DISTURBANCE_NOISE`)."""
    if ("est", key) not in _CACHE:
        from mpfc.estimation import DisturbanceModel, EKFSettings, Estimation, Measurement

        pf = problem_file(key)
        est = pf.estimation
        if est is None:
            m = pf.path_following.model
            states = MEASURED.get(m.name, m.state_names)
            est = Estimation(Measurement.of_states(m, states, noise=MEASUREMENT_NOISE), DisturbanceModel("input"),
                             settings=EKFSettings(disturbance_noise=DISTURBANCE_NOISE.get(m.name)))
        _CACHE["est", key] = est
    return _CACHE["est", key]


def estimator(key: str) -> Any:
    """The cached estimator of :func:`estimation` for the file's path-following problem (reset by the loop)."""
    if ("ekf", key) not in _CACHE:
        _CACHE["ekf", key] = estimation(key).estimator(problem_file(key).path_following)
    return _CACHE["ekf", key]


def approach(key: str, backend: str) -> Any:
    """The cached :class:`~mpfc.Approach` around the main controller, or None where it does not apply."""
    from mpfc.control.approach import Approach

    ak = ("approach", key, backend)
    if ak not in _CACHE:
        ctl = controller(key, backend)
        mode = _mode(key)
        try:
            mode.problem(ctl.problem)
        except ConfigurationError:
            _CACHE[ak] = None
        else:
            _CACHE[ak] = Approach(ctl, mode)
    out = _CACHE[ak]
    if out is not None:
        controller(key, backend)  # unwrap and reset the nominal one
        out.reset()
    return out


def _mode(key: str) -> Any:
    """The approach mode R2 runs: the file's ``[approach]`` table; without one, the relaxed weights
    where the projection leaves an output unmeasured (the robot, whose heading is an angle)."""
    from mpfc.control.approach import ApproachMode

    own = problem_file(key).approach
    if own is not None:
        return own
    return ApproachMode(angles=(2,)) if key == "robot" else ApproachMode(kind="relax")


def applies_approach(key: str) -> bool:
    """Whether the approach mode applies to the problem (see :func:`_mode`)."""
    try:
        _mode(key).problem(problem_file(key).path_following)
    except ConfigurationError:
        return False
    return True


def run_loop(key: str, ctl: Any, x0: Any, duration: float, *, stop_at_end: bool = True,
             plant: PlantSettings | None = None, measurement: Callable[[float, np.ndarray], Any] | None = None,
             approach: Any = None, estimator: Any = None, seed: int | None = None) -> Any:
    """One closed loop of the problem's path following from ``x0`` for ``duration`` s, by the scenario runner.

    ``plant``: the row's plant (mismatch, disturbance, input delay; default the nominal plant:
    a row decides its plant itself, the file's ``[plant]`` table is not used). ``estimator``: the
    controller is given its estimate (:func:`estimator`; ``ctl`` must be ``estimated``), its
    measurement noise drawn from the stream of ``seed``.
    """
    from mpfc.scenario import Scenario

    pf = dataclasses.replace(problem_file(key), x0=np.asarray(x0, dtype=float), duration=float(duration),
                             stop_at_end=stop_at_end, plant=plant if plant is not None else PlantSettings())
    return Scenario(pf, controller=ctl, approach=approach, measurement=measurement, estimator=estimator).run(seed=seed)


class CpuClock:
    """Wraps a back-end: this process's CPU time in each step's back-end calls (its prepare and its
    feedback or cold solve), to tell computation from preemption (R4, R7)."""

    def __init__(self, backend: Any) -> None:
        self.backend = backend
        self.cpu: list[float] = []
        self._pending = 0.0

    def prepare(self, *args: Any, **kwargs: Any) -> Any:
        """The back-end's ``prepare``; its CPU time counts towards the next step."""
        c0 = time.process_time()
        try:
            return self.backend.prepare(*args, **kwargs)
        finally:
            self._pending += time.process_time() - c0

    def _timed(self, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        c0 = time.process_time()
        try:
            return fn(*args, **kwargs)
        finally:
            self.cpu.append(self._pending + time.process_time() - c0)
            self._pending = 0.0

    def feedback(self, *args: Any, **kwargs: Any) -> Any:
        """The back-end's ``feedback``, timed with the preparation before it."""
        return self._timed(self.backend.feedback, *args, **kwargs)

    def solve_first(self, *args: Any, **kwargs: Any) -> Any:
        """The back-end's cold first solve, timed."""
        return self._timed(self.backend.solve_first, *args, **kwargs)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.__dict__["backend"], name)


def frac(a: int, b: int) -> float | None:
    """``a / b``, or None when there is nothing to count (``b == 0``)."""
    return None if b == 0 else float(a) / float(b)


def quantile(a: np.ndarray, p: float) -> float | None:
    """The ``p``-th percentile of ``a``, or None when it is empty."""
    return float(np.percentile(a, p)) if a.size else None

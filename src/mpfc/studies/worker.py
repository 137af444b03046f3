"""One study run in a worker: a case (plain data) in, a record (plain data) out (internal).

:func:`run_case` is what every executor calls, in the study's own process (serial), in a
child process of the local pool, or in a child process of a Dask worker; so every executor
computes every run with the same code. A worker keeps the problems and controllers it has
built (:class:`_Cache`), so it builds a controller once per distinct problem: cases that
differ only in the ``[simulation]`` and ``[plant]`` tables (initial state, plant mismatch,
noise, disturbance) share one. :func:`_child_main` is the child process of
:mod:`mpfc.studies.executors` (``python -m mpfc.studies.child IN_FD OUT_FD``).
"""

from __future__ import annotations

import copy
import importlib
import json
import os
import pickle
import platform
import signal
import socket
import sys
import tempfile
import threading
import time
import traceback
from collections import OrderedDict
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

__all__ = ['ENVELOPE_BINS', 'Built', 'UPDATE_FIELDS', 'build', 'versions', 'run_case', 'metrics', 'envelope', 'resolve']

#: Bins of theta for the per-run lateral-offset envelope.
ENVELOPE_BINS = 48

Notify = Callable[[float], None]


def _key(data: Any) -> str:
    return json.dumps(data, sort_keys=True, default=repr)


class _Cache:
    """Problems, controllers and plants a worker has built, least recently used dropped first."""

    def __init__(self, size: int = 8) -> None:
        self.size = size
        self.items: OrderedDict[str, Any] = OrderedDict()

    def get(self, key: str, build: Callable[[], Any]) -> tuple[Any, bool]:
        if key in self.items:
            self.items.move_to_end(key)
            return self.items[key], False
        value = build()
        self.items[key] = value
        while len(self.items) > self.size:
            self.items.popitem(last=False)
        return value, True


_CACHE = _Cache(16)  # one per worker process: the point of a worker is to keep what it built (its controllers)
_PLANTS = _Cache(16)  # the plants apart, so that a tuning's structures (a controller and a plant each) fit
_PROBLEMS = _Cache(16)  # the problem files built, by their controller tables (cheap; apart, so as not to push controllers out)
_APPLIED: dict[int, str] = {}  # id of a cached controller -> the key of the problem whose values it holds


def _controller_part(data: dict[str, Any]) -> dict[str, Any]:
    """The tables a controller depends on (all but the run tables and labels)."""
    from mpfc.files.problem_file import _RUN_TABLES

    return {k: v for k, v in data.items() if k not in _RUN_TABLES + ("plot", "name", "description")}


class Built(NamedTuple):
    """What :func:`build` returns for a case."""

    problem: Any
    """The case's :class:`~mpfc.files.problem_file.ProblemFile`."""
    controller: Any
    """Its :class:`~mpfc.Controller` (from the worker's cache where possible)."""
    plant: Any
    """Its :class:`~mpfc.Plant`."""
    seconds: float
    """Time spent building (s)."""
    built: bool
    """Whether the controller was constructed for this case (a cache miss)."""
    rebuilt: bool
    """Whether the update to the case's values was structural and rebuilt the controller."""


#: The fields of each problem that :meth:`Controller.update <mpfc.Controller.update>` takes as
#: values (``spec["values"]``): a cached controller is updated to a case's numbers with them.
UPDATE_FIELDS = {"path_following": ("Q", "R", "terminal_weight", "u_ref", "v_ref", "terminal_level"),
                 "tracking": ("Q", "R", "terminal_weight", "u_ref", "schedule")}


def build(spec: dict[str, Any], case: dict[str, Any]) -> Built:
    """The problem file, controller and plant of ``case``, from the cache where possible.

    ``spec["values"]`` (optional) lists dotted keys whose changes are values only (weights,
    references, the timing law's constants): cases that differ only in them share one
    controller, which :meth:`Controller.update <mpfc.Controller.update>` moves to each
    case's numbers (a structural change found there rebuilds it, see :attr:`Built.rebuilt`).
    """
    from mpfc.files import problem_file as config
    from mpfc.sim.simulate import Plant

    t0 = time.perf_counter()
    over = case.get("overrides", {})
    data = config.with_overrides(spec["problem"], over)
    kind = spec.get("controller", "path_following")
    base = spec.get("base_dir", ".")
    values = tuple(spec.get("values", ()))
    ckey = _key([_controller_part(data), base, kind])
    skey = ckey
    if values and any(k in over for k in values):  # the structure: the case without its value keys
        skel = config.with_overrides(spec["problem"], {k: v for k, v in over.items() if k not in values})
        skey = _key([_controller_part(skel), base, kind])
    pf0, _ = _PROBLEMS.get(ckey, lambda: config.from_dict(data, base_dir=base))
    ctl, built = _CACHE.get(skey, lambda: pf0.controller(kind))
    rebuilt = False
    if _APPLIED.get(id(ctl), ckey) != ckey:  # a shared controller last ran another case's values
        rebuilt = not _update(ctl, getattr(pf0, kind), kind, timing=any(k.startswith("timing.") for k in values))
    _APPLIED[id(ctl)] = ckey
    pf = config.with_run_tables(pf0, data)
    plant_data = {k: v for k, v in data.get("plant", {}).items() if k not in ("noise", "seed")}
    pkey = _key([skey, plant_data])
    pm = pf.plant
    plant, _ = _PLANTS.get(pkey, lambda: Plant(pm.model if pm.model is not None else pf.model, ctl.problem.dt,
                                             disturbance=pm.disturbance))
    return Built(pf, ctl, plant, time.perf_counter() - t0, built, rebuilt)


def _update(ctl: Any, problem: Any, kind: str, *, timing: bool) -> bool:
    """Move ``ctl`` to ``problem``'s values (:data:`UPDATE_FIELDS`, and the timing law when tuned); False if it rebuilt."""
    changes = {f: getattr(problem, f) for f in UPDATE_FIELDS[kind] if getattr(problem, f, None) is not None}
    if timing and kind == "path_following":
        changes["timing"] = problem.timing
    return bool(ctl.update(**changes))


def versions() -> dict[str, str]:
    """The versions stored with every run."""
    from mpfc._version import __version__
    from mpfc.ocp.codegen import CASADI_VERSION

    return {"mpfc": __version__, "casadi": CASADI_VERSION, "numpy": np.__version__,
            "python": platform.python_version()}


def run_case(spec: dict[str, Any], case: dict[str, Any], notify: Notify | None = None) -> dict[str, Any]:
    """Run one case's closed loop and return its record (plain data).

    Parameters
    ----------
    spec
        The study's common part: ``problem`` (the problem file's data), ``base_dir``,
        ``controller`` (``"path_following"`` or ``"tracking"``).
    case
        ``id``, ``overrides`` (dotted keys), ``seed`` and ``spawn_key`` (the run's random
        stream is ``SeedSequence(seed, spawn_key=spawn_key)``, the ``spawn_key[0]``-th child
        of ``SeedSequence(seed).spawn``), and ``trajectory`` (also return the run as NPZ bytes).
    notify
        Called with the build time once the controller is built, before the closed loop
        starts (the executors start a run's deadline there).

    Returns
    -------
    dict
        ``id``, ``status`` (``"ok"``, ``"solver error"`` or ``"error"``), ``message``, the
        metric columns of :class:`~mpfc.sim.summary.RunSummary` (``n_<status>`` counts for every
        :class:`~mpfc.SolverStatus` and ``n_fallback`` among them), timings
        (``build_s``, ``loop_s``, ``run_s``; ``cpu_s`` the process's CPU time of the run), ``worker``, ``envelope_lo`` / ``envelope_hi``
        and, when asked, ``trajectory`` (bytes of :meth:`mpfc.SimulationResult.save`).
    """
    from mpfc.errors import SolverError
    from mpfc.scenario import Scenario

    t0 = time.perf_counter()
    c0 = time.process_time()
    record: dict[str, Any] = {"id": int(case["id"]), "status": "ok", "message": "",
                              "worker": f"{socket.gethostname()}:{os.getpid()}"}
    result = ctl = None
    try:
        made = build(spec, case)
        pf, ctl, plant = made.problem, made.controller, made.plant
        record.update(build_s=made.seconds, built=made.built, rebuilt=made.rebuilt)
        if notify is not None:
            notify(made.seconds)
        scenario = Scenario(pf, spec.get("controller", "path_following"), controller=ctl, plant=plant)
        try:
            result = scenario.run(seed=int(case.get("seed", 0)), spawn_key=tuple(case.get("spawn_key", (0,))))
        except SolverError as exc:
            record.update(status="solver error", message=str(exc)[:500])
            result = exc.partial_result  # type: ignore[assignment]
    except Exception as exc:  # a run's failure is its record, not the study's end
        record.update(status="error", message=f"{type(exc).__name__}: {exc}"[:500],
                      traceback=traceback.format_exc()[-2000:])
    record.update(metrics(result, ctl))
    if result is not None and case.get("trajectory"):
        with tempfile.TemporaryDirectory() as tmp:
            f = os.path.join(tmp, "run.npz")
            result.save(f)
            with open(f, "rb") as fh:
                record["trajectory"] = fh.read()
    record["run_s"] = time.perf_counter() - t0
    record["cpu_s"] = time.process_time() - c0  # this process's CPU time for the run: run_s / cpu_s shows the contention
    return record


def metrics(result: Any, ctl: Any) -> dict[str, Any]:
    """A run's metric columns: :meth:`RunSummary.row <mpfc.sim.summary.RunSummary.row>` of its result (or
    :meth:`~mpfc.sim.summary.RunSummary.empty_row` without one) and the lateral envelope."""
    from mpfc.sim.summary import RunSummary

    if result is None:
        out = RunSummary.empty_row()
        out["envelope_lo"] = [float("nan")] * ENVELOPE_BINS
        out["envelope_hi"] = [float("nan")] * ENVELOPE_BINS
        return out
    out = RunSummary.of(result).row()
    out["envelope_lo"], out["envelope_hi"] = envelope(result, ctl.problem.path, ctl.projector.indices, ctl.problem.model)
    return out


def envelope(result: Any, path: Any, idx: tuple[int, ...], model: Any) -> tuple[list[float], list[float]]:
    """Per theta bin, the least and largest signed lateral offset of a run from the path.

    The offset is the run's path error signed by the side of the path (left of its tangent
    at theta(t_k) positive) in the plane of the first two projection components; the
    :data:`ENVELOPE_BINS` bins split [theta_start, theta_end] evenly. Empty bins are NaN.
    """
    lo = np.full(ENVELOPE_BINS, np.nan)
    hi = np.full(ENVELOPE_BINS, np.nan)
    if result.steps == 0 or len(idx) < 2:
        return lo.tolist(), hi.tolist()
    i, j = idx[0], idx[1]
    th = np.clip(result.theta, path.theta_start, path.theta_end)
    r = np.asarray(path(th), dtype=float).reshape(th.size, -1)
    d = np.asarray(path.tangent(th), dtype=float).reshape(th.size, -1)
    y = np.asarray(model.h.map(result.steps)(result.x.T), dtype=float).T
    side = d[:, i] * (y[:, j] - r[:, j]) - d[:, j] * (y[:, i] - r[:, i])
    offset = np.where(side >= 0, 1.0, -1.0) * result.path_error
    span = path.theta_end - path.theta_start
    b = np.clip(((th - path.theta_start) / span * ENVELOPE_BINS).astype(int), 0, ENVELOPE_BINS - 1)
    np.fmin.at(lo, b, offset)
    np.fmax.at(hi, b, offset)
    return lo.tolist(), hi.tolist()


def resolve(runner: str) -> Callable[..., dict[str, Any]]:
    """The function named ``"module:function"`` (default runner: ``mpfc.studies.worker:run_case``)."""
    mod, _, name = runner.partition(":")
    fn = getattr(importlib.import_module(mod), name)
    if not callable(fn):
        raise TypeError(f"runner: {runner!r} is not callable")
    return fn


def _child_main(fd_in: int, fd_out: int) -> None:
    """The child process of the local pool: receive cases, send records, until EOF."""
    from multiprocessing.connection import Connection

    t0 = time.perf_counter()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the study's to handle: it stops the children
    conn_in = Connection(fd_in, writable=False)
    conn_out = Connection(fd_out, readable=False)
    init = conn_in.recv()
    for p in reversed(init.get("sys_path", [])):
        if p not in sys.path:
            sys.path.insert(0, p)
    runner = resolve(init.get("runner", "mpfc.studies.worker:run_case"))
    import mpfc  # noqa: F401  (import the library before saying ready: start-up is measured apart)

    parent = os.getppid()

    def orphaned() -> None:  # the study was killed without stopping its children: stop, even mid-run
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(3)

    threading.Thread(target=orphaned, daemon=True).start()
    conn_out.send(("ready", os.getpid(), time.perf_counter() - t0))
    while True:
        try:
            msg = conn_in.recv()
        except EOFError:
            return
        spec, case = msg
        cid = case["id"]

        def notify(build_s: float, cid: int = cid) -> None:
            conn_out.send(("started", cid, build_s))

        try:
            record = runner(spec, copy.deepcopy(case), notify)
        except Exception as exc:  # a runner that raises still answers
            record = {"id": cid, "status": "error", "message": f"{type(exc).__name__}: {exc}"[:500]}
        conn_out.send(("done", cid, pickle.dumps(record, protocol=pickle.HIGHEST_PROTOCOL)))


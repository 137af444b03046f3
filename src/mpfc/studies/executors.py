"""Where a study's runs execute: in-process, a local pool of child processes, or Dask (internal).

Every executor takes ``(spec, cases)`` and yields one record per case as runs finish (in
any order); :func:`mpfc.studies.worker.run_case` (or a test's runner named ``"module:function"``)
computes each.

- :class:`SerialExecutor` runs the cases in the calling process, one after another (the
  reference; a deadline is a SIGALRM timer, and a crash ends the study).
- :class:`ProcessExecutor` keeps N child processes (``python -m mpfc.studies.child``: a fresh
  interpreter, like multiprocessing's spawn), each a :class:`Slot` fed one case at a time
  over a pipe. A run that passes its deadline has its child killed (status ``"timeout"``), a
  child that dies (a segfault, an abort) marks its run ``"crashed worker"``; either way a
  new child takes the slot's place and the study goes on.
- :class:`DaskExecutor` submits one task per case to a Dask cluster (``--scheduler`` /
  ``DASK_SCHEDULER_ADDRESS``, or a LocalCluster). The task runs the case in a
  :class:`Slot` of its Dask worker, so deadlines and crashes are handled the same way and a
  Dask worker never dies of a run. The LocalCluster's workers are threads of the study's
  process, whose tasks hand their records over in memory (:data:`_LOCAL_ROWS`); workers of
  other processes return them pickled.
"""

from __future__ import annotations

import os
import pickle
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import CancelledError
from multiprocessing.connection import Connection, wait
from typing import Any

from mpfc.errors import ConfigurationError

__all__ = ['DEFAULT_RUNNER', 'BUILD_DEADLINE', 'Slot', 'SerialExecutor', 'ProcessExecutor', 'QUIET_DASK', 'quiet_env', 'LOCAL_PROCESSES', 'DaskExecutor', 'make']

#: The function that runs one case, as ``"module:function"``, unless an executor is given another.
DEFAULT_RUNNER = "mpfc.studies.worker:run_case"
#: Time a child may take to build a problem's controller (compiling it on a cold cache) before the run's deadline starts.
BUILD_DEADLINE = 1800.0


#: A child gets a process group of its own, so that Ctrl-C at a terminal (sent to the foreground group)
#: reaches only the study, which stops its children (they also exit on EOF). It stays in the study's
#: session: with the kernel's autogroup scheduling (one CPU share per session) a new session per child
#: would give each its own full share, so that ``nice mpfc sweep`` (or a niced session) would not
#: hold its children back. Python 3.10 has no ``process_group``: there each child gets its own session.
_OWN_GROUP: dict[str, Any] = {"process_group": 0} if sys.version_info >= (3, 11) else {"start_new_session": True}


class _Timeout(BaseException):
    """Raised by the serial executor's alarm: the run passed its deadline."""


def _failed(case: dict[str, Any], status: str, message: str, **extra: Any) -> dict[str, Any]:
    return {"id": int(case["id"]), "status": status, "message": message, **extra}


class Slot:
    """One supervised child process that runs cases one at a time.

    Parameters
    ----------
    runner
        ``"module:function"`` of the run function (called as ``fn(spec, case, notify)``).
    """

    def __init__(self, runner: str = DEFAULT_RUNNER) -> None:
        self.runner = runner
        self.case: dict[str, Any] | None = None
        self.sent = 0.0
        self.started: float | None = None
        self.startup_s: float | None = None
        self.ready = False
        self._spawn()

    def _spawn(self) -> None:
        r_in, w_in = os.pipe()  # parent -> child
        r_out, w_out = os.pipe()  # child -> parent
        self.spawned = time.perf_counter()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "mpfc.studies.child", str(r_in), str(w_out)], pass_fds=(r_in, w_out),
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,  # stdout: solver banners; stderr: kept for tracebacks
            **_OWN_GROUP,
        )
        os.close(r_in)
        os.close(w_out)
        self.tx = Connection(w_in, readable=False)
        self.rx = Connection(r_out, writable=False)
        self.tx.send({"runner": self.runner, "sys_path": list(sys.path)})
        self.ready = False

    def wait_ready(self, timeout: float = 300.0) -> float:
        """Block until the child said it is ready (mpfc imported); its start-up time (s)."""
        end = time.perf_counter() + timeout
        while not self.ready:
            if not wait([self.rx], timeout=max(end - time.perf_counter(), 0.0)):
                raise RuntimeError(f"a study worker process did not start within {timeout:g} s")
            self.handle()
        assert self.startup_s is not None
        return self.startup_s

    @property
    def busy(self) -> bool:
        """Whether the slot's child is running a case."""
        return self.case is not None

    def submit(self, spec: dict[str, Any], case: dict[str, Any]) -> None:
        """Send one case (the slot must be idle)."""
        self.case = case
        self.sent = time.perf_counter()
        self.started = None
        self.tx.send((spec, case))

    def handle(self) -> dict[str, Any] | None:
        """Read one message; return the finished run's record, if this message finished one."""
        try:
            msg = self.rx.recv()
        except (EOFError, OSError):
            return self._died()
        if msg[0] == "ready":  # start-up: a fresh interpreter importing mpfc, from spawn to ready
            self.ready = True
            self.startup_s = time.perf_counter() - self.spawned
            return None
        if msg[0] == "started":
            self.started = time.perf_counter()
            return None
        record = pickle.loads(msg[2])
        record["wall_s"] = time.perf_counter() - self.sent
        self.case = None
        return record

    def overdue(self, deadline: float | None) -> bool:
        """Whether the run in flight passed its deadline (or its build, :data:`BUILD_DEADLINE`)."""
        if self.case is None:
            return False
        now = time.perf_counter()
        if self.started is None:
            return now - self.sent > BUILD_DEADLINE
        return deadline is not None and now - self.started > deadline

    def next_deadline(self, deadline: float | None) -> float | None:
        """Seconds until the run in flight is overdue, or ``None``."""
        if self.case is None:
            return None
        if self.started is None:
            return self.sent + BUILD_DEADLINE - time.perf_counter()
        return None if deadline is None else self.started + deadline - time.perf_counter()

    def kill(self, status: str, deadline: float | None) -> dict[str, Any]:
        """Kill the child for its overdue run, start a new one; the run's record says ``status``."""
        case = self.case
        assert case is not None
        building = self.started is None
        self._stop()
        self._spawn()
        self.case = None
        what = f"the controller build took more than {BUILD_DEADLINE:g} s" if building else (
            f"the run took more than its deadline of {deadline:g} s")
        return _failed(case, status, f"{what}; its worker was killed and replaced", wall_s=time.perf_counter() - self.sent)

    def _died(self) -> dict[str, Any] | None:
        code = self.proc.wait()
        case = self.case
        self._close()
        self._spawn()
        self.case = None
        if case is None:
            raise RuntimeError(f"a study worker process exited (code {code}) before it was given a run")
        sig = f" (signal {signal.Signals(-code).name})" if code < 0 and -code in signal.Signals._value2member_map_ else ""
        return _failed(case, "crashed worker", f"the worker process died with exit code {code}{sig}; "
                                               "it was replaced and the study went on",
                       wall_s=time.perf_counter() - self.sent)

    def _close(self) -> None:
        for c in (self.tx, self.rx):
            try:
                c.close()
            except OSError:
                pass

    def _stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()
        self._close()

    def close(self) -> None:
        """Stop the child (at once; a run in flight is abandoned)."""
        self._stop()

    def run(self, spec: dict[str, Any], case: dict[str, Any], deadline: float | None) -> dict[str, Any]:
        """Run one case to its end (blocking): its record, or a timeout / crashed-worker record."""
        self.submit(spec, case)
        while True:
            left = self.next_deadline(deadline)
            if not wait([self.rx], timeout=None if left is None else max(left, 0.0)):
                if self.overdue(deadline):
                    return self.kill("timeout", deadline)
                continue
            rec = self.handle()
            if rec is not None:
                return rec


class SerialExecutor:
    """Run the cases in this process, one after another."""

    name = "serial"

    def __init__(self, *, deadline: float | None = None, runner: str = DEFAULT_RUNNER) -> None:
        self.deadline = deadline
        self.runner = runner
        self.workers = 1
        self.startup_s: list[float] = []

    def start(self, n: int) -> None:
        """Nothing to start: the runs share this process."""

    def map(self, spec: dict[str, Any], cases: Sequence[dict[str, Any]]) -> Iterator[dict[str, Any]]:
        """Run ``cases`` of the study ``spec``; yield one record per case as runs finish (in any order)."""
        from mpfc.studies.worker import resolve

        fn = resolve(self.runner)
        limit = self.deadline
        use_alarm = limit is not None and threading.current_thread() is threading.main_thread()
        for case in cases:
            t0 = time.perf_counter()

            def notify(build_s: float) -> None:
                if use_alarm and limit is not None:
                    signal.setitimer(signal.ITIMER_REAL, limit)

            def alarm(signum: int, frame: Any) -> None:
                raise _Timeout

            old = signal.signal(signal.SIGALRM, alarm) if use_alarm else None
            try:
                rec = fn(spec, dict(case), notify)
            except _Timeout:
                rec = _failed(case, "timeout", f"the run took more than its deadline of {self.deadline:g} s")
            finally:
                if use_alarm:
                    signal.setitimer(signal.ITIMER_REAL, 0)
                    signal.signal(signal.SIGALRM, old)
            rec["wall_s"] = time.perf_counter() - t0
            yield rec

    def close(self) -> None:
        """Nothing to stop."""


class ProcessExecutor:
    """A local pool of ``workers`` child processes, one case at a time each."""

    name = "process"

    def __init__(self, workers: int | None = None, *, deadline: float | None = None, runner: str = DEFAULT_RUNNER) -> None:
        self.workers = int(workers or os.cpu_count() or 1)
        self.deadline = deadline
        self.runner = runner
        self.slots: list[Slot] = []
        self.startup_s: list[float] = []

    def start(self, n: int) -> None:
        """Start ``min(workers, n)`` children and wait until each has imported mpfc (their start-up times are kept)."""
        if self.slots or n < 1:
            return
        self.slots = [Slot(self.runner) for _ in range(min(self.workers, n))]  # spawned together, they start in parallel
        for s in self.slots:
            self.startup_s.append(s.wait_ready())

    def map(self, spec: dict[str, Any], cases: Sequence[dict[str, Any]]) -> Iterator[dict[str, Any]]:
        """Run ``cases`` of the study ``spec``; yield one record per case as runs finish (in any order)."""
        todo = list(reversed(cases))
        if not todo:
            return
        self.start(len(todo))
        while todo or any(s.busy for s in self.slots):
            for s in self.slots:
                if not s.busy and todo:
                    s.submit(spec, todo.pop())
            waits = [t for t in (s.next_deadline(self.deadline) for s in self.slots) if t is not None]
            ready = wait([s.rx for s in self.slots], timeout=max(min(waits), 0.0) if waits else None)
            for s in self.slots:
                if s.rx in ready:
                    was_ready = s.ready
                    rec = s.handle()
                    if s.ready and not was_ready and s.startup_s is not None:
                        self.startup_s.append(s.startup_s)
                    if rec is not None:
                        yield rec
                elif s.overdue(self.deadline):
                    yield s.kill("timeout", self.deadline)

    def close(self) -> None:
        """Stop every child process."""
        for s in self.slots:
            s.close()
        self.slots = []


# -- Dask ------------------------------------------------------------------------------------------
_IDLE: dict[str, list[Slot]] = {}  # per Dask worker process: idle slots (child processes) per runner
_SLOTS_LOCK = threading.Lock()
#: Per study process, for the LocalCluster's thread workers: each ``DaskExecutor.map`` call's queue (by its
#: token), into which a task running in a worker thread of this process puts its record in memory.
_LOCAL_ROWS: dict[str, queue.SimpleQueue[dict[str, Any]]] = {}

#: Dask settings of the LocalCluster this executor starts: its periodic bookkeeping, not the runs. The
#: statistical profiler (a sample of every thread's stack each 10 ms), the 20 ms event-loop tick, the
#: 100 ms memory and 500 ms system monitors took ~14 % of a core in an idle 2-worker cluster here
#: (client + scheduler 5.6 %, each worker 4.4 %), ~2 % with these, measured by
#: benchmarks/study_throughput.py's CPU accounting. Queuing on the scheduler balances the runs, so work
#: stealing is off too.
QUIET_DASK = {
    "distributed.worker.profile.enabled": False, "distributed.worker.profile.interval": "1s",
    "distributed.worker.profile.cycle": "10s", "distributed.admin.tick.interval": "500ms",
    "distributed.admin.system-monitor.interval": "5s", "distributed.admin.system-monitor.gil.enabled": False,
    "distributed.worker.memory.monitor-interval": "1s", "distributed.scheduler.work-stealing": False,
    # the results are a few kB each and released as they arrive: nothing for the memory manager to rebalance
    "distributed.scheduler.active-memory-manager.start": False,
}


def quiet_env() -> dict[str, str]:
    """:data:`QUIET_DASK` as environment variables, for a scheduler and workers you start yourself.

    ``env $(python -c 'from mpfc.studies.executors import quiet_env; print(*(f"{k}={v}" for k, v in quiet_env().items()))')
    dask worker tcp://HOST:8786 --nthreads 1 --nworkers N``: Dask reads ``DASK_A__B__C`` as ``a.b.c``.
    """
    return {"DASK_" + key.upper().replace(".", "__").replace("-", "_"): str(value) for key, value in QUIET_DASK.items()}


#: Whether the LocalCluster's workers are processes (each with a nanny) or threads of the study's process.
#: Threads: a task only hands its case to a slot (a child process of its own, where the closed loop runs
#: outside any GIL of Dask's) and waits on a pipe, so worker processes buy no parallelism, only a copy of
#: Dask's machinery each: its messages serialised over TCP between four processes, and each process's
#: periodic bookkeeping. Measured: Dask's own CPU per robot run 2.5-3.0 ms with threads,
#: 6.5-11.8 ms with worker processes (benchmarks/study_throughput.py); with a no-op run per
#: task 4.4 against 15 ms per task, and 11 against 21 ms per idle second.
LOCAL_PROCESSES = False


def _take_slot(runner: str) -> Slot:
    with _SLOTS_LOCK:
        idle = _IDLE.setdefault(runner, [])
        if idle:
            return idle.pop()
    return Slot(runner)


def _give_slot(slot: Slot) -> None:
    with _SLOTS_LOCK:
        _IDLE.setdefault(slot.runner, []).append(slot)


def _dask_warm(runner: str, n: int) -> list[float]:
    """Start ``n`` slots on this Dask worker (before the study's clock starts); their start-up times."""
    slots = [Slot(runner) for _ in range(n)]
    times = [s.wait_ready() for s in slots]
    for s in slots:
        s.startup_s = None  # reported here, not again with a run
        _give_slot(s)
    return times


def _dask_task(case: dict[str, Any], spec: dict[str, Any], deadline: float | None, runner: str,
               token: str | None = None) -> bytes | None:
    """One Dask task: run ``case`` in a slot (a child process) this Dask worker keeps.

    In a worker thread of the study's own process (the LocalCluster's, ``token`` naming the
    ``map`` call's queue in :data:`_LOCAL_ROWS`) the record is put in that queue and the task
    returns ``None``: the study reads it there, as the pool reads its slots' pipes, instead of
    fetching each result from its worker over Dask's comms. Elsewhere the record goes back
    pickled, as one ``bytes`` object: Dask then neither measures its size element by element
    (``sizeof``) nor serialises each of its lists' items apart, which cost its worker and
    scheduler more CPU per run than anything else Dask does for it.
    """
    slot = _take_slot(runner)
    try:
        rec = slot.run(spec, case, deadline)
        if slot.startup_s is not None:  # a slot started for this run (or replacing a crashed one)
            rec.setdefault("startup_s", slot.startup_s)
            slot.startup_s = None
    finally:
        _give_slot(slot)
    rows = _LOCAL_ROWS.get(token) if token is not None else None
    if rows is not None:
        rows.put(rec)
        return None
    return pickle.dumps(rec, protocol=pickle.HIGHEST_PROTOCOL)


class DaskExecutor:
    """Submit one task per case to a Dask cluster.

    Parameters
    ----------
    workers
        Number of workers of the LocalCluster started when there is no scheduler.
    scheduler
        Address of a running scheduler (``tcp://HOST:8786``); default
        ``$DASK_SCHEDULER_ADDRESS``; with neither, a LocalCluster (one thread per worker)
        is started and stopped with the executor.
    deadline
        Per-run deadline (s).
    runner
        ``"module:function"`` computing one run.
    processes
        Whether the LocalCluster's workers are processes (with nannies) rather than threads
        of this process (default :data:`LOCAL_PROCESSES`, ``False``: each run executes in a
        child process of its worker either way, so threads cost less and isolate as well).
        Ignored with a scheduler.
    """

    name = "dask"

    def __init__(self, workers: int | None = None, *, scheduler: str | None = None, deadline: float | None = None,
                 runner: str = DEFAULT_RUNNER, processes: bool | None = None) -> None:
        try:
            import distributed
        except ImportError as exc:  # pragma: no cover - the test extra installs it
            raise ConfigurationError("executor: 'dask' needs the distributed package (pip install 'mpfc[dask]')") from exc
        self.deadline = deadline
        self.runner = runner
        self.startup_s: list[float] = []
        address = scheduler or os.environ.get("DASK_SCHEDULER_ADDRESS") or None
        self.cluster = None
        if address is None:
            import dask

            processes = LOCAL_PROCESSES if processes is None else bool(processes)
            with dask.config.set(QUIET_DASK):  # read once, as the scheduler, the workers (and nannies) start
                # on this host only; the dashboard on a free port (a fixed 8787 clashes with any other cluster here)
                # threads: no memory limit (a worker thread's limit would be compared with the whole process's
                # memory), so no memory monitor either; the runs' memory is their child processes'
                self.cluster = distributed.LocalCluster(n_workers=int(workers or os.cpu_count() or 1),
                                                        threads_per_worker=1, processes=processes,
                                                        host="127.0.0.1" if processes else None,
                                                        memory_limit="auto" if processes else 0,
                                                        dashboard_address="127.0.0.1:0")
                # results straight from the worker that holds them, not relayed by the scheduler
                self.client = distributed.Client(self.cluster, direct_to_workers=True)
        else:
            try:
                self.client = distributed.Client(address, timeout=30)
            except (OSError, TimeoutError) as exc:
                raise ConfigurationError(f"scheduler: cannot connect to {address!r} ({exc})") from exc
        self.address = address
        #: whether the workers are threads of this process (a LocalCluster this executor started), whose tasks
        #: hand their records over in memory (:data:`_LOCAL_ROWS`)
        self.local = self.cluster is not None and not processes
        self.workers = sum(self.client.nthreads().values())
        self.warm = False

    def start(self, n: int) -> None:
        """Start each Dask worker's slots (one per thread: a child process importing mpfc) before the runs."""
        if self.warm or n < 1:
            return
        futures = [self.client.submit(_dask_warm, self.runner, k, workers=[w], allow_other_workers=False, pure=False)
                   for w, k in self.client.nthreads().items()]
        for fut in futures:
            self.startup_s.extend(fut.result())
        self.warm = True

    def map(self, spec: dict[str, Any], cases: Sequence[dict[str, Any]]) -> Iterator[dict[str, Any]]:
        """Run ``cases`` of the study ``spec``; yield one record per case as runs finish (in any order)."""
        self.start(len(cases))
        token = f"{os.getpid()}-{time.time_ns()}"
        t0 = time.perf_counter()
        [spec_f] = self.client.scatter([spec], broadcast=True, hash=False)  # the problem travels once per worker
        rows: queue.SimpleQueue[dict[str, Any]] | None = None
        if self.local:
            rows = _LOCAL_ROWS[token] = queue.SimpleQueue()
        # one task per case, sent to the scheduler in one message (a submit per case is one graph update each)
        futures = self.client.map(_dask_task, list(cases), spec=spec_f, deadline=self.deadline, runner=self.runner,
                                  token=token if rows is not None else None,
                                  pure=False, key=[f"mpfc-run-{case['id']}-{token}" for case in cases])
        try:
            records = self._local(futures, cases, rows) if rows is not None else self._fetched(futures, cases)
            for rec in records:
                rec.setdefault("wall_s", time.perf_counter() - t0)
                if "startup_s" in rec:
                    self.startup_s.append(rec.pop("startup_s"))
                yield rec
        finally:
            _LOCAL_ROWS.pop(token, None)
            self.client.cancel([f for f in futures if not f.done()])

    @staticmethod
    def _task_failed(fut: Any, case: dict[str, Any], exc: Any) -> dict[str, Any]:
        """The record of a task that failed in Dask itself (e.g. its worker was lost), or was cancelled."""
        return _failed(case, "crashed worker", f"the Dask task failed: {type(exc).__name__}: {exc}"[:500])

    def _fetched(self, futures: list[Any], cases: Sequence[dict[str, Any]]) -> Iterator[dict[str, Any]]:
        """Records from workers of other processes: each fetched as its task finishes."""
        import distributed

        by_key = {f.key: c for f, c in zip(futures, cases, strict=True)}
        # with_results: each result is fetched on Dask's event loop as its task finishes, not by a call from
        # this thread per future
        for fut, res in distributed.as_completed(futures, with_results=True, raise_errors=False):
            if isinstance(res, bytes):
                rec = pickle.loads(res)
            else:  # the task itself failed: (type, exception, traceback), or cancelled
                rec = self._task_failed(fut, by_key[fut.key], res[1] if isinstance(res, tuple) and len(res) == 3 else res)
            fut.release()
            yield rec

    #: Seconds between looks at the tasks' states while the records come in memory: how soon a task that failed
    #: in Dask itself is reported, and how often the finished tasks are released (together, in one message).
    LOCAL_POLL_S = 0.5

    def _local(self, futures: list[Any], cases: Sequence[dict[str, Any]],
               rows: queue.SimpleQueue[dict[str, Any]]) -> Iterator[dict[str, Any]]:
        """Records from this process's worker threads, read from ``rows`` as they come (one wake-up per run).

        The futures are only looked at every :attr:`LOCAL_POLL_S`: a task that failed in Dask itself
        (no record came) becomes a ``crashed worker`` record, and the finished ones are released
        together, instead of a message to the scheduler per run.
        """
        waiting = {int(c["id"]): f for c, f in zip(cases, futures, strict=True)}
        by_id = {int(c["id"]): c for c in cases}
        done: list[Any] = []
        poll = time.perf_counter() + self.LOCAL_POLL_S
        while waiting:
            try:
                rec: dict[str, Any] | None = rows.get(timeout=max(poll - time.perf_counter(), 0.0))
            except queue.Empty:
                rec = None
            if rec is not None:
                fut = waiting.pop(int(rec["id"]), None)
                if fut is not None:  # else: already reported as failed
                    done.append(fut)
                    yield rec
            if time.perf_counter() >= poll:
                for cid, fut in list(waiting.items()):
                    if fut.status in ("error", "cancelled"):
                        del waiting[cid]
                        exc = fut.exception(timeout=5) if fut.status == "error" else CancelledError("the task was cancelled")
                        yield self._task_failed(fut, by_id[cid], exc)
                for fut in done:
                    fut.release()
                done = []
                poll = time.perf_counter() + self.LOCAL_POLL_S
        for fut in done:
            fut.release()

    def close(self) -> None:
        """Disconnect; stop the LocalCluster if this executor started it."""
        if self.address is None:
            try:
                self.client.run(_close_slots)
            except Exception:  # noqa: BLE001 - shutting down: a worker may already be gone
                pass
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def _close_slots() -> None:
    with _SLOTS_LOCK:
        for slots in _IDLE.values():
            for s in slots:
                s.close()
        _IDLE.clear()


def make(executor: str, workers: int | None = None, *, scheduler: str | None = None, deadline: float | None = None,
         runner: str = DEFAULT_RUNNER) -> SerialExecutor | ProcessExecutor | DaskExecutor:
    """The executor named ``executor``: ``"serial"``, ``"process"`` or ``"dask"``."""
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ConfigurationError(f"workers: expected an integer >= 1, got {workers!r}")
    if deadline is not None and not (isinstance(deadline, (int, float)) and deadline > 0):
        raise ConfigurationError(f"deadline: expected a positive number of seconds, got {deadline!r}")
    if scheduler is not None and executor != "dask":
        raise ConfigurationError(f"scheduler: only with executor 'dask', got executor {executor!r}")
    if executor == "serial":
        return SerialExecutor(deadline=deadline, runner=runner)
    if executor == "process":
        return ProcessExecutor(workers, deadline=deadline, runner=runner)
    if executor == "dask":
        return DaskExecutor(workers, scheduler=scheduler, deadline=deadline, runner=runner)
    raise ConfigurationError(f"executor: expected 'serial', 'process' or 'dask', got {executor!r}")

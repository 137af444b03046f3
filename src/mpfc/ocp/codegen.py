"""Compiled evaluation: C code for the solver's functions, compiled once and cached on disk.

CasADi generates C for every function a solver evaluates (objective, constraints and their
derivatives), the machine's C compiler builds it, and the compiled solver is serialized with
the binary embedded (``jit_serialize="embed"``). The file is keyed by a hash of the NLP, the
solver and its options, the CasADi version and the compiler flags, so a second construction
of the same problem loads in a fraction of a second and a changed problem is rebuilt.
Without a C compiler, the solver is built interpreted and an :class:`~mpfc.MPFCWarning` says so.

Every build says what it did: :class:`BuildInfo` records whether the cache was hit, the
seconds spent generating and compiling C, the size of the generated code and the functions
compiled; a build that takes more than a second prints a progress line on stderr (set
``MPFC_BUILD_PROGRESS=0`` to silence it); :func:`build_count` counts the C compilations of
the process (tests use it to check that a parameter sweep compiles once).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path as FilePath
from typing import Any

import casadi as ca
import numpy as np

from mpfc.errors import ConfigurationError, warn

__all__ = ["BuildInfo", "build_nlpsol", "build_function", "build_functions", "build_recipe", "InPlaceCall", "build_count", "default_cache_dir", "compiler_available",
           "compiler_flags", "OPTIMIZATION_LEVELS", "DEFAULT_OPTIMIZATION"]

OPTIMIZATION_LEVELS = ("-O0", "-O1", "-O2", "-O3", "-Os")
"""The C compiler's optimization levels a build takes (``optimization=``)."""
DEFAULT_OPTIMIZATION = "-O3"
"""The optimization level of mpfc's builds unless the options say otherwise
(:class:`~mpfc.solvers.options.BuildSettings`)."""
CASADI_VERSION: str = str(getattr(ca, "__version__", "unknown"))
"""The CasADi version (part of every cache key)."""


def compiler_flags(optimization: str = DEFAULT_OPTIMIZATION, *, name: str = "optimization") -> tuple[str, ...]:
    """The C compiler's flags of a build at ``optimization`` (part of every cache key): the
    level, ``-march=native`` and ``-fPIC``. A level not in :data:`OPTIMIZATION_LEVELS` is a
    :class:`~mpfc.ConfigurationError` that names ``name``."""
    if not isinstance(optimization, str) or optimization not in OPTIMIZATION_LEVELS:
        raise ConfigurationError(f"{name}: expected one of {', '.join(OPTIMIZATION_LEVELS)}, got {optimization!r}")
    return (optimization, "-march=native", "-fPIC")


def _cpu_id() -> str:
    """The CPU the code is compiled for (``-march=native``): part of every cache key."""
    import platform

    text = platform.machine()
    with contextlib.suppress(OSError):
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith(("model name", "flags")):
                    text += line.strip()
                if text.count(":") >= 2:
                    break
    return text


def default_cache_dir() -> FilePath:
    """``$MPFC_CACHE_DIR``, else ``$XDG_CACHE_HOME/mpfc``, else ``~/.cache/mpfc``."""
    env = os.environ.get("MPFC_CACHE_DIR")
    if env:
        return FilePath(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return FilePath(base) / "mpfc"


def compiler_available() -> str | None:
    """The C compiler CasADi will call (``$CC`` or gcc), or None when there is none."""
    return shutil.which(os.environ.get("CC", "gcc"))


@dataclass(frozen=True)
class BuildInfo:
    """How a solver was built.

    Attributes
    ----------
    compiled
        True when the solver evaluates generated, compiled C code.
    cache_hit
        True when it was loaded from the cache instead of being compiled.
    path
        The cache file (None when interpreted).
    seconds
        Wall time of the construction (s).
    note
        Why a compiled solver was not cached, if it was not (a plugin that CasADi cannot
        deserialize; ``sqp`` avoids that for HPIPM by caching its NLP functions instead).
    compile_seconds
        Wall time spent generating and compiling C code (s); 0 on a cache hit.
    compiler_cpu_seconds
        CPU time of the C compiler's processes (s, user + system): what the compilation
        costs whatever else the machine runs; 0 on a cache hit.
    code_bytes
        Size of the generated C source (bytes); 0 on a cache hit or when interpreted.
    functions
        Names of the functions (or solvers) this build generated C code for.
    """

    compiled: bool
    cache_hit: bool
    path: FilePath | None
    seconds: float
    note: str = ""
    compile_seconds: float = 0.0
    code_bytes: int = 0
    compiler_cpu_seconds: float = 0.0
    functions: tuple[str, ...] = ()

    def summary(self) -> str:
        """One line: interpreted, cache hit, or what was compiled, how much C and how long."""
        if not self.compiled:
            return f"interpreted ({self.seconds:.2f} s)"
        if self.cache_hit:
            return f"cache hit ({self.seconds:.2f} s)"
        what = ", ".join(self.functions) or "code"
        return (f"compiled {what}: {self.code_bytes / 1e3:.0f} kB of C in {self.compile_seconds:.1f} s "
                f"(compiler CPU {self.compiler_cpu_seconds:.1f} s; {self.seconds:.1f} s in all)")

    @classmethod
    def combine(cls, infos: list[BuildInfo], seconds: float) -> BuildInfo:
        """One record for several builds: a cache hit only if every one was; sizes and times add up."""
        if not infos:
            return cls(False, False, None, seconds)
        last = infos[-1]
        return cls(
            compiled=all(b.compiled for b in infos),
            cache_hit=all(b.cache_hit for b in infos),
            path=last.path,
            seconds=seconds,
            note="; ".join(dict.fromkeys(b.note for b in infos if b.note)),
            compile_seconds=sum(b.compile_seconds for b in infos),
            compiler_cpu_seconds=sum(b.compiler_cpu_seconds for b in infos),
            code_bytes=sum(b.code_bytes for b in infos),
            functions=tuple(f for b in infos for f in b.functions),
        )


_BUILDS = 0
_BUILDS_LOCK = threading.Lock()


def _children_cpu() -> float:
    """User + system CPU seconds of this process's finished child processes (the compilers)."""
    import resource

    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return float(ru.ru_utime + ru.ru_stime)


def build_count() -> int:
    """How many times this process has generated and compiled C code (cache misses)."""
    return _BUILDS


def _count_build() -> None:
    global _BUILDS
    with _BUILDS_LOCK:
        _BUILDS += 1


PROGRESS_AFTER = 1.0
"""Seconds after which a running build prints its progress line."""


@contextlib.contextmanager
def _progress(label: str) -> Iterator[dict[str, Any]]:
    """Print ``mpfc: compiling LABEL ...`` on stderr if the build runs longer than a second,
    and then its duration; the caller may put ``size`` (bytes of C) into the yielded dict."""
    state: dict[str, Any] = {"shown": False, "size": 0}
    quiet = os.environ.get("MPFC_BUILD_PROGRESS", "1") == "0"

    def show() -> None:
        state["shown"] = True
        sys.stderr.write(f"mpfc: compiling {label} ...\n")
        sys.stderr.flush()

    timer = threading.Timer(PROGRESS_AFTER, show)
    timer.daemon = True
    t0 = time.perf_counter()
    if not quiet:
        timer.start()
    try:
        yield state
    finally:
        timer.cancel()
        if state["shown"]:
            size = f", {state['size'] / 1e3:.0f} kB of C" if state["size"] else ""
            sys.stderr.write(f"mpfc: compiled {label} in {time.perf_counter() - t0:.1f} s{size}\n")
            sys.stderr.flush()


@contextlib.contextmanager
def _in_directory(path: FilePath) -> Iterator[None]:
    # CasADi writes its JIT source file (and extracts embedded binaries) into the working
    # directory; keep those files in the cache directory instead of the user's.
    old = os.getcwd()
    os.chdir(path)
    try:
        yield
    finally:
        os.chdir(old)


@contextlib.contextmanager
def _scratch(work: FilePath) -> Iterator[FilePath]:
    """A directory of one build's own under ``work``, removed afterwards. A library's C source
    has a fixed name (the library's); several processes may build the same library into one
    cache at once (the workers of a study or of a test run), so each writes its source in a
    directory of its own, compiles it to a unique temporary file and renames that into place
    (atomic: a reader sees the old file or the whole new one, and every writer's is the same)."""
    work.mkdir(parents=True, exist_ok=True)
    path = FilePath(tempfile.mkdtemp(dir=work, prefix="build-"))
    try:
        yield path
    finally:
        shutil.rmtree(path, ignore_errors=True)


def _key(plugin: str, nlp: dict, opts: Mapping[str, Any], flags: Sequence[str]) -> str:
    fn = ca.Function("mpfc_nlp", [nlp["x"], nlp["p"]], [nlp["f"], nlp["g"]])
    h = hashlib.sha256()
    h.update(fn.serialize().encode())
    h.update(plugin.encode())
    h.update(json.dumps(opts, sort_keys=True, default=repr).encode())
    h.update(CASADI_VERSION.encode())
    h.update(" ".join(flags).encode())
    h.update(_cpu_id().encode())
    return h.hexdigest()[:20]


def build_nlpsol(
    name: str,
    plugin: str,
    nlp: dict,
    opts: Mapping[str, Any],
    *,
    compiled: bool,
    cache_dir: str | os.PathLike[str] | None = None,
    iteration_callback: ca.Function | None = None,
    optimization: str = DEFAULT_OPTIMIZATION,
) -> tuple[ca.Function, BuildInfo]:
    """``casadi.nlpsol(name, plugin, nlp, opts)``, compiled and cached when ``compiled``.

    ``iteration_callback``: the solver's ``iteration_callback`` option (a ``casadi.Callback``,
    e.g. the wall-time cap of :mod:`mpfc.solvers.base`). A Python callback cannot be
    serialized into a cached solver, so a compiled solver with one caches its NLP's functions
    instead (``generate_dependencies`` compiled to a shared library) and is constructed from
    that library with the callback: a second construction compiles nothing. ``optimization``:
    the C compiler's level (:data:`OPTIMIZATION_LEVELS`; part of the cache key).
    """
    t0 = time.perf_counter()
    flags = compiler_flags(optimization)
    options = dict(opts)
    if compiled and compiler_available() is None:
        warn("compiled=True but no C compiler was found ($CC or gcc): using interpreted evaluation")
        compiled = False
    if not compiled:
        if iteration_callback is not None:
            options["iteration_callback"] = iteration_callback
        return ca.nlpsol(name, plugin, nlp, options), BuildInfo(False, False, None, time.perf_counter() - t0)
    cache = FilePath(cache_dir) if cache_dir is not None else default_cache_dir()
    cache.mkdir(parents=True, exist_ok=True)
    key = _key(plugin, nlp, options, flags)
    path = cache / f"{name}-{plugin}-{key}.casadi"
    marker = path.with_suffix(".nocache")
    work = cache / "work"
    work.mkdir(exist_ok=True)
    if iteration_callback is not None:
        return _nlpsol_from_library(name, plugin, nlp, options, path.with_suffix(".deps.so"), iteration_callback,
                                    flags, t0)
    if path.exists():
        try:
            with _in_directory(work):
                solver = ca.Function.load(str(path))
            return solver, BuildInfo(True, True, path, time.perf_counter() - t0)
        except RuntimeError:
            path.unlink(missing_ok=True)  # a truncated or foreign file: rebuild it
    options.update(
        {
            "jit": True,
            "compiler": "shell",
            "jit_name": f"mpfc_{key}",
            "jit_temp_suffix": True,
            "jit_serialize": "embed",
            "jit_options": {
                "compiler": os.environ.get("CC", "gcc"),
                "flags": list(flags),
                "directory": str(work) + os.sep,
                "verbose": False,
            },
        }
    )
    t1 = time.perf_counter()
    cpu0 = _children_cpu()
    with _progress(f"{name} ({plugin}, {nlp['x'].numel()} variables)") as prog, _in_directory(work):
        solver = ca.nlpsol(name, plugin, nlp, options)
        # CasADi keeps its generated source until the solver is destroyed: measure it now
        size = sum(f.stat().st_size for f in work.glob(f"mpfc_{key}*.c"))
        prog["size"] = size
    _count_build()
    made: dict[str, Any] = {"compile_seconds": time.perf_counter() - t1, "code_bytes": size, "functions": (name,),
                            "compiler_cpu_seconds": _children_cpu() - cpu0}
    if marker.exists():
        return solver, BuildInfo(True, False, None, time.perf_counter() - t0, marker.read_text(), **made)
    fd, tmp = tempfile.mkstemp(dir=cache, suffix=".tmp")
    os.close(fd)
    solver.save(tmp)
    try:  # a solver CasADi cannot load back is compiled anew each time instead of cached
        with _in_directory(work):
            ca.Function.load(tmp)
    except RuntimeError as exc:
        os.unlink(tmp)
        note = f"not cached: {str(exc).strip().splitlines()[-1][:200]}"
        marker.write_text(note)
        return solver, BuildInfo(True, False, None, time.perf_counter() - t0, note, **made)
    os.replace(tmp, path)  # atomic: a concurrent reader never sees a half-written file
    return solver, BuildInfo(True, False, path, time.perf_counter() - t0, **made)


def _nlpsol_from_library(name: str, plugin: str, nlp: dict, options: dict[str, Any], lib: FilePath,
                         iteration_callback: ca.Function, flags: Sequence[str], t0: float
                         ) -> tuple[ca.Function, BuildInfo]:
    """``nlpsol`` on the compiled library ``lib`` of the NLP's functions (built and cached here
    when missing), with ``iteration_callback``: the cacheable half of a solver whose callback
    is not."""
    import subprocess

    # the library's functions are compiled already: expanding them (to SX) is neither possible nor needed
    opts = {**{k: v for k, v in options.items() if k != "expand"}, "iteration_callback": iteration_callback}
    if lib.exists():
        return ca.nlpsol(name, plugin, str(lib), opts), BuildInfo(True, True, lib, time.perf_counter() - t0)
    cc = compiler_available()
    t1 = time.perf_counter()
    cpu0 = _children_cpu()
    label = f"{name} ({plugin}, {nlp['x'].numel()} variables, NLP functions)"
    with _progress(label) as prog, _scratch(lib.parent / "work") as scratch:
        src = scratch / (lib.name.removesuffix(".so").replace("-", "_").replace(".", "_") + ".c")  # a C identifier
        with _in_directory(scratch):
            ca.nlpsol(name, plugin, nlp, options).generate_dependencies(src.name)
        size = src.stat().st_size
        prog["size"] = size
        fd, tmp = tempfile.mkstemp(dir=lib.parent, suffix=".so.tmp")
        os.close(fd)
        done = subprocess.run([str(cc), *flags, "-shared", str(src), "-o", tmp, "-lm"],
                              capture_output=True, text=True, check=False)
    _count_build()
    made: dict[str, Any] = {"compile_seconds": time.perf_counter() - t1, "code_bytes": size, "functions": (name,),
                            "compiler_cpu_seconds": _children_cpu() - cpu0}
    if done.returncode != 0:
        os.unlink(tmp)
        warn(f"compiling {name}'s NLP functions failed ({done.stderr.strip()[:300]}): using interpreted evaluation")
        return ca.nlpsol(name, plugin, nlp, opts), BuildInfo(False, False, None, time.perf_counter() - t0)
    os.replace(tmp, lib)  # atomic: a concurrent reader never sees a half-written file
    return ca.nlpsol(name, plugin, str(lib), opts), BuildInfo(True, False, lib, time.perf_counter() - t0, **made)


def build_function(
    fn: ca.Function, *, compiled: bool, cache_dir: str | os.PathLike[str] | None = None,
    optimization: str = DEFAULT_OPTIMIZATION,
) -> tuple[ca.Function, BuildInfo]:
    """``fn`` itself, or its generated C compiled to a shared library (cached by a hash of ``fn``)."""
    fns, info = build_functions([fn], compiled=compiled, cache_dir=cache_dir, optimization=optimization)
    return fns[0], info


def build_functions(
    fns: Sequence[ca.Function], *, compiled: bool, cache_dir: str | os.PathLike[str] | None = None,
    optimization: str = DEFAULT_OPTIMIZATION,
) -> tuple[list[ca.Function], BuildInfo]:
    """``fns`` themselves, or their generated C compiled into one shared library (cached by a
    hash of all of them).

    One C file for all: the functions they call in common (a back-end's per-stage functions,
    called by several of its functions) are generated and compiled once. ``optimization``: the
    C compiler's level (:data:`OPTIMIZATION_LEVELS`; part of the cache key).
    """
    t0 = time.perf_counter()
    flags = compiler_flags(optimization)
    fns = list(fns)
    cc = compiler_available() if compiled else None
    if compiled and cc is None:
        warn("compiled=True but no C compiler was found ($CC or gcc): using interpreted evaluation")
    if cc is None:
        return fns, BuildInfo(False, False, None, time.perf_counter() - t0)
    h = hashlib.sha256()
    for fn in fns:
        h.update(fn.serialize().encode())
    names = tuple(fn.name() for fn in fns)
    lib = _library(names, h, cache_dir, flags)
    if lib.exists():
        return [ca.external(n, str(lib)) for n in names], BuildInfo(True, True, lib, time.perf_counter() - t0)
    return _compile(fns, lib, cc, flags, t0)


def _library(names: Sequence[str], h: Any, cache_dir: str | os.PathLike[str] | None, flags: Sequence[str]) -> FilePath:
    """The cache file of the library of ``names`` whose key is the hash ``h`` (finished here with
    the CasADi version, the flags and the CPU)."""
    cache = FilePath(cache_dir) if cache_dir is not None else default_cache_dir()
    cache.mkdir(parents=True, exist_ok=True)
    h.update(CASADI_VERSION.encode())
    h.update(" ".join(flags).encode())
    h.update(_cpu_id().encode())
    key = h.hexdigest()[:20]
    label = names[0] if len(names) == 1 else f"{names[0]}_and_{len(names) - 1}"  # a C identifier
    return cache / f"{label}_{key}.so"


def build_recipe(
    names: Sequence[str], recipe: bytes, make: Callable[[], Sequence[ca.Function]], *, compiled: bool,
    cache_dir: str | os.PathLike[str] | None = None, optimization: str = DEFAULT_OPTIMIZATION,
) -> tuple[list[ca.Function], BuildInfo]:
    """:func:`build_functions` of ``make()``, cached by ``recipe`` instead of by the functions:
    a cache hit loads the library without calling ``make``.

    For functions whose construction costs more than loading them (the Riccati back-ends'
    expanded interior point: 1.2-1.9 s of expansion and hashing at N = 20 on every
    construction). ``recipe`` must determine ``make()``'s functions completely (the source
    of the code that builds them and every input it reads); ``names`` are their names, in
    order. Interpreted, or without a C compiler, this is ``make()`` itself.
    """
    t0 = time.perf_counter()
    flags = compiler_flags(optimization)
    cc = compiler_available() if compiled else None
    if cc is not None:
        h = hashlib.sha256(b"recipe")
        h.update(recipe)
        h.update(repr(tuple(names)).encode())
        lib = _library(tuple(names), h, cache_dir, flags)
        if lib.exists():
            return [ca.external(n, str(lib)) for n in names], BuildInfo(True, True, lib, time.perf_counter() - t0)
    fns = list(make())
    if [fn.name() for fn in fns] != list(names):
        raise ValueError(f"build_recipe: make() gave {[fn.name() for fn in fns]}, expected {list(names)}")
    if cc is None:
        return build_functions(fns, compiled=compiled, cache_dir=cache_dir, optimization=optimization)
    return _compile(fns, lib, cc, flags, t0)


def _compile(fns: list[ca.Function], lib: FilePath, cc: str, flags: Sequence[str], t0: float
             ) -> tuple[list[ca.Function], BuildInfo]:
    """Generate ``fns``' C into one file and compile it to ``lib`` (atomically)."""
    import subprocess

    cache = lib.parent
    names = tuple(fn.name() for fn in fns)
    t1 = time.perf_counter()
    cpu0 = _children_cpu()
    with _progress(", ".join(names)) as prog, _scratch(cache / "work") as scratch:
        src = scratch / f"{lib.stem}.c"
        with _in_directory(scratch):
            gen = ca.CodeGenerator(src.name)
            for fn in fns:
                gen.add(fn)
            gen.generate()
        size = src.stat().st_size
        prog["size"] = size
        fd, tmp = tempfile.mkstemp(dir=cache, suffix=".so.tmp")
        os.close(fd)
        cmd = [cc, *flags, "-shared", str(src), "-o", tmp, "-lm"]
        done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    _count_build()
    made: dict[str, Any] = {"compile_seconds": time.perf_counter() - t1, "code_bytes": size, "functions": names,
                            "compiler_cpu_seconds": _children_cpu() - cpu0}
    if done.returncode != 0:
        os.unlink(tmp)
        warn(f"compiling {', '.join(names)} failed ({done.stderr.strip()[:300]}): using interpreted evaluation")
        return fns, BuildInfo(False, False, None, time.perf_counter() - t0)
    os.replace(tmp, lib)  # atomic: a concurrent reader never sees a half-written file
    return [ca.external(n, str(lib)) for n in names], BuildInfo(True, False, lib, time.perf_counter() - t0, **made)


class InPlaceCall:
    """A CasADi Function called on NumPy arrays in place, without conversions.

    ``args[i]`` and ``res[i]`` are float arrays of the i-th input's and output's nonzeros,
    bound once to a :meth:`casadi.Function.buffer`; ``call()`` evaluates the function on what
    ``args`` hold now and writes ``res``. A call from Python with NumPy or DM arguments
    converts every argument and result (~8 us per argument); this one costs
    about a microsecond. Pass ``args`` (or ``res``) entries to share an array with another
    call (e.g. one function's output as another's input); ``None`` allocates it.
    """

    def __init__(self, fn: ca.Function, args: Sequence[np.ndarray | None] | None = None,
                 res: Sequence[np.ndarray | None] | None = None) -> None:
        self.fn = fn
        given_a = list(args) if args is not None else [None] * fn.n_in()
        given_r = list(res) if res is not None else [None] * fn.n_out()
        self.args = [np.zeros(fn.nnz_in(i)) if a is None else a for i, a in enumerate(given_a)]
        self.res = [np.zeros(fn.nnz_out(i)) if r is None else r for i, r in enumerate(given_r)]
        for i, a in enumerate(self.args):
            if a.dtype != np.float64 or a.size != fn.nnz_in(i) or not a.flags.c_contiguous:
                raise ValueError(f"{fn.name()}: input {i} needs a contiguous float array of {fn.nnz_in(i)}")
        for i, r in enumerate(self.res):
            if r.dtype != np.float64 or r.size != fn.nnz_out(i) or not r.flags.c_contiguous:
                raise ValueError(f"{fn.name()}: output {i} needs a contiguous float array of {fn.nnz_out(i)}")
        self._buffer, self._eval = fn.buffer()
        for i, a in enumerate(self.args):
            self._buffer.set_arg(i, memoryview(a))  # type: ignore[call-arg, arg-type]  # (SWIG takes the size from it)
        for i, r in enumerate(self.res):
            self._buffer.set_res(i, memoryview(r))  # type: ignore[call-arg, arg-type]

    def call(self) -> None:
        """Evaluate on ``args`` into ``res``; raises if the function reports an error."""
        self._eval()
        if self._buffer.ret():
            raise RuntimeError(f"{self.fn.name()} returned error {self._buffer.ret()}")

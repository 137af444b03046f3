"""Compiled evaluation: C code for the solver's functions, compiled once and cached on disk.

CasADi generates C for every function a solver evaluates (objective, constraints and their
derivatives), the machine's C compiler builds it, and the compiled solver is serialized with
the binary embedded (``jit_serialize="embed"``). The file is keyed by a hash of the NLP, the
solver and its options, the CasADi version and the compiler flags, so a second construction
of the same problem loads in a fraction of a second and a changed problem is rebuilt.
Without a C compiler, the solver is built interpreted and an :class:`~mpfc.MPFCWarning` says so.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path as FilePath
from typing import Any

import casadi as ca

from .errors import warn

__all__ = ["BuildInfo", "build_nlpsol", "build_function", "default_cache_dir", "compiler_available"]

FLAGS = ("-O3", "-march=native", "-fPIC")
CASADI_VERSION: str = str(getattr(ca, "__version__", "unknown"))
"""The CasADi version (part of every cache key)."""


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
        Why a compiled solver was not cached, if it was not (e.g. a plugin that CasADi
        cannot deserialize, such as HPIPM inside sqpmethod in CasADi 3.8.2).
    """

    compiled: bool
    cache_hit: bool
    path: FilePath | None
    seconds: float
    note: str = ""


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


def _key(plugin: str, nlp: dict, opts: Mapping[str, Any]) -> str:
    fn = ca.Function("mpfc_nlp", [nlp["x"], nlp["p"]], [nlp["f"], nlp["g"]])
    h = hashlib.sha256()
    h.update(fn.serialize().encode())
    h.update(plugin.encode())
    h.update(json.dumps(opts, sort_keys=True, default=repr).encode())
    h.update(CASADI_VERSION.encode())
    h.update(" ".join(FLAGS).encode())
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
) -> tuple[ca.Function, BuildInfo]:
    """``casadi.nlpsol(name, plugin, nlp, opts)``, compiled and cached when ``compiled``."""
    import time

    t0 = time.perf_counter()
    options = dict(opts)
    if compiled and compiler_available() is None:
        warn("compiled=True but no C compiler was found ($CC or gcc): using interpreted evaluation")
        compiled = False
    if not compiled:
        return ca.nlpsol(name, plugin, nlp, options), BuildInfo(False, False, None, time.perf_counter() - t0)
    cache = FilePath(cache_dir) if cache_dir is not None else default_cache_dir()
    cache.mkdir(parents=True, exist_ok=True)
    key = _key(plugin, nlp, options)
    path = cache / f"{name}-{plugin}-{key}.casadi"
    marker = path.with_suffix(".nocache")
    work = cache / "work"
    work.mkdir(exist_ok=True)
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
                "flags": list(FLAGS),
                "directory": str(work) + os.sep,
                "verbose": False,
            },
        }
    )
    with _in_directory(work):
        solver = ca.nlpsol(name, plugin, nlp, options)
    if marker.exists():
        return solver, BuildInfo(True, False, None, time.perf_counter() - t0, marker.read_text())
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
        return solver, BuildInfo(True, False, None, time.perf_counter() - t0, note)
    os.replace(tmp, path)  # atomic: a concurrent reader never sees a half-written file
    return solver, BuildInfo(True, False, path, time.perf_counter() - t0)


def build_function(
    fn: ca.Function, *, compiled: bool, cache_dir: str | os.PathLike[str] | None = None
) -> tuple[ca.Function, BuildInfo]:
    """``fn`` itself, or its generated C compiled to a shared library (cached by a hash of ``fn``)."""
    import subprocess
    import time

    t0 = time.perf_counter()
    cc = compiler_available() if compiled else None
    if compiled and cc is None:
        warn("compiled=True but no C compiler was found ($CC or gcc): using interpreted evaluation")
    if cc is None:
        return fn, BuildInfo(False, False, None, time.perf_counter() - t0)
    cache = FilePath(cache_dir) if cache_dir is not None else default_cache_dir()
    cache.mkdir(parents=True, exist_ok=True)
    h = hashlib.sha256()
    h.update(fn.serialize().encode())
    h.update(CASADI_VERSION.encode())
    h.update(" ".join(FLAGS).encode())
    h.update(_cpu_id().encode())
    key = h.hexdigest()[:20]
    lib = cache / f"{fn.name()}_{key}.so"
    if lib.exists():
        return ca.external(fn.name(), str(lib)), BuildInfo(True, True, lib, time.perf_counter() - t0)
    work = cache / "work"
    work.mkdir(exist_ok=True)
    src = f"{fn.name()}_{key}.c"
    with _in_directory(work):
        fn.generate(src)
    fd, tmp = tempfile.mkstemp(dir=cache, suffix=".so.tmp")
    os.close(fd)
    cmd = [cc, *FLAGS, "-shared", str(work / src), "-o", tmp, "-lm"]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    (work / src).unlink(missing_ok=True)
    if done.returncode != 0:
        os.unlink(tmp)
        warn(f"compiling {fn.name()} failed ({done.stderr.strip()[:300]}): using interpreted evaluation")
        return fn, BuildInfo(False, False, None, time.perf_counter() - t0)
    os.replace(tmp, lib)
    return ca.external(fn.name(), str(lib)), BuildInfo(True, False, lib, time.perf_counter() - t0)

"""Build feedback: what is compiled, how long, how big, how often."""

from __future__ import annotations

import os
from typing import Any

import casadi as ca
import numpy as np
import pytest

import mpfc
from mpfc.models.paper_robot import ROBOT_X0, robot_problem
from mpfc.ocp import codegen
from mpfc.solvers.base import _WallCap


def _small_function(scale: float) -> ca.Function:
    x = ca.SX.sym("x", 3)
    return ca.Function("mpfc_test_small", [x], [scale * ca.sin(x) + ca.sumsqr(x)])


def _small_nlp() -> dict:
    x, p = ca.SX.sym("x", 2), ca.SX.sym("p", 2)
    return {"x": x, "p": p, "f": ca.sumsqr(x - p), "g": x[0] + x[1]}


def test_build_reports_what_it_compiled_and_counts_it(tmp_path, monkeypatch, capfd):
    monkeypatch.setattr(codegen, "PROGRESS_AFTER", 0.0)  # every build shows its progress line
    monkeypatch.delenv("MPFC_BUILD_PROGRESS", raising=False)
    before = codegen.build_count()
    fn, cold = codegen.build_function(_small_function(2.0), compiled=True, cache_dir=tmp_path)
    err = capfd.readouterr().err
    assert cold.compiled and not cold.cache_hit and cold.functions == ("mpfc_test_small",)
    assert codegen.build_count() == before + 1
    assert cold.code_bytes > 1000  # measured: about 4 kB of C
    assert 0 < cold.compile_seconds <= cold.seconds
    assert "mpfc: compiling mpfc_test_small" in err and "kB of C" in err
    assert "kB of C" in cold.summary()
    np.testing.assert_allclose(np.asarray(fn([0.1, 0.2, 0.3])).ravel(),
                               2 * np.sin([0.1, 0.2, 0.3]) + 0.14, atol=1e-12)
    _, warm = codegen.build_function(_small_function(2.0), compiled=True, cache_dir=tmp_path)
    assert warm.cache_hit and codegen.build_count() == before + 1
    assert warm.code_bytes == 0 and warm.compile_seconds == 0.0
    assert warm.summary().startswith("cache hit")
    assert "compiling" not in capfd.readouterr().err
    _, other = codegen.build_function(_small_function(3.0), compiled=True, cache_dir=tmp_path)
    assert not other.cache_hit and codegen.build_count() == before + 2


def test_nlpsol_build_reports_its_code(tmp_path, monkeypatch, capfd):
    monkeypatch.setattr(codegen, "PROGRESS_AFTER", 0.0)
    monkeypatch.setenv("MPFC_BUILD_PROGRESS", "0")  # silenced
    before = codegen.build_count()
    opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes"}
    solver, build = codegen.build_nlpsol("mpfc_test_nlp", "ipopt", _small_nlp(), opts, compiled=True,
                                         cache_dir=tmp_path)
    assert build.compiled and not build.cache_hit and build.functions == ("mpfc_test_nlp",)
    assert build.code_bytes > 1000 and codegen.build_count() == before + 1
    assert "mpfc:" not in capfd.readouterr().err
    np.testing.assert_allclose(np.asarray(solver(x0=0, p=[1, 2], lbg=-1, ubg=1)["x"]).ravel(), [0, 1], atol=1e-7)
    _, again = codegen.build_nlpsol("mpfc_test_nlp", "ipopt", _small_nlp(), opts, compiled=True, cache_dir=tmp_path)
    assert again.cache_hit and codegen.build_count() == before + 1


def test_a_compiled_nlpsol_with_an_iteration_callback_calls_it_and_compiles_once(tmp_path, monkeypatch):
    # the warm capped IPOPT of the ipopt back-end passes its wall cap as the iteration callback:
    # compiled, the solver must call it (a serialized solver loaded from disk would not have it),
    # and a second construction must load the compiled NLP functions instead of compiling again
    monkeypatch.setenv("MPFC_BUILD_PROGRESS", "0")
    seen = []

    class Count(_WallCap):  # the back-ends' callback, counting its calls instead of stopping
        def eval(self, arg):
            seen.append(1)
            return [0]

    opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes", "expand": True}  # as the back-ends
    count = Count(_small_nlp(), cap=1e9)
    before = codegen.build_count()
    for hit in (False, True):
        solver, build = codegen.build_nlpsol("mpfc_test_cb", "ipopt", _small_nlp(), opts, compiled=True,
                                             cache_dir=tmp_path, iteration_callback=count)
        assert build.compiled and build.cache_hit is hit and build.path is not None and build.path.exists()
        del seen[:]
        np.testing.assert_allclose(np.asarray(solver(x0=0, p=[1, 2], lbg=-1, ubg=1)["x"]).ravel(), [0, 1],
                                   atol=1e-7)
        assert seen, "the compiled solver never called its iteration callback"
    assert codegen.build_count() == before + 1
    assert not list(tmp_path.glob("mpfc_test_cb-*.casadi"))


def test_combined_builds_add_up():
    a = codegen.BuildInfo(True, False, None, 2.0, compile_seconds=1.5, code_bytes=100, functions=("a",))
    b = codegen.BuildInfo(True, True, None, 0.1)
    both = codegen.BuildInfo.combine([a, b], 2.2)
    assert both.compiled and not both.cache_hit
    assert both.functions == ("a",) and both.code_bytes == 100 and both.compile_seconds == 1.5
    assert codegen.BuildInfo.combine([b, b], 0.2).cache_hit
    assert not codegen.BuildInfo.combine([], 0.0).compiled


def test_interpreted_controller_says_so():
    c = mpfc.Controller(robot_problem(horizon=3), options=mpfc.SolverOptions(backend="rti"))
    assert not c.build.compiled and c.build.summary().startswith("interpreted")
    assert c.build.code_bytes == 0
    assert c.step(ROBOT_X0).success


def test_functions_built_together_share_one_library(tmp_path):
    """One C file and one library for a back-end's functions: a function they both call is
    generated once; the second construction loads all of them from the cache."""
    inner = _small_function(2.0)
    x = ca.SX.sym("x", 3)
    a = ca.Function("mpfc_test_a", [x], [inner(x) + 1])
    b = ca.Function("mpfc_test_b", [x], [2 * inner(x)])
    before = codegen.build_count()
    (fa, fb), cold = codegen.build_functions([a, b], compiled=True, cache_dir=tmp_path)
    assert cold.functions == ("mpfc_test_a", "mpfc_test_b") and codegen.build_count() == before + 1
    assert cold.compiler_cpu_seconds > 0  # the compiler's own CPU time, measured on its process
    v = [0.1, 0.2, 0.3]
    np.testing.assert_allclose(np.asarray(fa(v)).ravel(), np.asarray(inner(v)).ravel() + 1, atol=1e-12)
    np.testing.assert_allclose(np.asarray(fb(v)).ravel(), 2 * np.asarray(inner(v)).ravel(), atol=1e-12)
    _, warm = codegen.build_functions([a, b], compiled=True, cache_dir=tmp_path)
    assert warm.cache_hit and codegen.build_count() == before + 1
    assert len(list(tmp_path.glob("*.so"))) == 1


@pytest.mark.slow
def test_sqp_with_hpipm_is_cached(tmp_path):
    """sqpmethod with HPIPM cannot be saved by CasADi 3.8.2; its NLP functions are compiled into
    one cached library instead, so that a second construction compiles nothing."""
    opts = mpfc.SolverOptions(backend="sqp", compiled=True, cache_dir=tmp_path)
    before = codegen.build_count()
    cold = mpfc.Controller(robot_problem(horizon=3), options=opts)
    # the sqp library, and the compiled projection (8a) of every compiled controller
    assert not cold.build.cache_hit and codegen.build_count() > before
    assert "nlp_jac_fg" in cold.build.functions  # the stage-wise NLP library (mpfc.solvers.stagewise)
    built = codegen.build_count()
    warm = mpfc.Controller(robot_problem(horizon=3), options=opts)
    assert warm.build.cache_hit and codegen.build_count() == built  # nothing compiled again
    a, b = (mpfc.simulate(c, ROBOT_X0, duration=0.5, stop_at_end=False) for c in (cold, warm))
    assert a.success and b.success
    np.testing.assert_allclose(a.u, b.u, rtol=0, atol=1e-12)


def test_a_recipe_cache_hit_does_not_make_the_functions(tmp_path):
    """build_recipe keys the library by what the functions are made from: a second build with
    the same recipe loads it without calling make(); another recipe compiles again."""
    made = []

    def make(scale: float):
        def fns():
            made.append(scale)
            return [_small_function(scale)]
        return fns

    before = codegen.build_count()
    (f1,), cold = codegen.build_recipe(("mpfc_test_small",), b"two", make(2.0), compiled=True, cache_dir=tmp_path)
    assert not cold.cache_hit and made == [2.0] and codegen.build_count() == before + 1
    (f2,), warm = codegen.build_recipe(("mpfc_test_small",), b"two", make(2.0), compiled=True, cache_dir=tmp_path)
    assert warm.cache_hit and made == [2.0] and codegen.build_count() == before + 1  # make() not called
    np.testing.assert_allclose(np.asarray(f2([0.1, 0.2, 0.3])).ravel(), np.asarray(f1([0.1, 0.2, 0.3])).ravel(),
                               rtol=0, atol=0)
    _, other = codegen.build_recipe(("mpfc_test_small",), b"three", make(3.0), compiled=True, cache_dir=tmp_path)
    assert not other.cache_hit and made == [2.0, 3.0]
    with pytest.raises(ValueError, match="expected"):
        codegen.build_recipe(("mpfc_test_other",), b"x", make(2.0), compiled=True, cache_dir=tmp_path)
    (fi,), interp = codegen.build_recipe(("mpfc_test_small",), b"two", make(2.0), compiled=False)
    assert not interp.compiled and made[-1] == 2.0 and fi.class_name() == "SXFunction"


@pytest.mark.slow
def test_the_riccati_recipe_covers_structure_not_parameters(monkeypatch):
    """The Riccati back-ends' cache key (riccati_recipe.sqp_recipe) changes with the horizon,
    the interior point's iteration count, the step (a constant of the code) and the inlining
    threshold, and stays the same for a changed weight (a parameter of the code)."""
    from mpfc.solvers import riccati_qp
    from mpfc.solvers.riccati_recipe import sqp_recipe

    def tr_of(**kw):
        return mpfc.Controller(robot_problem(**kw), options=mpfc.SolverOptions(backend="rti")).transcription

    base = tr_of(horizon=4)
    key = sqp_recipe(base, 50)
    assert key == sqp_recipe(tr_of(horizon=4), 50)
    assert key != sqp_recipe(base, 40)
    assert key != sqp_recipe(tr_of(horizon=5), 50)
    assert key != sqp_recipe(tr_of(horizon=4, dt=0.05), 50)
    tuned = mpfc.Controller(robot_problem(horizon=4), options=mpfc.SolverOptions(backend="rti"))
    assert tuned.update(Q=[1e4, 1e4, 1e4, 1.0])  # reused code
    assert sqp_recipe(tuned.transcription, 50) == key
    assert sqp_recipe(base, 50, inline_max=riccati_qp.INLINE_MAX_HORIZON) == key
    assert sqp_recipe(base, 50, inline_max=0) != key


@pytest.mark.parametrize("backend", ["riccati", "rti"])
@pytest.mark.slow
def test_a_riccati_cache_hit_builds_no_symbolic_functions(tmp_path, monkeypatch, backend):
    """A second construction of the same structure loads the compiled library without
    building the expanded interior point (build_sqp_iteration: 1.2-1.9 s at N = 20, the
    warm construction's largest part), and steps exactly as the first."""
    from mpfc.solvers import riccati_sqp

    calls = []
    real = riccati_sqp.build_sqp_iteration
    monkeypatch.setattr(riccati_sqp, "build_sqp_iteration", lambda *a, **k: calls.append(1) or real(*a, **k))
    opts = mpfc.SolverOptions(backend=backend, compiled=True, cache_dir=tmp_path)
    cold = mpfc.Controller(robot_problem(horizon=3), options=opts)
    assert not cold.build.cache_hit and len(calls) == 1
    built = codegen.build_count()
    warm = mpfc.Controller(robot_problem(horizon=3), options=opts)
    assert warm.build.cache_hit and len(calls) == 1 and codegen.build_count() == built
    a, b = (mpfc.simulate(c, ROBOT_X0, duration=0.5, stop_at_end=False) for c in (cold, warm))
    assert a.success and b.success
    np.testing.assert_allclose(a.u, b.u, rtol=0, atol=0)


@pytest.mark.parametrize("backend", ["riccati", "rti"])
@pytest.mark.slow
def test_the_compiled_riccati_code_is_flat_in_the_horizon(backend, monkeypatch):
    """What the compiled Riccati back-ends build does not grow with N: the per-stage functions
    are called in loops at every horizon (only the index tables grow). Measured
    (generation only, robot): rti 301 kB at N = 20 and 417 kB at N = 80; with the stages
    inlined up to N = 30, as before, 1041 kB at N = 20 (51-54 s of gcc)."""
    from mpfc.solvers import riccati_sqp

    made = {}

    def generate_only(names, recipe, make, **kw):
        fns = list(make())
        gen = ca.CodeGenerator("mpfc_size_probe.c")
        for fn in fns:
            gen.add(fn)
        made["bytes"] = len(gen.dump())
        return fns, codegen.BuildInfo(False, False, None, 0.0)

    monkeypatch.setattr(riccati_sqp, "build_recipe", generate_only)
    pick = (lambda it: (it.rti_preparation, it.rti_feedback)) if backend == "rti" else \
        (lambda it: (it.linearize, it.iterate, it.merit))
    sizes = {}
    for n in (10, 20, 40):
        tr = mpfc.Controller(robot_problem(horizon=n), options=mpfc.SolverOptions(backend=backend)).transcription
        riccati_sqp._sqp_functions(tr, mpfc.SolverOptions(backend=backend, compiled=True), pick, ())
        sizes[n] = made["bytes"]
    assert sizes[20] < 500_000, sizes
    assert sizes[20] < 1.2 * sizes[10] and sizes[40] < 1.2 * sizes[20], sizes


def test_the_optimization_level_is_checked_and_keys_the_cache(tmp_path):
    """BuildSettings.optimization sets gcc's -O level of a build and is part of its cache key: a
    second level compiles again, the first one's library is found again; a wrong level is a
    ConfigurationError naming the option and what it takes (never an import failure)."""
    from mpfc.solvers import BuildSettings
    from mpfc.solvers.options import options_from_keys

    _, o3 = codegen.build_function(_small_function(2.0), compiled=True, cache_dir=tmp_path)
    _, o1 = codegen.build_function(_small_function(2.0), compiled=True, cache_dir=tmp_path, optimization="-O1")
    _, o3_again = codegen.build_function(_small_function(2.0), compiled=True, cache_dir=tmp_path, optimization="-O3")
    assert not o3.cache_hit and not o1.cache_hit and o3_again.cache_hit
    assert o1.path != o3.path and o3_again.path == o3.path
    assert codegen.compiler_flags("-O1")[0] == "-O1"
    with pytest.raises(mpfc.ConfigurationError, match=r"build.optimization: expected one of -O0, -O1, -O2, -O3, -Os, got '-O9'"):
        mpfc.SolverOptions(build=BuildSettings(optimization="-O9"))
    with pytest.raises(mpfc.ConfigurationError, match=r"^optimization: expected one of .*got 3"):
        codegen.build_function(_small_function(2.0), compiled=True, cache_dir=tmp_path, optimization=3)
    with pytest.raises(mpfc.ConfigurationError, match=r"solver.optimization: expected one of .*got '-O9'"):
        options_from_keys({"optimization": "-O9"})
    with pytest.raises(mpfc.ConfigurationError, match=r"build.inline_max_horizon: expected an integer >= 0, got -1"):
        BuildSettings(inline_max_horizon=-1)


@pytest.mark.parametrize("backend", ["ipopt", "fatrop"])
def test_the_nlpsol_back_ends_build_at_the_options_level(backend, monkeypatch, line10):
    """IPOPT's compiled solver (and FATROP's where it is not built stage by stage) is compiled at
    BuildSettings.optimization, as every other build is (here without compiling: the level the
    build is asked for)."""
    from mpfc.solvers import BuildSettings, nlpsol

    asked = []
    real = nlpsol.build_nlpsol

    def build(*args: Any, **kwargs: Any) -> Any:
        asked.append(kwargs.get("optimization"))
        return real(*args, **{**kwargs, "compiled": False})

    monkeypatch.setattr(nlpsol, "build_nlpsol", build)
    monkeypatch.setattr(nlpsol, "stagewise_supported", lambda tr: False)
    tr = mpfc.Controller(line10(3), options=mpfc.SolverOptions(backend=backend)).transcription
    cls = {"ipopt": nlpsol.IpoptBackend, "fatrop": nlpsol.FatropBackend}[backend]
    cls(tr, mpfc.SolverOptions(backend=backend, compiled=True, build=BuildSettings(optimization="-O1")))
    assert asked[-1] == "-O1"


def test_the_same_options_build_the_same_code_in_every_process(tmp_path):
    """No environment variable decides the generated code: a process with the old variables set
    to other values finds the library of this one's default options in the cache."""
    import subprocess
    import sys

    opts = mpfc.SolverOptions(backend="rti", compiled=True, cache_dir=str(tmp_path))
    here = mpfc.Controller(robot_problem(horizon=3), options=opts).build
    code = ("import mpfc; from mpfc.models.paper_robot import robot_problem; "
            f"o = mpfc.SolverOptions(backend='rti', compiled=True, cache_dir={str(tmp_path)!r}); "
            "b = mpfc.Controller(robot_problem(horizon=3), options=o).build; print(b.cache_hit, b.path)")
    env = {**os.environ, "MPFC_OPT": "-O9", "MPFC_RICCATI_INLINE_MAX": "0", "MPFC_RICCATI_COMPILED_INLINE_MAX": "30"}
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["True", str(here.path)]


# One process of the test below, in two rounds: it builds a library of two functions and an
# IPOPT solver on compiled NLP functions into the shared cache and evaluates both (one JSON line
# per round). Round 0 starts when both processes are ready; in round 1 the second process
# starts while the first one's compiler runs (its temporary library exists).
_BUILDER = r"""
import json, sys, time
from pathlib import Path
import casadi as ca
from mpfc.ocp import codegen
from mpfc.solvers.base import _WallCap

cache, me = Path(sys.argv[1]), sys.argv[2]
x, p = ca.SX.sym("x", 12), ca.SX.sym("p", 2)
for r in range(2):
    terms = sum(ca.sin(x[i] * x[j] + i - j + r) for i in range(12) for j in range(12))  # some C to generate
    fa, fb = ca.Function("mpfc_race_a", [x], [terms]), ca.Function("mpfc_race_b", [x], [ca.jacobian(terms, x)])
    nlp = {"x": x[:2], "p": p, "f": ca.sumsqr(x[:2] - p) + r * x[0] ** 4, "g": x[0] + x[1]}
    opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes", "expand": True}
    cap = _WallCap(nlp, cap=1e9)  # (kept alive: the solver calls it)
    (cache / f"ready-{r}-{me}").touch()
    deadline = time.monotonic() + 120
    wait = (lambda: len(list(cache.glob("ready-0-*"))) < 2) if r == 0 else (lambda: not list(cache.glob("*.so.tmp")))
    while (r == 0 or me == "1") and wait() and time.monotonic() < deadline:
        time.sleep(0.0005)
    (ga, gb), lib = codegen.build_functions([fa, fb], compiled=True, cache_dir=cache)
    solver, deps = codegen.build_nlpsol("mpfc_race_nlp", "ipopt", nlp, opts, compiled=True, cache_dir=cache,
                                        iteration_callback=cap)
    print(json.dumps({"compiled": [lib.compiled, deps.compiled], "a": float(ga([0.1] * 12)),
                      "b": float(gb([0.1] * 12).full().sum()),
                      "f": float(solver(x0=0, p=[1, 2], lbg=-1, ubg=1)["f"])}), flush=True)
"""


@pytest.mark.slow
def test_processes_building_the_same_library_at_once_each_get_it_whole(tmp_path):
    """Two processes build the same library and the same solver's NLP functions into one cache
    at the same moment, as the workers of a test run or of a study do: each writes its C source
    in a directory of its own and renames its result into place, so each compiles, loads and
    evaluates the right code, and the cache ends with one file of each and no leftovers."""
    import json
    import subprocess
    import sys

    env = {**os.environ, "MPFC_BUILD_PROGRESS": "0"}
    procs = [subprocess.Popen([sys.executable, "-c", _BUILDER, str(tmp_path), str(i)], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for i in range(2)]
    outs = [p.communicate(timeout=300) for p in procs]
    for p, (_, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, err[-3000:]
        assert "interpreted" not in err and "failed" not in err, err[-3000:]
    x, p = ca.SX.sym("x", 12), ca.SX.sym("p", 2)
    for r in range(2):
        terms = sum(ca.sin(x[i] * x[j] + i - j + r) for i in range(12) for j in range(12))
        a, b = (float(v) for v in ca.Function("f", [x], [terms, ca.sum2(ca.jacobian(terms, x))])([0.1] * 12))
        nlp = {"x": x[:2], "p": p, "f": ca.sumsqr(x[:2] - p) + r * x[0] ** 4, "g": x[0] + x[1]}
        f = float(ca.nlpsol("s", "ipopt", nlp, {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes"})(
            x0=0, p=[1, 2], lbg=-1, ubg=1)["f"])
        for out, _ in outs:
            got = json.loads(out.splitlines()[r])
            assert got["compiled"] == [True, True]
            assert got["a"] == pytest.approx(a, rel=1e-12) and got["b"] == pytest.approx(b, rel=1e-12)
            assert got["f"] == pytest.approx(f, rel=1e-6, abs=1e-9)
    assert len(list(tmp_path.glob("mpfc_race_a_and_1_*.so"))) == 2
    assert len(list(tmp_path.glob("mpfc_race_nlp-ipopt-*.deps.so"))) == 2
    assert not list(tmp_path.glob("*.tmp")) and not list((tmp_path / "work").iterdir())


@pytest.mark.parametrize("what", ["library", "nlp functions"])
def test_a_build_of_the_same_code_while_this_one_compiles_does_not_disturb_it(tmp_path, monkeypatch, what):
    """Another builder of the same library (another process, here a build made from inside this
    one's compiler call) writes, compiles and cleans up its C source between this build's writing
    its source and compiling it: each has its own source, so both compile (a lost source would
    fail the compiler, and the build would warn and fall back to interpreted evaluation)."""
    import subprocess

    monkeypatch.setenv("MPFC_BUILD_PROGRESS", "0")
    opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes", "expand": True}
    cap = _WallCap(_small_nlp(), cap=1e9)

    def build() -> tuple[Any, codegen.BuildInfo]:
        if what == "library":
            return codegen.build_function(_small_function(2.0), compiled=True, cache_dir=tmp_path)
        return codegen.build_nlpsol("mpfc_test_twice", "ipopt", _small_nlp(), opts, compiled=True,
                                    cache_dir=tmp_path, iteration_callback=cap)

    real, inner, started = subprocess.run, [], []

    def run(*args: Any, **kwargs: Any) -> Any:
        if not started:
            started.append(True)
            inner.append(build())
        return real(*args, **kwargs)

    monkeypatch.setattr(subprocess, "run", run)
    fn, outer = build()
    assert inner and inner[0][1].compiled and not inner[0][1].cache_hit
    assert outer.compiled and not outer.cache_hit and outer.path == inner[0][1].path
    if what == "library":
        np.testing.assert_allclose(np.asarray(fn([0.1, 0.2, 0.3])).ravel(), 2 * np.sin([0.1, 0.2, 0.3]) + 0.14,
                                   atol=1e-12)
    else:
        np.testing.assert_allclose(np.asarray(fn(x0=0, p=[1, 2], lbg=-1, ubg=1)["x"]).ravel(), [0, 1], atol=1e-7)
    assert not list(tmp_path.glob("*.tmp")) and not list((tmp_path / "work").iterdir())

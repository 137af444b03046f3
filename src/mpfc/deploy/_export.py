"""Write a controller as a self-contained C99 package (see :func:`mpfc.deploy.export`)."""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path as FilePath
from typing import Any

import casadi as ca
import numpy as np

from mpfc.deploy._ekf_export import check_estimator, ekf_config, ekf_data, ekf_functions, ekf_manifest
from mpfc.errors import ConfigurationError
from mpfc.ocp.codegen import CASADI_VERSION
from mpfc.problem.model import model_step

__all__ = ["ExportedPackage", "export", "export_problem_file", "check_exportable", "fingerprint"]

C_SOURCES = FilePath(__file__).resolve().parent / "c"
RUNTIME_FILES = ("mpfc.h", "mpfc.c", "main.c", "Makefile", "mpfc_ekf.h", "mpfc_ekf.c")
BACKENDS = ("rti", "riccati")


@dataclass(frozen=True)
class ExportedPackage:
    """What :func:`export` wrote.

    Attributes
    ----------
    directory
        The package directory.
    backend
        ``"rti"`` or ``"riccati"``.
    functions
        The generated functions: role -> C symbol.
    sizes
        The array sizes of the controller (``nv`` decision variables, ``ndata``, ...).
    """

    directory: FilePath
    backend: str
    functions: dict[str, str]
    sizes: dict[str, int]


def check_exportable(controller: Any) -> None:
    """Raise :class:`~mpfc.ConfigurationError` naming why ``controller`` cannot be exported.

    Exportable: path following with back-end ``rti`` on the Riccati QP or ``riccati`` (both
    CasADi functions generated as C, with mpfc's own C runtime around them), a failure policy
    whose safe input is the default or a :class:`~mpfc.problem.viability.BrakingStop`, any
    ``input_delay``, any ``control_period``.
    """
    from mpfc.problem.problems import PathFollowingProblem
    from mpfc.solvers.active_set_rti import ActiveSetRtiBackend

    if not isinstance(controller.problem, PathFollowingProblem):
        raise ConfigurationError(
            f"problem: export takes a PathFollowingProblem, got {type(controller.problem).__name__} "
            "(a tracking problem's reference theta_ref(t) is evaluated in Python)"
        )
    if controller.problem.path.open_ended:
        raise ConfigurationError(
            "path: open-ended laps (Path.laps('open')) cannot be exported: the package's C loop does not take theta "
            "modulo the lap; export a path of a number of laps")
    backend = controller.options.backend
    reasons = {
        "ipopt": "IPOPT is a C++ library with MUMPS and its own memory management, not generated code",
        "fatrop": "FATROP is a C++ library called through CasADi's plugin, not generated code",
        "sqp": "CasADi's sqpmethod calls HPIPM through a plugin that CasADi cannot generate as C",
    }
    if backend in reasons:
        raise ConfigurationError(
            f"backend: {backend!r} cannot be exported: {reasons[backend]}; export takes 'rti' (on the "
            "Riccati QP) or 'riccati'"
        )
    if backend == "rti" and isinstance(controller.backend, ActiveSetRtiBackend):
        raise ConfigurationError(
            "backend: 'rti' with the active-set QP (HPIPM, or qp_solver="
            f"{controller.options.rti.qp_solver!r}) cannot be exported: HPIPM is called through a CasADi plugin, "
            "not generated code; use the Riccati QP (qp_solver=None or 'riccati', a least-squares cost, "
            "no terminal equalities)"
        )
    if controller.policy.safe_input is not None and _braking(controller) is None:
        raise ConfigurationError(
            "policy.safe_input: a Python function cannot be exported; the package's safe stop applies the "
            "admissible input nearest zero (safe_input=None) or mpfc.problem.viability.BrakingStop"
        )
    if backend not in BACKENDS:  # pragma: no cover - the registry has no other back-ends
        raise ConfigurationError(f"backend: expected one of {list(BACKENDS)}, got {backend!r}")


def _braking(controller: Any) -> Any:
    """The controller's safe input if it is a :class:`~mpfc.problem.viability.BrakingStop` (the
    one the package has in C), else None."""
    from mpfc.problem.viability import BrakingStop

    safe = controller.policy.safe_input
    return safe if type(safe) is BrakingStop else None


def fingerprint(controller: Any) -> str:
    """A hash of the controller's NLP, options and projection: ties a package to its problem."""
    tr = controller.transcription
    fn = ca.Function("mpfc_nlp", [tr.nlp["x"], tr.nlp["p"]], [tr.nlp["f"], tr.nlp["g"]])
    h = hashlib.sha256()
    h.update(fn.serialize().encode())
    h.update(np.asarray(tr.lbx).tobytes() + np.asarray(tr.ubx).tobytes())
    h.update(np.asarray(tr.lbg).tobytes() + np.asarray(tr.ubg).tobytes())
    h.update(np.asarray(tr.d).tobytes())  # the current design parameters (weights, bounds, ...)
    opts = controller.options
    h.update(repr((opts.backend, opts.tol, opts.tol_du, opts.max_iter, opts.first_max_iter, opts.max_time,
                   opts.rti.iterations, opts.rti.tolerance, getattr(opts.settings, "ipm_iterations", None),
                   opts.rti.feedback, _step_max_iter(opts), _ipm_budget(opts))).encode())
    h.update(repr((controller.projection, controller.projector.grid, controller.projector.indices,
                   controller.projector.reach, controller.projector.lap)).encode())
    h.update(CASADI_VERSION.encode())
    return h.hexdigest()[:20]


def _renamed(fn: ca.Function, name: str) -> ca.Function:
    """``fn`` under a new name (its C symbol), evaluating the same operations."""
    args: list[Any] = fn.sx_in() if fn.is_a("SXFunction") else fn.mx_in()
    return ca.Function(name, args, fn.call(args), fn.name_in(), fn.name_out())


def _plant(controller: Any, substeps: int = 10) -> ca.Function:
    """RK4 of the nominal model over one sampling interval (the example's plant)."""
    return model_step(controller.problem.model, controller.control_period, substeps, "mpfc_gen_plant")


def _c_double(v: float) -> str:
    v = float(v)
    if np.isnan(v):
        return "NAN"
    if np.isinf(v):
        return "HUGE_VAL" if v > 0 else "(-HUGE_VAL)"
    return v.hex()


def _array(ctype: str, name: str, values: Any) -> str:
    vals = np.asarray(values).ravel()
    if vals.size == 0:
        vals = np.zeros(1)
    if ctype == "double":
        items = [_c_double(v) for v in vals]
    else:
        items = [str(int(v)) for v in vals]
    lines = []
    for i in range(0, len(items), 6):
        lines.append("    " + ", ".join(items[i:i + 6]) + ",")
    return f"const {ctype} {name}[{len(items)}] = {{\n" + "\n".join(lines) + "\n};\n"


# CasADi's C calls libm's fmax/fmin for every max and min of two numbers; gcc cannot inline
# them without -ffinite-math-only (which the failure policy's NaN checks forbid). The interior
# point has about 1,090 per iteration (the steps to the boundary), 9 % of a converged riccati
# step's instructions (callgrind, robot N = 20). They are replaced by the same
# function written out: glibc's result for every pair of doubles (ties give x; a NaN operand
# gives the other one; two NaNs give y; checked over +-0, +-inf, NaNs and subnormals in
# tests/test_deploy.py), which compiles to a predictable branch on x's NaN test and one maxsd.
def _minmax_body(name: str, op: str) -> tuple[re.Pattern[str], str]:
    head = f"casadi_real casadi_{name}(casadi_real x, casadi_real y) {{\n"
    body = (head + f"  /* libm's {name} without the call (mpfc export): the same result for every input */\n"
            f"  return x != x ? y : (y {op} x ? y : x);\n}}\n")
    return re.compile(re.escape(head) + r".*?\n\}\n", re.S), body


_LIBM_MINMAX = [_minmax_body("fmax", ">"), _minmax_body("fmin", "<")]


def inline_min_max(text: str) -> str:
    """CasADi-generated C ``text`` with its ``casadi_fmax`` / ``casadi_fmin`` calling no libm."""
    for pattern, body in _LIBM_MINMAX:
        text, n = pattern.subn(body, text)
        assert n <= 1, n
    return text


def _generate(fn: ca.Function, directory: FilePath, what: str) -> None:
    """Generate ``fn`` as ``directory/<name>.c``; refuse what CasADi cannot generate."""
    name = f"{fn.name()}.c"
    fn.generate(name, {"with_header": False})
    text = FilePath(name).read_text()
    missing = re.search(r"/\* (\w+):[^\n]*\*/\n[^\n]*\{\n\s*#error Code generation not supported for (\w+)", text)
    if missing:
        FilePath(name).unlink()
        raise ConfigurationError(
            f"{what}: it calls {missing.group(1)!r}, a {missing.group(2)} that CasADi cannot generate as C "
            "(a Python callback, or a plugin): write it with CasADi expressions to export it"
        )
    FilePath(name).write_text(inline_min_max(text))
    shutil.move(name, directory / name)


def _write(path: FilePath, text: str) -> None:
    """Write ``text`` unless the file already holds it (make then rebuilds only what changed)."""
    if not path.exists() or path.read_text() != text:
        path.write_text(text)


def export(controller: Any, out: str | os.PathLike[str], *, x0: Any = None, steps: int = 150,
           source: str | FilePath | None = None, estimator: Any = None) -> ExportedPackage:
    """Write ``controller`` as a C99 package into directory ``out`` (created; files replaced).

    The package: ``generated/*.c`` (the problem's functions, generated by CasADi),
    ``mpfc.h`` (the API), ``mpfc.c`` (the runtime), ``mpfc_config.h`` / ``mpfc_data.c`` (this
    problem's sizes, options and tables), ``main.c`` (an example closing the loop on the
    nominal model), a ``Makefile`` and ``manifest.json``. It needs libc and libm only.
    Raises :class:`~mpfc.ConfigurationError` if the controller cannot be exported
    (:func:`check_exportable`).

    ``estimator``: an :class:`~mpfc.estimation.ExtendedKalmanFilter` for the package to run
    between the measurement and the controller (``mpfc_ekf.h``: ``mpfc_ekf_feedback`` takes
    the measured outputs; the controller must predict with its disturbance, built from
    :meth:`mpfc.estimation.Estimation.problem`); the example then measures its plant's outputs.

    ``x0`` and ``steps`` are the example's initial state (default zeros) and number of steps;
    ``source`` the problem file it came from (recorded so that :func:`mpfc.deploy.load` can
    rebuild the Python side of the problem from it).
    """

    check_exportable(controller)
    if estimator is not None:
        check_estimator(controller, estimator)
    directory = FilePath(out)
    it, funcs = _functions(controller)
    if estimator is not None:
        funcs.update(ekf_functions(estimator))
    sizes = _sizes(controller, it)  # (refuses what the runtime has no room for before anything is written)
    _generate_sources(funcs, directory / "generated")
    names = {role: fn.name() for role, fn in funcs.items()}
    sz = {k: max(int(getattr(f, k)()) for f in funcs.values()) for k in ("sz_arg", "sz_res", "sz_iw", "sz_w")}
    _write(directory / "mpfc_config.h", _config_header(controller, sizes, sz, steps))
    _write(directory / "mpfc_generated.h", _generated_header(names))
    _write(directory / "mpfc_data.c", _data_source(controller, x0))
    _write(directory / "mpfc_ekf_config.h", ekf_config(estimator))
    _write(directory / "mpfc_ekf_data.c", ekf_data(controller, estimator, _array))
    for name in RUNTIME_FILES:
        _write(directory / name, (C_SOURCES / name).read_text())
    opts, problem = controller.options, controller.problem
    manifest = {
        "mpfc_export": 1,
        "backend": opts.backend,
        "rti_feedback": opts.rti.feedback if opts.backend == "rti" else None,
        "fingerprint": fingerprint(controller),
        "casadi": CASADI_VERSION,
        "functions": names,
        "sizes": sizes,
        "work": sz,
        "projection": controller.projection,
        "projection_grid": sizes["grid"],
        "input_delay": controller.input_delay,
        "safe_input": "brake" if _braking(controller) is not None else None,
        "source": None if source is None else str(FilePath(source).resolve()),
        "example_steps": int(steps),
        "dt": problem.dt,
        "control_period": controller.control_period,
        "estimator": ekf_manifest(estimator),
    }
    _write(directory / "manifest.json", json.dumps(manifest, indent=2) + "\n")
    return ExportedPackage(directory, opts.backend, names, sizes)


def _functions(controller: Any) -> tuple[Any, dict[str, ca.Function]]:
    """The SQP iteration's functions and every function the package calls, by role."""
    from mpfc.solvers.riccati_qp import build_sqp_iteration

    opts, tr, model = controller.options, controller.transcription, controller.problem.model
    it = build_sqp_iteration(tr, opts.settings.ipm_iterations, inline_max=opts.build.inline_max_horizon)
    # the C runtime (c/mpfc.c) binds each output by its name's position in riccati_qp's NamedTuples
    funcs: dict[str, ca.Function] = {"first": it.linearize, "iterate": it.iterate, "merit": it.merit,
                                     "shifted": it.linearize_shifted}
    if opts.backend == "rti":
        funcs["preparation"] = it.rti_preparation
        funcs["feedback"] = it.rti_feedback
    if _sensitivity(controller):
        funcs["gains"] = it.parts["gains"]
        funcs["correct"] = it.parts["correct"]
    if _fast(controller):
        funcs["gains"] = it.parts["gains"]
        funcs["fast"] = it.parts["fast"]
    funcs["project"] = _renamed(controller.projector._solve, "mpfc_gen_project")
    funcs["shift"] = _renamed(tr.F_next, "mpfc_gen_shift")
    if model.output is not None:
        funcs["output"] = _renamed(model.h, "mpfc_gen_output")
    funcs["plant"] = _plant(controller)
    if controller.input_delay:  # DelayPredictor's d model steps as one function (x, [u_1 .. u_d]) -> x_d
        p = controller.problem
        funcs["delay"] = _renamed(model_step(p.model, p.dt, p.substeps).fold(controller.input_delay).expand(),
                                  "mpfc_gen_delay")
    return it, funcs


def _sensitivity(controller: Any) -> bool:
    opts = controller.options
    return bool(opts.backend == "rti" and opts.rti.feedback == "sensitivity")


def _fast(controller: Any) -> bool:
    """rti's QP feedback from the prepared solution's forward pass (RiccatiRtiBackend's)."""
    from mpfc.solvers.riccati_sqp import rti_fast_feedback

    opts = controller.options
    return bool(opts.backend == "rti" and rti_fast_feedback(opts))


def _generate_sources(funcs: dict[str, ca.Function], gen_dir: FilePath) -> None:
    """The functions' C files into ``gen_dir`` (generated in a temporary directory; stale files removed)."""
    import tempfile

    old = os.getcwd()
    with tempfile.TemporaryDirectory() as tmp:
        try:
            os.chdir(tmp)
            for role, fn in funcs.items():
                _generate(fn, FilePath("."), f"the {role} function ({fn.name()})")
        finally:
            os.chdir(old)
        gen_dir.mkdir(parents=True, exist_ok=True)
        fresh = {f.name for f in FilePath(tmp).glob("*.c")}
        for stale in gen_dir.glob("*.c"):
            if stale.name not in fresh:
                stale.unlink()
        for name in sorted(fresh):
            _write(gen_dir / name, (FilePath(tmp) / name).read_text())


def _sizes(controller: Any, it: Any) -> dict[str, int]:
    """The problem's sizes, as ``MPFC_*`` macros and in the manifest."""
    tr, model, ocp = controller.transcription, controller.problem.model, controller.transcription.ocp
    if ocp.nq:
        raise ConfigurationError("problem: per-interval parameters (tracking) cannot be exported")
    return {
        "nx": model.nx, "nu": model.nu, "nz": ocp.nz, "nw": ocp.nw, "nq": ocp.nq, "n": tr.horizon,
        "nv": tr.n_variables, "np": tr.n_parameters, "ndata": int(it.linearize.size1_out(0)),
        "nipm": int(it.iterate.size1_in(3)), "nm": int(it.linearize.size1_in(2)), "nlamg": tr.n_constraints,
        "ny": model.ny, "nproj": controller.projector.dim, "grid": controller.projector.grid,
        "d_start": tr.d_start, "nd": max(tr.d.size, 1),
        "nsoft": len(tr.slack_index), "nslack": max(sum(idx.size for _, idx in tr.slack_index), 1),
    }


def _config_header(controller: Any, sizes: dict[str, int], sz: dict[str, int], steps: int) -> str:
    """``mpfc_config.h``: the back-end, sizes, work sizes, options and the runtime's constants."""
    from mpfc.solvers.riccati_qp import TAU, WarmStart
    from mpfc.solvers.riccati_sqp import RiccatiBackend

    opts, problem = controller.options, controller.problem
    backend = opts.backend
    lines = [
        "/* Generated by mpfc export: this problem's sizes, options and tables. */",
        "#ifndef MPFC_CONFIG_H", "#define MPFC_CONFIG_H", "",
        "#define MPFC_BACKEND_RTI 1", "#define MPFC_BACKEND_RICCATI 2",
        f"#define MPFC_BACKEND {'MPFC_BACKEND_RTI' if backend == 'rti' else 'MPFC_BACKEND_RICCATI'}",
        f'#define MPFC_BACKEND_NAME "{backend}"',
    ]
    for k, v in sizes.items():
        lines.append(f"#define MPFC_{k.upper()} {v}")
    for k, v in sz.items():
        lines.append(f"#define MPFC_{k.upper()} {max(v, 1)}")
    consts = {
        "THETA_START": problem.path.theta_start, "THETA_END": problem.path.theta_end,
        "DT": problem.dt, "CONTROL_PERIOD": controller.control_period,
        "TOL": opts.tol, "TOL_DU": opts.tol_du, "RTI_TOLERANCE": opts.rti.tolerance,
        "MAX_TIME": -1.0 if opts.max_time is None else opts.max_time,
        "QP_MU_TOL": RiccatiBackend.QP_MU_TOL, "ARMIJO": RiccatiBackend.ARMIJO,
        "BACKTRACK": RiccatiBackend.BACKTRACK, "WARM_SQP": float(WarmStart.AS_GIVEN),
        "STEP_ROUND_OFF": RiccatiBackend.STEP_ROUND_OFF, "S_MAX": RiccatiBackend.S_MAX,
        "MAX_GRADIENT": RiccatiBackend.MAX_GRADIENT, "ACCEPTABLE_DUAL_INF": RiccatiBackend.ACCEPTABLE_DUAL_INF,
        "WARM_NEXT_STEP": float(WarmStart.SHIFTED), "WARM_NEAR": float(WarmStart.NEAR),
        "WARM_SHIFTED_NEAR": float(WarmStart.SHIFTED_NEAR), "TAU": TAU,
        "NEAR_STEP": RiccatiBackend.NEAR_STEP, "NEAR_LAM": RiccatiBackend.NEAR_LAM,
        # Projector.keep_lap's stretches of a closed path (-inf and inf on an open one)
        "LAP_HEAD": controller.projector._lap_head, "LAP_TAIL": controller.projector._lap_tail,
        "BRAKE_DT": _braking(controller).dt if _braking(controller) is not None else problem.dt,
    }
    proj = controller.projector
    consts["REACH"] = 0.0 if proj.reach is None else proj.reach
    consts["LAP"] = 0.0 if proj.lap is None else proj.lap
    for k, v in consts.items():
        lines.append(f"#define MPFC_{k} ({_c_double(v)}) /* {v!r} */")
    ints = {
        "MAX_ITER": opts.max_iter, "FIRST_MAX_ITER": opts.first_max_iter, "RTI_ITERATIONS": opts.rti.iterations,
        "MAX_BACKTRACK": RiccatiBackend.MAX_BACKTRACK, "MEMORY": RiccatiBackend.MEMORY,
        "PROJECTION_CARRY": int(controller.projection == "carry"),
        "HAS_REACH": int(controller.projector.reach is not None), "HAS_LAP": int(controller.projector.lap is not None),
        "HAS_OUTPUT": int(problem.model.output is not None),
        "RTI_SENSITIVITY": int(_sensitivity(controller)), "RTI_FAST": int(_fast(controller)),
        "COLD_START_AFTER": controller.policy.cold_start_after, "PLAN_STEPS": controller._policy.plan_steps,
        "EXAMPLE_STEPS": steps, "INPUT_DELAY": controller.input_delay, "TICKS": controller.ticks,
        "STEP_MAX_ITER": _step_max_iter(opts), "IPM_BUDGET": _ipm_budget(opts),
        "SAFE_BRAKE": int(_braking(controller) is not None),
        "NCHAINS": max(len(_braking(controller).chains) if _braking(controller) is not None else 0, 1),
    }
    for k, v in ints.items():
        lines.append(f"#define MPFC_{k} {int(v)}")
    lines += _name_lists(problem.model)
    soft_names = [n for n, _ in controller.transcription.slack_index] or [""]  # (a C array has an entry)
    lines.append("#define MPFC_SOFT_NAMES {" + ", ".join(json.dumps(n) for n in soft_names) + "}")
    lines += ["", "#endif", ""]
    return "\n".join(lines)


def _step_max_iter(opts: Any) -> int:
    """riccati's SQP iterations per step in the loop: ``max_iter``, or its ``sqp_budget`` if smaller."""
    budget = opts.riccati.sqp_budget if opts.backend == "riccati" else None
    return int(opts.max_iter if budget is None else min(opts.max_iter, budget))


def _ipm_budget(opts: Any) -> int:
    """riccati's ``ipm_budget`` (-1: none)."""
    budget = opts.riccati.ipm_budget if opts.backend == "riccati" else None
    return -1 if budget is None else int(budget)


def _name_lists(model: Any) -> list[str]:
    """The model's state and input names as C initializers: the example's CSV header is the Python CSV's."""
    def names(values: Sequence[str]) -> str:
        return "{" + ", ".join(json.dumps(n) for n in values) + "}"  # identifiers: valid C string literals

    return [f"#define MPFC_STATE_NAMES {names(model.state_names)}", f"#define MPFC_INPUT_NAMES {names(model.input_names)}"]


def _generated_header(names: dict[str, str]) -> str:
    """``mpfc_generated.h``: the generated functions' prototypes (by role) and the tables' declarations."""
    proto = ["/* Generated by mpfc export: the generated functions and the tables. */",
             "#ifndef MPFC_GENERATED_H", "#define MPFC_GENERATED_H", ""]
    for role, name in names.items():
        proto.append(f"int {name}(const double **arg, double **res, long long int *iw, double *w, int mem);")
        if not name.startswith("mpfc_gen_"):
            proto.append(f"#define mpfc_gen_{role} {name}")
    proto += [
        "",
        "extern const int mpfc_z_index[];", "extern const int mpfc_w_index[];",
        "extern const int mpfc_proj_index[];",
        "extern const double mpfc_lbx[];", "extern const double mpfc_ubx[];",
        "extern const double mpfc_w_lb[];", "extern const double mpfc_w_ub[];",
        "extern const double mpfc_u_lb[];", "extern const double mpfc_u_ub[];",
        "extern const double mpfc_w_mid[];",
        "extern const double mpfc_grid_theta[];", "extern const double mpfc_grid_points[];",
        "extern const double mpfc_example_x0[];",
        "extern const double mpfc_design[];",
        "extern const int mpfc_slack_index[];", "extern const int mpfc_slack_start[];",
        "extern const double mpfc_z_lb[];", "extern const double mpfc_z_ub[];",
        "extern const int mpfc_design_z_lb[];", "extern const int mpfc_design_z_ub[];",
        "extern const int mpfc_design_w_lb[];", "extern const int mpfc_design_w_ub[];",
        "extern const int mpfc_chain_input[];", "extern const int mpfc_chain_length[];",
        "extern const int mpfc_chain_before[];", "extern const int mpfc_chain_last[];",
        "extern const double mpfc_brake_u_lb[];", "extern const double mpfc_brake_u_ub[];",
        "extern const double mpfc_brake_x_lb[];", "extern const double mpfc_brake_x_ub[];",
        "", "#endif", "",
    ]
    return "\n".join(proto)


def _data_source(controller: Any, x0: Any) -> str:
    """``mpfc_data.c``: the problem's tables (indices, bounds, projection grid, design parameters), exact."""
    tr, model, proj = controller.transcription, controller.problem.model, controller.projector
    ocp = tr.ocp
    w_mid = 0.5 * (np.where(np.isfinite(ocp.w_lb), ocp.w_lb, 0) + np.where(np.isfinite(ocp.w_ub), ocp.w_ub, 0))
    tables = [
        "/* Generated by mpfc export: the tables of this problem (hexadecimal: exact). */",
        "#include <math.h>", "#include <stddef.h>", "", '#include "mpfc.h"', '#include "mpfc_generated.h"', "",
        _array("int", "mpfc_z_index", tr.z_index), _array("int", "mpfc_w_index", tr.w_index),
        _array("int", "mpfc_proj_index", proj.indices),
        _array("double", "mpfc_lbx", tr.lbx), _array("double", "mpfc_ubx", tr.ubx),
        _array("double", "mpfc_w_lb", ocp.w_lb), _array("double", "mpfc_w_ub", ocp.w_ub),
        _array("double", "mpfc_u_lb", model.u_lb), _array("double", "mpfc_u_ub", model.u_ub),
        _array("double", "mpfc_w_mid", w_mid),
        _array("double", "mpfc_grid_theta", proj._theta), _array("double", "mpfc_grid_points", proj._points),
        _array("double", "mpfc_example_x0", np.zeros(model.nx) if x0 is None else np.asarray(x0, dtype=float)),
        # the design parameters d of the parameter vector p = [z_init, d] (Transcription.params
        # names their slices: weights, references, bounds, constants), as the Python controller had them
        _array("double", "mpfc_design", tr.d if tr.d.size else np.zeros(1)),
        # the soft groups' slacks in the decision vector: group g's are slack_index[start[g]:start[g + 1]]
        _array("int", "mpfc_slack_index", np.concatenate([idx.ravel() for _, idx in tr.slack_index])
               if tr.slack_index else np.zeros(1)),
        _array("int", "mpfc_slack_start", np.cumsum([0] + [idx.size for _, idx in tr.slack_index])),
        # Transcription.apply: the OCP's bounds (their finite entries are the ones d holds) and
        # where in d each is (-1: not there)
        _array("double", "mpfc_z_lb", ocp.z_lb), _array("double", "mpfc_z_ub", ocp.z_ub),
        *(_array("int", f"mpfc_design_{name}", _design_positions(tr, name, size))
          for name, size in (("z_lb", ocp.nz), ("z_ub", ocp.nz), ("w_lb", ocp.nw), ("w_ub", ocp.nw))),
        *_braking_tables(controller),
    ]
    n_int = (tr.z_index.size + tr.w_index.size + len(proj.indices) + 2 * ocp.nz + 2 * ocp.nw
             + max(sum(idx.size for _, idx in tr.slack_index), 1) + len(tr.slack_index) + 1)
    n_double = (2 * tr.n_variables + 4 * ocp.nw + 2 * model.nu + proj.grid * (1 + proj.dim) + model.nx
                + max(tr.d.size, 1) + 2 * ocp.nz)
    tables += ["size_t mpfc_table_bytes(void)", "{",
               f"    return sizeof(int) * (size_t){n_int} + sizeof(double) * (size_t){n_double};", "}", ""]
    return "\n".join(tables)


def _design_positions(tr: Any, name: str, size: int) -> np.ndarray:
    """The positions in d of the slice ``name`` (``size`` entries), or -1 each without one."""
    if name not in tr.design:
        return -np.ones(size, dtype=int)
    sl = tr.design.index(name)
    return np.arange(sl.start, sl.stop)


def _braking_tables(controller: Any) -> list[str]:
    """The BrakingStop's chains (input, length, the last two states) and its bounds; one dummy
    chain without one (C has no empty arrays)."""
    brake = _braking(controller)
    model = controller.problem.model
    chains = brake.chains if brake is not None else ()
    u_lb, u_ub = (brake.u_lb, brake.u_ub) if brake is not None else (model.u_lb, model.u_ub)
    x_lb, x_ub = (brake.x_lb, brake.x_ub) if brake is not None else (model.x_lb, model.x_ub)
    return [
        _array("int", "mpfc_chain_input", [c.input for c in chains] or [0]),
        _array("int", "mpfc_chain_length", [len(c.states) for c in chains] or [0]),
        _array("int", "mpfc_chain_before", [c.states[-2] for c in chains] or [0]),
        _array("int", "mpfc_chain_last", [c.states[-1] for c in chains] or [0]),
        _array("double", "mpfc_brake_u_lb", u_lb), _array("double", "mpfc_brake_u_ub", u_ub),
        _array("double", "mpfc_brake_x_lb", x_lb), _array("double", "mpfc_brake_x_ub", x_ub),
    ]


def export_problem_file(file: str | FilePath, out: str | FilePath, *, backend: str | None = None,
                        feedback: str | None = None) -> ExportedPackage:
    """``mpfc export``: the path-following controller of a problem file (TOML) as a C package.

    ``backend`` is ``"rti"`` or ``"riccati"`` (default: the file's ``[solver] backend`` if it
    is one of those, else ``"rti"``); ``feedback`` the ``rti_feedback`` of ``rti``
    (``"qp"`` or ``"sensitivity"``; default: the file's). The example's initial state and length are the file's
    ``x0`` and ``duration``.
    """
    from dataclasses import replace

    from mpfc.control.controller import Controller
    from mpfc.files import problem_file as config

    pf = config.load(file)
    if backend is None:
        backend = pf.solver.backend if pf.solver.backend in BACKENDS else "rti"
    if backend not in BACKENDS:
        raise ConfigurationError(
            f"--backend: expected one of {list(BACKENDS)} (the back-ends generated as C), got {backend!r}")
    if feedback is not None and backend != "rti":
        raise ConfigurationError(f"--feedback: only for --backend rti, got backend {backend!r}")
    options = replace(pf.solver.with_backend(backend), compiled=False)
    if feedback is not None:
        options = replace(options, rti=replace(options.rti, feedback=feedback))  # RtiSettings checks the name
    controller = Controller(pf.path_following, options=options, projection=pf.projection, input_delay=pf.input_delay,
                            policy=pf.policy, control_period=pf.control_period)
    steps = max(1, int(round(pf.duration / controller.control_period)))
    return export(controller, out, x0=pf.x0, steps=steps, source=file)

"""R6 of the reliability matrix: malformed problem files, each an edit of one valid file.

:data:`BASE` is a small valid problem file (a unicycle on a line); :data:`CASES` lists more
than 60 edits of it, each breaking one thing: wrong and absurd sizes, ``lb > ub``, ``N <= 0``,
``dt <= 0``, unknown and missing keys, wrong types, TOML syntax errors, paths with fewer than
two points, non-finite numbers, samples out of order, an unknown back-end, ... Every one must
make ``mpfc run FILE --check`` exit with status 2 and a one-line message
``table.key: expected ..., got ...`` (no traceback unless ``--debug``). The messages are
snapshot-tested (``tests/snapshots/r6_messages.txt``) and counted by ``mpfc stress``.
"""

from __future__ import annotations

import contextlib
import io
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path as FilePath
from typing import Any

from mpfc.stress.config import StressConfig
from mpfc.stress.loops import frac

__all__ = ["BASE", "MalformedCase", "CASES", "case_text", "row_r6"]

#: A valid problem file that every malformed case edits.
BASE = """\
name = "line"

[model]
states = ["x1", "x2", "x3"]
inputs = ["u1", "u2"]
dynamics = ["u1*cos(x3)", "u1*sin(x3)", "u2"]
input_lower = [0.0, "-pi/4"]
input_upper = [2.0, "pi/4"]

[path]
kind = "expression"
start = 0.0
end = 2.0
components = ["theta", "0.0"]
heading = true

[timing]
kind = "expression"
expression = "0.1*(theta_end - theta) + 1.0 - v"
v_min = 0.0
v_max = 1.0

[controller]
horizon = 8
dt = 0.1
projection_indices = [0, 1]

[path_following]
Q = [1e3, 1e3, 1e2, 1.0]
R = [0.1, 0.1, 1.0]

[tracking]
speed = 0.8

[simulation]
x0 = [0.0, 0.1, 0.0]
duration = 3.0

[solver]
max_iter = 100
"""


@dataclass(frozen=True)
class MalformedCase:
    """One malformed file: ``old`` replaced by ``new`` in :data:`BASE` (``old`` None: ``new`` is the whole file).

    Attributes
    ----------
    name
        Identifier of the case (the snapshot's key).
    old, new
        The edit.
    key
        The key (or the start of it) the error message must name first.
    """

    name: str
    old: str | None
    new: str
    key: str


def _c(name: str, old: str | None, new: str, key: str) -> MalformedCase:
    return MalformedCase(name, old, new, key)


_EXPR = 'kind = "expression"\nstart = 0.0\nend = 2.0\ncomponents = ["theta", "0.0"]'


def _wp(points: str, kind: str = "waypoints") -> str:
    return f'kind = "{kind}"\n' + ("smoothing = 0.0\n" if kind == "samples" else "") + f"points = {points}"

#: The malformed files, each with the key its error must name.
CASES: tuple[MalformedCase, ...] = (
    # -- sizes: wrong, absurd, non-positive
    _c("horizon_1e8", "horizon = 8", "horizon = 100000000", "controller.horizon"),
    _c("horizon_zero", "horizon = 8", "horizon = 0", "controller.horizon"),
    _c("horizon_negative", "horizon = 8", "horizon = -3", "controller.horizon"),
    _c("horizon_float", "horizon = 8", "horizon = 8.5", "controller.horizon"),
    _c("horizon_string", "horizon = 8", 'horizon = "eight"', "controller.horizon"),
    _c("horizon_bool", "horizon = 8", "horizon = true", "controller.horizon"),
    _c("substeps_zero", "dt = 0.1", "dt = 0.1\nsubsteps = 0", "controller.substeps"),
    _c("substeps_1e6", "dt = 0.1", "dt = 0.1\nsubsteps = 1000000", "controller.substeps"),
    _c("input_delay_negative", "dt = 0.1", "dt = 0.1\ninput_delay = -1", "controller.input_delay"),
    _c("input_delay_float", "dt = 0.1", "dt = 0.1\ninput_delay = 0.5", "controller.input_delay"),
    _c("plant_input_delay_1e8", "[solver]", "[plant]\ninput_delay = 100000000\n\n[solver]", "plant.input_delay"),
    _c("dt_zero", "dt = 0.1", "dt = 0.0", "controller.dt"),
    _c("dt_negative", "dt = 0.1", "dt = -0.1", "controller.dt"),
    _c("dt_nan", "dt = 0.1", "dt = nan", "controller.dt"),
    _c("dt_inf", "dt = 0.1", "dt = inf", "controller.dt"),
    _c("dt_1e-12_steps_absurd", "dt = 0.1", "dt = 1e-12", "simulation.duration"),
    _c("duration_zero", "duration = 3.0", "duration = 0.0", "simulation.duration"),
    _c("duration_1e12", "duration = 3.0", "duration = 1e12", "simulation.duration"),
    _c("duration_inf", "duration = 3.0", "duration = inf", "simulation.duration"),
    _c("x0_short", "x0 = [0.0, 0.1, 0.0]", "x0 = [0.0, 0.1]", "simulation.x0"),
    _c("x0_nan", "x0 = [0.0, 0.1, 0.0]", "x0 = [0.0, nan, 0.0]", "simulation.x0"),
    _c("x0_inf", "x0 = [0.0, 0.1, 0.0]", "x0 = [0.0, 0.1, -inf]", "simulation.x0"),
    _c("x0_string", "x0 = [0.0, 0.1, 0.0]", 'x0 = "origin"', "simulation.x0"),
    _c("Q_short", "Q = [1e3, 1e3, 1e2, 1.0]", "Q = [1e3, 1e3, 1e2]", "path_following.Q"),
    _c("Q_negative", "Q = [1e3, 1e3, 1e2, 1.0]", "Q = [1e3, -1e3, 1e2, 1.0]", "path_following.Q"),
    _c("Q_nan", "Q = [1e3, 1e3, 1e2, 1.0]", "Q = [1e3, nan, 1e2, 1.0]", "path_following.Q"),
    _c("Q_inf", "Q = [1e3, 1e3, 1e2, 1.0]", "Q = [1e3, inf, 1e2, 1.0]", "path_following.Q"),
    _c("R_matrix_wrong", "R = [0.1, 0.1, 1.0]", "R = [[0.1, 0], [0, 0.1]]", "path_following.R"),
    _c("R_asymmetric", "R = [0.1, 0.1, 1.0]", "R = [[0.1, 1, 0], [0, 0.1, 0], [0, 0, 1]]", "path_following.R"),
    _c("tracking_Q_size", "speed = 0.8", "speed = 0.8\nQ = [1, 1]", "tracking.Q"),
    _c("u_ref_size", "speed = 0.8", "speed = 0.8\nu_ref = [0, 0, 0]", "tracking.u_ref"),
    _c("dynamics_count", '"u1*sin(x3)", "u2"]', '"u1*sin(x3)"]', "model.dynamics"),
    _c("input_upper_size", 'input_upper = [2.0, "pi/4"]', "input_upper = [2.0]", "model.input_upper"),
    _c("projection_index_range", "projection_indices = [0, 1]", "projection_indices = [0, 5]",
       "path_following.projection_indices"),
    # -- bounds: lb > ub, non-finite
    _c("input_lb_above_ub", "input_lower = [0.0,", "input_lower = [3.0,", "model.input_bounds"),
    _c("state_lb_above_ub", "input_upper = [2.0, \"pi/4\"]",
       'input_upper = [2.0, "pi/4"]\nstate_lower = [-10, 5, -10]\nstate_upper = [10, 1, 10]', "model.state_bounds"),
    _c("input_lower_nan", "input_lower = [0.0,", "input_lower = [nan,", "model.input_lower"),
    _c("v_min_above_v_max", "v_min = 0.0", "v_min = 2.0", "timing"),
    _c("v_max_nan", "v_max = 1.0", "v_max = nan", "timing.v_max"),
    _c("timing_expression_nan", "+ 1.0 - v", "+ nan - v", "timing.expression"),
    # -- unknown keys and tables
    _c("unknown_top_key", 'name = "line"', 'name = "line"\nmodle = 1', "modle"),
    _c("unknown_table", "[simulation]", "[simulationx]", "simulationx"),
    _c("unknown_controller_key", "horizon = 8", "horizon = 8\nsteps = 3", "controller.steps"),
    _c("unknown_path_key", "heading = true", "heading = true\ncorner_radius = 0.1", "path.corner_radius"),
    _c("unknown_waypoints_key", _EXPR, _wp("[[0, 0], [1, 0]]") + "\nstart = 0.0", "path.start"),
    _c("unknown_solver_key", "max_iter = 100", "max_iter = 100\nwarp = 9", "solver.warp"),
    _c("unknown_model_param_table", "dynamics = [", "parms = { a = 1 }\ndynamics = [", "model.parms"),
    _c("unknown_backend", "max_iter = 100", 'max_iter = 100\nbackend = "acados"', "solver.backend"),
    _c("unknown_timing_kind", 'kind = "expression"\nexpression', 'kind = "second_order"\nexpression', "timing.kind"),
    _c("unknown_path_kind", 'kind = "expression"\nstart', 'kind = "spiral"\nstart', "path.kind"),
    _c("unknown_catalogue", 'states = ["x1", "x2", "x3"]\ninputs = ["u1", "u2"]\n'
       'dynamics = ["u1*cos(x3)", "u1*sin(x3)", "u2"]\n', 'catalogue = "tank"\n', "model.catalogue"),
    # -- missing keys and tables
    _c("missing_dt", "dt = 0.1\n", "", "controller.dt"),
    _c("missing_horizon", "horizon = 8\n", "", "controller.horizon"),
    _c("missing_speed", "speed = 0.8", "", "tracking.speed"),
    _c("missing_x0", "x0 = [0.0, 0.1, 0.0]\n", "", "simulation.x0"),
    _c("missing_R", "R = [0.1, 0.1, 1.0]\n", "", "path_following.R"),
    _c("missing_path_kind", 'kind = "expression"\nstart', "start", "path.kind"),
    _c("missing_path_components", 'components = ["theta", "0.0"]\n', "", "path.components"),
    _c("missing_model_table", "[model]", "[modelx]", "modelx"),
    _c("empty_file", None, "", "model"),
    # -- wrong types
    _c("duration_array", "duration = 3.0", "duration = [3.0]", "simulation.duration"),
    _c("heading_string", "heading = true", 'heading = "yes"', "path.heading"),
    _c("states_string", 'states = ["x1", "x2", "x3"]', 'states = "x1 x2 x3"', "model.states"),
    _c("speed_unknown_name", "speed = 0.8", 'speed = "fast"', "tracking.speed"),
    _c("solver_not_table", 'name = "line"', 'name = "line"\nsolver2 = 3', "solver2"),
    _c("max_iter_zero", "max_iter = 100", "max_iter = 0", "solver.max_iter"),
    _c("max_iter_1e12", "max_iter = 100", "max_iter = 1000000000000", "solver.max_iter"),
    _c("tol_negative", "max_iter = 100", "max_iter = 100\ntol = -1e-8", "solver.tol"),
    _c("max_time_zero", "max_iter = 100", "max_iter = 100\nmax_time = 0.0", "solver.max_time"),
    _c("raw_not_table", "max_iter = 100", "max_iter = 100\nraw = 3", "solver.raw"),
    _c("dynamics_syntax", '"u1*sin(x3)", "u2"]', '"u1*sin(x3)", "u2 +"]', "model.dynamics[2]"),
    _c("dynamics_unknown_name", '"u1*sin(x3)", "u2"]', '"u1*sin(x3)", "u3"]', "model.dynamics[2]"),
    _c("settle_negative", "duration = 3.0", "duration = 3.0\nsettle_time = -1.0", "simulation.settle_time"),
    _c("end_tolerance_zero", "duration = 3.0", "duration = 3.0\nend_tolerance = 0.0", "simulation.end_tolerance"),
    # -- paths
    _c("path_one_point", _EXPR, _wp("[[0.0, 0.0]]"), "path.points"),
    _c("path_no_points", _EXPR, _wp("[]"), "path.points"),
    _c("path_nan_waypoint", _EXPR, _wp("[[0.0, 0.0], [nan, 0.0], [2.0, 0.0]]"), "path.points"),
    _c("path_inf_waypoint", _EXPR, _wp("[[0.0, 0.0], [1.0, inf], [2.0, 0.0]]"), "path.points"),
    _c("path_mixed_dimension", _EXPR, _wp("[[0.0, 0.0], [1.0, 0.0, 2.0]]"), "path.points"),
    _c("path_repeated_point", _EXPR, _wp("[[0.0, 0.0], [0.0, 0.0]]"), "path.points"),
    _c("polyline_one_point", _EXPR, _wp("[[1.0, 1.0]]", "polyline"), "path"),
    _c("samples_out_of_order", _EXPR, _wp("[[0.0, 0.0], [1.0, 0.0], [0.5, 0.0], [2.0, 0.0], [3.0, 0.0]]", "samples"),
       "path.points"),
    _c("expression_path_reversed", "start = 0.0\nend = 2.0", "start = 2.0\nend = 0.0", "path"),
    _c("path_component_count", 'components = ["theta", "0.0"]', 'components = ["theta"]', "path"),
    # -- TOML syntax
    _c("toml_unclosed_table", "[tracking]", "[tracking", "file"),
    _c("toml_duplicate_key", "horizon = 8", "horizon = 8\nhorizon = 9", "file"),
    _c("toml_unterminated_string", 'name = "line"', 'name = "line', "file"),
    _c("toml_missing_value", "horizon = 8", "horizon =", "file"),
)


def case_text(case: MalformedCase) -> str:
    """The file text of ``case`` (:data:`BASE` with its edit applied)."""
    if case.old is None:
        return case.new
    if BASE.count(case.old) != 1:
        raise ValueError(f"case {case.name}: {case.old!r} occurs {BASE.count(case.old)} times in BASE")
    return BASE.replace(case.old, case.new)


def row_r6(cfg: StressConfig) -> dict[str, Any]:
    """R6: every case (every 5th in the quick tier) fed to ``cfg.command_line`` as ``mpfc run FILE --check``."""
    if cfg.command_line is None:  # StressConfig refuses R6 without it
        raise ValueError("command_line: expected the mpfc entry point for row R6, got None")
    line = re.compile(r"^mpfc run: error: [A-Za-z_][\w.\[\]]*: .*expected.*got.*$")
    cases = CASES[::5] if cfg.quick else CASES
    good, bad = 0, []
    with tempfile.TemporaryDirectory() as d:
        for case in cases:
            f = FilePath(d) / f"{case.name}.toml"
            f.write_text(case_text(case))
            err = io.StringIO()
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                code = cfg.command_line(["run", str(f), "--check"])
            text = err.getvalue()
            if code == 2 and text.count("\n") == 1 and line.match(text.rstrip("\n")):
                good += 1
            else:
                bad.append(case.name)
    return {"files": {"cases": len(cases), "exit_2_one_line": frac(good, len(cases)), "failed_cases": bad}}

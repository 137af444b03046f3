"""Problem files: parsing, every path kind, and the errors (exit status 2, the key named) of ``mpfc run``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import mpfc
from mpfc.cli import main
from mpfc.errors import ConfigurationError
from mpfc.files import problem_file as config
from mpfc.stress.malformed import BASE as _R6_BASE

# The R6 base file (a unicycle on a line, ``mpfc.stress.malformed.BASE``) without its [solver]
# table, plus the speed reference and the end criteria that the tests below read.
BASE = (
    _R6_BASE.split("[solver]")[0]
    .replace("R = [0.1, 0.1, 1.0]\n", "R = [0.1, 0.1, 1.0]\nv_ref = 1.0\n")
    .replace("duration = 3.0\n", "duration = 3.0\nsettle_time = 1.0\nend_tolerance = 0.05\n")
)


def _edit(old: str, new: str) -> str:
    assert BASE.count(old) == 1, old
    return BASE.replace(old, new)


def _write(tmp_path, text: str, name: str = "problem.toml"):
    f = tmp_path / name
    f.write_text(text)
    return f


def _run_fails(tmp_path, capsys, text: str) -> str:
    f = _write(tmp_path, text)
    code = main(["run", str(f), "--out", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.startswith("mpfc run: error: ")
    assert not (tmp_path / "out" / "summary.json").exists()
    return err


# -- a good file ---------------------------------------------------------------------------------
def test_base_file_builds_everything():
    p = config.loads(BASE)
    assert p.name == "line"
    assert p.model.state_names == ("x1", "x2", "x3") and p.model.input_names == ("u1", "u2")
    np.testing.assert_allclose(p.model.u_ub, [2.0, np.pi / 4])
    np.testing.assert_allclose(p.model.rhs([0, 0, np.pi / 2], [1.0, 0.3]), [0.0, 1.0, 0.3], atol=1e-15)
    assert p.path.dim == 3 and (p.path.theta_start, p.path.theta_end) == (0.0, 2.0)
    np.testing.assert_allclose(p.path(1.0), [1.0, 0.0, 0.0])
    assert p.timing(0.0, 0.0) == pytest.approx(1.2)
    assert p.timing(2.0, 1.0) == pytest.approx(0.0)
    assert isinstance(p.path_following, mpfc.PathFollowingProblem)
    assert isinstance(p.tracking, mpfc.TrackingProblem)
    # tracking weights default to those of path following without theta and v
    np.testing.assert_allclose(p.tracking.Qm, np.diag([1e3, 1e3, 1e2]))
    np.testing.assert_allclose(p.tracking.Rm, np.diag([0.1, 0.1]))
    assert p.path_following.v_ref == 1.0
    assert p.path_following.projection_indices == (0, 1)
    assert p.tracking.schedule.speed == 0.8
    assert (p.duration, p.settle_time, p.stop_at_end, p.end_tolerance) == (3.0, 1.0, True, 0.05)
    assert p.plot.space == "state" and p.plot.file == "figure.png"


@pytest.mark.slow
def test_run_writes_the_files_with_the_models_names(tmp_path, capsys):
    f = _write(tmp_path, _edit('states = ["x1", "x2", "x3"]', 'states = ["px", "py", "yaw"]')
               .replace("u1*cos(x3)", "u1*cos(yaw)").replace("u1*sin(x3)", "u1*sin(yaw)")
               .replace("settle_time = 1.0\n", "settle_time = 1.0\nstop_at_end = false\n"))  # 3 s: not yet at its end
    out = tmp_path / "out"
    assert main(["run", str(f), "--out", str(out), "--quiet"]) == 0
    assert "path_error_max" in capsys.readouterr().out
    for name in ("path_following", "tracking"):
        head = (out / f"{name}.csv").read_text().splitlines()[0].split(",")
        assert head == ["t", "px", "py", "yaw", "u1", "u2", "theta", "v", "path_error", "lateral_error", "lag_error",
                        "solve_ms", "status"]
    data = json.loads((out / "summary.json").read_text())
    assert set(data) == {"path_following", "tracking"}
    assert data["path_following"]["path_error_max"] < 0.01  # measured 3.1e-3
    assert (out / "figure.png").read_bytes()[:4] == b"\x89PNG"


def test_check_only(tmp_path, capsys):
    f = _write(tmp_path, BASE)
    assert main(["run", str(f), "--check"]) == 0
    assert "ok" in capsys.readouterr().out
    assert main(["run", str(f)]) == 2
    assert "--out" in capsys.readouterr().err


def test_catalogue_model_with_params_output_and_bounds():
    text = _edit(
        """states = ["x1", "x2", "x3"]
inputs = ["u1", "u2"]
dynamics = ["u1*cos(x3)", "u1*sin(x3)", "u2"]
input_lower = [0.0, "-pi/4"]
input_upper = [2.0, "pi/4"]""",
        """catalogue = "unicycle"
params = { speed_max = 3.0, yaw_rate_max = "pi/8" }
name = "robot"
state_lower = [-10, -10, "-inf"]
state_upper = [10, 10, inf]""",
    )
    p = config.loads(text)
    assert p.model.name == "robot"
    np.testing.assert_allclose(p.model.u_ub, [3.0, np.pi / 8])
    np.testing.assert_allclose(p.model.x_lb, [-10, -10, -np.inf])
    out = config.loads(
        text.replace('name = "robot"', 'name = "robot"\noutput = ["x1", "x2"]')
        .replace("heading = true", "heading = false")
        .replace("Q = [1e3, 1e3, 1e2, 1.0]", "Q = [1e3, 1e3, 1.0]")
    )
    assert out.model.ny == 2 and out.path.dim == 2
    np.testing.assert_allclose(np.asarray(out.model.h([1.0, 2.0, 3.0])).ravel(), [1.0, 2.0])
    assert out.plot.space == "output"


@pytest.mark.parametrize("name", ["bicycle", "xy_table", "two_link_arm", "unicycle", "double_integrator"])
def test_catalogue_lists_the_models(name):
    assert name in config.catalogue()


def test_parameters_in_expressions_and_numbers():
    text = _edit('"u1*cos(x3)"', '"k*u1*cos(x3)"').replace("v_max = 1.0", 'v_max = "vm"')
    text += '\n[parameters]\nk = 2.0\nvm = "k/2"\n'
    p = config.loads(text)
    np.testing.assert_allclose(p.model.rhs([0, 0, 0], [1.0, 0.0]), [2.0, 0.0, 0.0])
    assert p.timing.v_max == 1.0


def test_weights_as_matrices_and_terminal_weight():
    text = _edit("R = [0.1, 0.1, 1.0]", "R = [[0.1, 0, 0], [0, 0.1, 0], [0, 0, 1.0]]\nterminal_weight = [1, 1, 1, 1]")
    p = config.loads(text)
    np.testing.assert_allclose(p.path_following.Rm, np.diag([0.1, 0.1, 1.0]))
    np.testing.assert_allclose(p.path_following.Pm, np.eye(4))


def test_first_order_and_integrator_timing():
    fo = (
        _edit('kind = "expression"\nexpression = "0.1*(theta_end - theta) + 1.0 - v"', 'kind = "first_order"\nlam = 0.1\nc = 1.2')
        .replace("start = 0.0\nend = 2.0", "start = -2.0\nend = 0.0")
        .replace("v_max = 1.0", "v_max = 1.2")
    )
    p = config.loads(fo)
    assert isinstance(p.timing, mpfc.FirstOrderTiming) and p.timing.lam == 0.1
    integ = _edit('kind = "expression"\nexpression = "0.1*(theta_end - theta) + 1.0 - v"', 'kind = "integrator"')
    with pytest.raises(ConfigurationError, match="timing: .*A7"):
        config.loads(integ)  # theta' = v with v in [0, 1] may stop before the end


def test_solver_table_and_projection():
    p = config.loads(BASE + '\n[solver]\nmax_iter = 50\ntol = 1e-6\nraw = { "ipopt.linear_solver" = "mumps" }\n')
    assert p.solver.max_iter == 50 and p.solver.tol == 1e-6
    assert p.solver.raw["ipopt.linear_solver"] == "mumps"
    p = config.loads(_edit("projection_indices = [0, 1]", 'projection_indices = [0, 1]\nprojection = "carry"'))
    assert p.projection == "carry"


# -- every path kind -------------------------------------------------------------------------------
_PATH = """[path]
kind = "expression"
start = 0.0
end = 2.0
components = ["theta", "0.0"]
heading = true"""


@pytest.mark.parametrize(
    "path_text",
    [
        'kind = "waypoints"\npoints = [[0, 0], [1, 0.1], [2, 0]]\nheading = true',
        'kind = "waypoints"\nfile = "pts.csv"\nheading = true',
        'kind = "samples"\nfile = "sub/track.csv"\nsmoothing = 0.01\nheading = true',
        'kind = "polyline"\npoints = [[0, 0], [1, 0], [1, 1]]\ncorner_radius = 0.2\nheading = true',
        'kind = "segments"\nheading = true\nsegments = [{ type = "line", start = [0, 0], end = [1, 0] },\n'
        '  { type = "arc", center = [1, 1], radius = 1, start_angle = "-pi/2", sweep = "pi/2" }]',
    ],
)
def test_path_kinds(tmp_path, path_text):
    (tmp_path / "pts.csv").write_text("0,0\n1,0.1\n2,0\n")
    (tmp_path / "sub").mkdir()
    rng = np.random.default_rng(1)
    s = np.linspace(0, 2, 40)
    pts = np.c_[s, 0.2 * np.sin(s)] + rng.normal(0, 0.002, (40, 2))
    (tmp_path / "sub" / "track.csv").write_text("x,y\n" + "\n".join(f"{a},{b}" for a, b in pts) + "\n")
    f = _write(tmp_path, BASE.replace(_PATH, "[path]\n" + path_text))
    p = config.load(f)
    assert p.path.dim == 3 and p.path.theta_start == 0.0
    assert np.all(np.abs(np.linalg.norm(p.path.tangent(p.path.samples(50))[:, :2], axis=1) - 1.0) < 1e-3)


# -- malformed files: exit status 2 and the key named ---------------------------------------------
@pytest.mark.parametrize(
    ("old", "new", "key"),
    [
        # unknown keys
        ("[tracking]", "[tracking]\nfeed = 3", "tracking.feed: unknown key"),
        ('name = "line"', 'name = "line"\nmodle = 1', "modle: unknown key"),
        ("heading = true", "heading = true\ncorner_radius = 0.1", "path.corner_radius: unknown key"),
        ("v_max = 1.0", "v_max = 1.0\nlam = 0.1", "timing.lam: unknown key"),
        ("horizon = 8", "horizon = 8\nsteps = 3", "controller.steps: unknown key"),
        ("dynamics = [", "parms = { a = 1 }\ndynamics = [", "model.parms: unknown key"),
        # missing keys
        ("dt = 0.1\n", "", "controller.dt: missing key"),
        ("speed = 0.8", "", "tracking.speed: missing key"),
        ("x0 = [0.0, 0.1, 0.0]\n", "", "simulation.x0: missing key"),
        ('dynamics = ["u1*cos(x3)", "u1*sin(x3)", "u2"]\n', "", "model.dynamics: missing key"),
        ('components = ["theta", "0.0"]\n', "", "path.components: missing key"),
        ('kind = "expression"\nstart', "start", "path.kind: missing key"),
        ("R = [0.1, 0.1, 1.0]\n", "", "path_following.R: missing key"),
        ("[simulation]", "[simulationx]", "simulationx: unknown key"),
        # wrong types
        ("horizon = 8", 'horizon = "eight"', "controller.horizon: expected an integer"),
        ("horizon = 8", "horizon = 8.5", "controller.horizon: expected an integer"),
        ("duration = 3.0", "duration = [3.0]", "simulation.duration: expected a number"),
        ("duration = 3.0", "duration = true", "simulation.duration: expected a number"),
        ("heading = true", 'heading = "yes"', "path.heading: expected true or false"),
        ("x0 = [0.0, 0.1, 0.0]", 'x0 = "origin"', "simulation.x0: expected an array"),
        ('states = ["x1", "x2", "x3"]', 'states = "x1 x2 x3"', "model.states: expected a non-empty array"),
        ("speed = 0.8", 'speed = "fast"', "tracking.speed: expected an allowed expression, got 'fast'"),
        ("end = 2.0", 'end = "x1"', "path.end: expected an allowed expression, got 'x1'"),
        ('kind = "expression"\nstart', 'kind = "spiral"\nstart', "path.kind: expected one of"),
        ('name = "line"', 'name = "line"\nsolver = 3', "solver: expected a table"),
        ("v_max = 1.0", "v_max = 1.0\nname = 5", "timing.name: expected a string"),
        # wrong sizes
        ("x0 = [0.0, 0.1, 0.0]", "x0 = [0.0, 0.1]", "simulation.x0: expected 3 entries"),
        ("Q = [1e3, 1e3, 1e2, 1.0]", "Q = [1e3, 1e3, 1e2]", "path_following.Q: expected 4 entries"),
        ("R = [0.1, 0.1, 1.0]", "R = [[0.1, 0], [0, 0.1]]", "path_following.R: expected a 3x3 matrix"),
        ("input_upper = [2.0, \"pi/4\"]", "input_upper = [2.0]", "model.input_upper: expected 2 entries"),
        ('"u1*sin(x3)", "u2"]', '"u1*sin(x3)"]', "model.dynamics: expected 3 expressions"),
        ("speed = 0.8", "speed = 0.8\nu_ref = [0, 0, 0]", "tracking.u_ref: expected 2 entries"),
        ("projection_indices = [0, 1]", "projection_indices = [0, 5]", "path_following.projection_indices"),
        # wrong values
        ("dt = 0.1", "dt = -0.1", "controller.dt: expected a positive finite number"),
        ("heading = true", "heading = false", "path_following.path: expected a path of dimension 3"),
        ("end = 2.0", "end = 0.0", "path: theta_start, theta_end: expected an increasing"),
    ],
)
def test_malformed_files_exit_2_naming_the_key(tmp_path, capsys, old, new, key):
    err = _run_fails(tmp_path, capsys, _edit(old, new))
    assert key in err


@pytest.mark.parametrize(
    ("old", "new", "key"),
    [
        ("[path]", "[plot]\nplane = [0, 7]\n\n[path]", "plot.plane"),
        ("[path]", "[plot]\nfile = \"../x.png\"\n\n[path]", "plot.file"),
        ("[path]", "[plot]\nheading = 9\n\n[path]", "plot.heading"),
        ("[path]", "[solver]\nmax_iter = 0\n\n[path]", "solver.max_iter"),
        ("[path]", "[solver]\nwarp = 9\n\n[path]", "solver.warp: unknown key"),
        ("[path]", "[parameters]\nsin = 1\n\n[path]", "parameters.sin"),
        ("[path]", "[parameters]\nx1 = 1\n\n[path]", "model.states: names clash"),
        ('inputs = ["u1", "u2"]', 'inputs = ["u1", "x1"]', "model.inputs: names also used as states"),
        ('dynamics = [', 'catalogue = "unicycle"\ndynamics = [', "model.states: not allowed together"),
    ],
)
def test_more_malformed_tables(tmp_path, capsys, old, new, key):
    err = _run_fails(tmp_path, capsys, _edit(old, new))
    assert key in err


def test_catalogue_errors(tmp_path, capsys):
    cat = """catalogue = "unicycle"
params = { speed_max = 2.0 }"""
    base = _edit("""states = ["x1", "x2", "x3"]
inputs = ["u1", "u2"]
dynamics = ["u1*cos(x3)", "u1*sin(x3)", "u2"]
input_lower = [0.0, "-pi/4"]
input_upper = [2.0, "pi/4"]""", cat)
    assert "model.catalogue: expected one of" in _run_fails(tmp_path, capsys, base.replace('"unicycle"', '"tank"'))
    assert "model.params.top_speed: unknown parameter of unicycle" in _run_fails(
        tmp_path, capsys, base.replace("speed_max", "top_speed"))
    assert "model.params.speed_max: expected a positive number" in _run_fails(
        tmp_path, capsys, base.replace("speed_max = 2.0", "speed_max = -2.0"))


def test_path_file_errors(tmp_path, capsys):
    waypoints = BASE.replace(_PATH, '[path]\nkind = "waypoints"\nfile = "missing.csv"\nheading = true')
    assert "path.file: cannot read" in _run_fails(tmp_path, capsys, waypoints)
    (tmp_path / "bad.csv").write_text("x,y\n0,0\n1,abc\n")
    assert "path.file: line 3" in _run_fails(tmp_path, capsys, waypoints.replace("missing.csv", "bad.csv"))
    both = BASE.replace(_PATH, '[path]\nkind = "waypoints"\nfile = "a.csv"\npoints = [[0, 0], [1, 0]]')
    assert "path.file: not allowed together with path.points" in _run_fails(tmp_path, capsys, both)
    neither = BASE.replace(_PATH, '[path]\nkind = "polyline"\nheading = true')
    assert "path.points: missing key" in _run_fails(tmp_path, capsys, neither)
    bad_pts = BASE.replace(_PATH, '[path]\nkind = "waypoints"\npoints = [[0, 0], [1, 0, 2]]\nheading = true')
    assert "path.points: expected points of one dimension" in _run_fails(tmp_path, capsys, bad_pts)
    one_d = bad_pts.replace("[[0, 0], [1, 0, 2]]", "[[0, 0], [1]]")
    assert "path.points[1]: expected a point [x, y] or [x, y, z]" in _run_fails(tmp_path, capsys, one_d)
    seg = BASE.replace(_PATH, '[path]\nkind = "segments"\nsegments = [{ type = "arc", center = [0, 0], radius = -1, '
                       'start_angle = 0, sweep = 1 }]\nheading = true')
    assert "path.segments[0].radius" in _run_fails(tmp_path, capsys, seg)
    seg2 = seg.replace('type = "arc"', 'type = "spline"')
    assert "path.segments[0].type: expected one of" in _run_fails(tmp_path, capsys, seg2)


def test_toml_syntax_and_missing_file(tmp_path, capsys):
    assert "file: expected valid TOML" in _run_fails(tmp_path, capsys, BASE.replace("[tracking]", "[tracking"))
    assert main(["run", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "o")]) == 2
    assert "cannot read" in capsys.readouterr().err


# -- a file can never run code -----------------------------------------------------------------------
@pytest.mark.parametrize(
    ("where", "expression", "construct"),
    [
        ("model.dynamics[2]", "__import__('os').system('touch pwned')", "attribute access"),
        ("model.dynamics[2]", "__import__('os')", "call of '__import__'"),
        ("model.dynamics[2]", "x1.__class__", "attribute access"),
        ("model.dynamics[2]", "(lambda: u2)()", "lambda"),
        ("model.dynamics[2]", "[u2 for u2 in (1, 2)][0]", "subscript"),
        ("model.dynamics[2]", "sum(u2 for u2 in (1, 2))", "call of 'sum'"),
        ("model.dynamics[2]", "[u2 for u2 in (1, 2)]", "comprehension"),
        ("path.components[1]", "open('/etc/passwd')", "call of 'open'"),
        ("timing.expression", "eval('1') - v", "call of 'eval'"),
    ],
)
def test_code_in_expressions_is_rejected(tmp_path, capsys, monkeypatch, where, expression, construct):
    monkeypatch.chdir(tmp_path)
    q = json.dumps(expression)
    if where.startswith("model"):
        text = _edit('"u1*sin(x3)", "u2"]', f'"u1*sin(x3)", {q}]')
    elif where.startswith("path"):
        text = _edit('components = ["theta", "0.0"]', f'components = ["theta", {q}]')
    else:
        text = _edit('expression = "0.1*(theta_end - theta) + 1.0 - v"', f"expression = {q}")
    err = _run_fails(tmp_path, capsys, text)
    assert where in err and construct in err
    assert not (tmp_path / "pwned").exists()


def test_guide_example_file_is_valid():
    guide = (Path(__file__).resolve().parent.parent / "docs" / "guides" / "problems.md").read_text()
    section = guide.split("## As files", 1)[1]
    p = config.loads(section.split("```toml", 1)[1].split("```", 1)[0])
    assert p.model.state_names == ("x", "y", "psi") and p.path.dim == 3


def test_library_errors_are_prefixed_with_the_key(tmp_path, capsys):
    gap = BASE.replace(_PATH, '[path]\nkind = "segments"\nheading = true\nsegments = [{ type = "line", start = [0, 0], '
                       'end = [1, 0] }, { type = "line", start = [2, 0], end = [3, 0] }]')
    assert "path.segments[1]: starts at" in _run_fails(tmp_path, capsys, gap)
    big = BASE.replace(_PATH, '[path]\nkind = "polyline"\npoints = [[0, 0], [1, 0], [1, 0.1]]\ncorner_radius = 5')
    assert "path.corner_radius: 5 does not fit" in _run_fails(tmp_path, capsys, big)
    one = BASE.replace(_PATH, '[path]\nkind = "waypoints"\npoints = [[0, 0]]\nheading = true')
    assert "path.points: expected at least 2" in _run_fails(tmp_path, capsys, one)


def test_catalogue_models_dynamics_outputs_and_checks():
    from mpfc.models import bicycle, two_link_arm, xy_table

    car = bicycle(wheelbase=2.0)
    np.testing.assert_allclose(car.rhs([0, 0, 0, np.pi / 4], [2.0, 0.1]), [2.0, 0.0, 1.0, 0.1])
    np.testing.assert_allclose(np.asarray(car.h([1, 2, 3, 0.4])).ravel(), [1, 2, 3])
    assert car.x_ub[3] == 0.6 and car.u_ub[1] == 0.5
    table = xy_table(v_max=2.0, a_max=3.0, j_max=4.0)
    np.testing.assert_allclose(table.rhs([1, 2, 3, 4, 5, 6], [7, 8]), [2, 3, 7, 5, 6, 8])
    np.testing.assert_allclose(np.asarray(table.h([1, 2, 3, 4, 5, 6])).ravel(), [1, 4])
    np.testing.assert_allclose(table.x_ub, [np.inf, 2, 3, np.inf, 2, 3])
    arm = two_link_arm(l1=1.0, l2=0.5)
    np.testing.assert_allclose(np.asarray(arm.h([0, 0, 0, 0])).ravel(), [1.5, 0.0], atol=1e-15)
    np.testing.assert_allclose(np.asarray(arm.h([np.pi / 2, -np.pi / 2, 0, 0])).ravel(), [0.5, 1.0], atol=1e-15)
    np.testing.assert_allclose(arm.rhs([0, 0, 1, 2], [3, 4]), [1, 2, 3, 4])
    for make, match in (
        (lambda: bicycle(steer_max=2.0), "steer_max"),
        (lambda: bicycle(speed_min=3.0), "speed_min, speed_max"),
        (lambda: xy_table(j_max=0.0), "j_max"),
        (lambda: two_link_arm(q2_limits=(1.0, 0.5)), "q2_limits"),
        (lambda: two_link_arm(l1=-1.0), "l1"),
    ):
        with pytest.raises(ConfigurationError, match=match):
            make()


def test_terminal_region_keys():
    text = _edit("v_ref = 1.0", "v_ref = 1.0\nterminal_level = 50.0\nterminal_on_path = true")
    p = config.loads(text)
    assert p.path_following.terminal_level == 50.0
    assert p.path_following.terminal_on_path is True
    ocp = p.path_following.ocp()
    assert ocp.ce is not None and ocp.ce_lb is not None


def test_terminal_level_must_be_positive(tmp_path, capsys):
    err = _run_fails(tmp_path, capsys, _edit("v_ref = 1.0", "v_ref = 1.0\nterminal_level = -1.0"))
    assert "path_following.terminal_level" in err

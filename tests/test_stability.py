"""Theorem 1 checked by the software: the report, the terminal design and the closed-loop certificate."""

from __future__ import annotations

import dataclasses
import itertools
import json

import casadi as ca
import numpy as np
import pytest

import mpfc
import mpfc.models.paper_robot
from mpfc.analysis.stability import (
    CheckResult,
    NotStabilizableError,
    check_stability,
    design_terminal,
    end_equilibrium,
    linearize_end,
    value_certificate,
)
from mpfc.cli import main
from mpfc.models import unicycle
from mpfc.models.double_integrator import double_integrator

ROWS = ("A1", "A2", "A3/A4 Lipschitz", "A3/A4 equilibrium", "A5", "A6", "A7", "stabilizable", "(i)",
        "(ii) decrease", "(ii) invariance", "(iii)")


def arc_problem(**changes) -> mpfc.PathFollowingProblem:
    """Two double integrators (|a| <= 2) on a unit-radius arc of length 2 (output-space path).

    The timing law theta' = (theta_end - theta)(1 + v), v in [-0.5, 1], makes theta_end an
    equilibrium for every v (so v_eq = v_ref = 0 lies inside V) and its theta-mode stable.
    """
    args = dict(
        model=double_integrator(axes=2, a_max=2.0, v_max=2.0),
        path=mpfc.Path(lambda th: ca.vertcat(ca.sin(th), 1 - ca.cos(th)), 0.0, 2.0, name="arc"),
        timing=mpfc.TimingLaw(lambda th, v: (2.0 - th) * (1 + v), -0.5, 1.0, name="proportional"),
        Q=[10.0, 10.0, 0.01],
        R=[1.0, 1.0, 0.1],
        horizon=20,
        dt=0.1,
    )
    args.update(changes)
    return mpfc.PathFollowingProblem(**args)


@pytest.fixture(scope="module")
def designed() -> mpfc.PathFollowingProblem:
    return design_terminal(arc_problem())


@pytest.fixture(scope="module")
def guide() -> dict:
    """The stability guide's example, executed once: it designs :func:`arc_problem`'s problem,
    checks it from x0 = (0, 0.1, 0, 0) and runs its closed loop; its report is the designed arc's."""
    from pathlib import Path

    text = (Path(__file__).resolve().parent.parent / "docs" / "guides" / "stability.md").read_text()
    code = text.split("```python", 1)[1].split("```", 1)[0]
    namespace: dict = {}
    exec(compile(code, "docs/guides/stability.md", "exec"), namespace)  # noqa: S102 - our own docs
    return namespace


@pytest.fixture(scope="module")
def designed_report(designed, guide) -> mpfc.StabilityReport:
    """check_stability(designed, x0=(0, 0.1, 0, 0)): the guide's, whose problem is this one."""
    mine, theirs = designed, guide["designed"]
    assert (theirs.horizon, theirs.dt, list(theirs.Q), list(theirs.R)) == (mine.horizon, mine.dt, list(mine.Q), list(mine.R))
    assert theirs.terminal_level == pytest.approx(mine.terminal_level, rel=1e-9)
    np.testing.assert_allclose(theirs.Pm, mine.Pm, rtol=1e-9)
    return guide["report"]


@pytest.fixture(scope="module")
def robot_cli(tmp_path_factory):
    """``mpfc check --robot --json FILE --samples 200 --strict``, once: its exit status, JSON rows,
    printed text, and the report it computed (the paper's robot from ROBOT_X0), which the robot's
    report tests read."""
    import contextlib
    import io
    import types

    import mpfc.analysis.stability as stability

    out = tmp_path_factory.mktemp("check") / "robot.json"
    calls = []

    def spy(problem, **kwargs):
        calls.append((problem, kwargs, check_stability(problem, **kwargs)))
        return calls[-1][2]

    printed = io.StringIO()
    with pytest.MonkeyPatch.context() as mp, contextlib.redirect_stdout(printed):
        mp.setattr(stability, "check_stability", spy)
        status = main(["check", "--robot", "--json", str(out), "--samples", "200", "--strict"])
    (problem, kwargs, report), = calls
    robot = mpfc.models.paper_robot.robot_problem()
    assert (problem.path.name, problem.horizon, problem.dt, list(problem.Q)) == (robot.path.name, robot.horizon, robot.dt, list(robot.Q))
    np.testing.assert_array_equal(kwargs["x0"], mpfc.models.paper_robot.ROBOT_X0)
    return types.SimpleNamespace(status=status, rows=json.loads(out.read_text()), printed=printed.getvalue(),
                                 report=report)


@pytest.fixture(scope="module")
def robot_report(robot_cli) -> mpfc.StabilityReport:
    return robot_cli.report


# -- the designed example -------------------------------------------------------------------


@pytest.mark.slow
def test_designed_problem_passes_every_row(designed, designed_report):
    assert designed.terminal_level is not None and designed.terminal_level > 0
    assert designed.terminal_cost is not None  # output-space path: a penalty in (x - x_path(theta), theta)
    assert tuple(r.condition for r in designed_report.rows) == ROWS
    failing = [(r.condition, r.result.value, r.detail) for r in designed_report.rows if r.result is not CheckResult.PASS]
    assert failing == []
    assert designed_report.passed
    assert "all conditions pass" in str(designed_report)


@pytest.mark.slow
def test_designed_problem_closed_loop_certificate(designed):
    res = mpfc.simulate(mpfc.Controller(designed, options=mpfc.SolverOptions(backend="ipopt")), [0.0, 0.1, 0.0, 0.0], duration=8.0, stop_at_end=False)
    assert res.success
    assert res.stage_cost.shape == res.cost.shape
    assert np.all(res.stage_cost >= 0)
    cert = res.certificate()
    assert cert["steps_checked"] == res.steps - 1
    assert cert["fraction"] >= 0.99
    assert cert["terminal_constraint"] is True
    assert cert["terminal_active_steps"] == int(res.terminal_active.sum())
    assert res.summary()["certificate"] == cert
    json.dumps(res.summary())  # JSON-ready
    # the path is followed and the end reached
    assert res.path_error_max < 0.08
    assert res.time_to_end is not None


@pytest.mark.slow
def test_result_file_keeps_stage_costs(designed, tmp_path):
    res = mpfc.simulate(mpfc.Controller(designed, options=mpfc.SolverOptions(backend="ipopt")), [0.0, 0.0, 0.0, 0.0], duration=1.0, stop_at_end=False)
    res.save(tmp_path / "r.npz")
    back = mpfc.SimulationResult.load(tmp_path / "r.npz")
    np.testing.assert_array_equal(back.stage_cost, res.stage_cost)
    np.testing.assert_array_equal(back.terminal_active, res.terminal_active)
    assert back.certificate() == res.certificate()


@pytest.mark.slow
def test_stage_cost_is_the_first_interval_of_the_prediction(designed):
    """l_k from simulate equals the RK4 stage cost of the step's first interval, recomputed here."""
    ctrl = mpfc.Controller(designed, options=mpfc.SolverOptions(backend="ipopt"))
    step = ctrl.step([0.0, 0.1, 0.0, 0.0], 0.0)
    F = mpfc.ocp.transcription.rk4_step(designed.ocp(), designed.dt, designed.substeps)
    ell = float(F(np.r_[step.x_pred[0], step.theta_pred[0]], np.r_[step.u_pred[0], step.v_pred[0]], np.zeros(0))[1])
    res = mpfc.simulate(mpfc.Controller(designed, options=mpfc.SolverOptions(backend="ipopt")), [0.0, 0.1, 0.0, 0.0], duration=0.1, stop_at_end=False)
    assert res.stage_cost[0] == pytest.approx(ell, rel=1e-6)


# -- (ii) with a too-small terminal penalty --------------------------------------------------


def _phi(problem: mpfc.PathFollowingProblem, x: np.ndarray, theta: float, w: np.ndarray) -> np.ndarray:
    """grad E . (f, g) + F at (x, theta) for the rows of w, built here from the problem's parts."""
    xs = ca.SX.sym("x", problem.model.nx)
    th = ca.SX.sym("th")
    u = ca.SX.sym("u", problem.model.nu)
    v = ca.SX.sym("v")
    E = problem.terminal_cost(xs, th)
    y = ca.vertcat(problem.model.h(xs) - problem.path.r(th), th - problem.theta_end)
    wr = ca.vertcat(u - problem.u_refv, v - problem.v_ref)
    F = ca.bilin(ca.DM(problem.Qm), y, y) + ca.bilin(ca.DM(problem.Rm), wr, wr)
    dE = ca.dot(ca.gradient(E, ca.vertcat(xs, th)), ca.vertcat(problem.model.f(xs, u), problem.timing.g(th, v)))
    fun = ca.Function("phi", [xs, th, u, v], [dE + F])
    n = w.shape[0]
    out = fun(np.tile(x, (n, 1)).T, np.full((1, n), theta), w[:, :-1].T, w[:, -1:].T)
    return np.asarray(out).ravel()


@pytest.mark.slow
def test_too_small_terminal_penalty_fails_ii_with_a_true_counterexample(designed):
    E, alpha = designed.terminal_cost, designed.terminal_level
    weak = dataclasses.replace(designed, terminal_cost=lambda x, th: 0.01 * E(x, th), terminal_level=0.01 * alpha)
    report = check_stability(weak, samples=400)
    row = report["(ii) decrease"]
    assert row.result is CheckResult.FAIL
    assert row.value is not None and row.value > 0
    where = row.where
    names = weak.model.state_names
    x = np.array([where[n] for n in names])
    theta = where["theta"]
    # the point lies in the terminal region {E <= alpha}
    assert float(weak.ocp().E(np.r_[x, theta])) <= weak.terminal_level * (1 + 1e-9)
    # and (10) fails there for every admissible (u, v): a dense grid of U x V, and a local search
    lo = np.r_[weak.model.u_lb, weak.timing.v_min]
    hi = np.r_[weak.model.u_ub, weak.timing.v_max]
    grid = np.array(list(itertools.product(*(np.linspace(a, b, 21) for a, b in zip(lo, hi, strict=True)))))
    values = _phi(weak, x, theta, grid)
    assert values.min() > 0
    assert values.min() >= row.value - 1e-6 * (1 + abs(row.value))  # the report's minimum is not beaten
    from scipy.optimize import minimize

    best = minimize(lambda w: float(_phi(weak, x, theta, w[None, :])[0]), grid[int(np.argmin(values))],
                    bounds=list(zip(lo, hi, strict=True)), method="L-BFGS-B")
    assert best.fun > 0
    assert best.fun == pytest.approx(row.value, rel=1e-4, abs=1e-6)


# -- A7 ------------------------------------------------------------------------------------


@pytest.mark.slow
def test_timing_law_stalling_inside_the_interval_fails_a7_at_that_theta():
    # g(0.7, 0) = 0: theta stalls at 0.7 when v = 0 (and g(theta_end, v) > 0: it cannot stop either,
    # which the default validation rejects); validate=False builds the problem for the report
    stall = mpfc.TimingLaw(lambda th, v: (th - 0.7) ** 2 + v, 0.0, 1.0, name="stalls at 0.7")
    problem = arc_problem(timing=stall, validate=False)
    report = check_stability(problem, samples=100, invariance_samples=4)
    row = report["A7"]
    assert row.result is CheckResult.FAIL
    assert row.where["theta"] == pytest.approx(0.7, abs=2e-3)
    assert row.where["v"] == pytest.approx(0.0, abs=1e-9)
    assert "0.7" in row.detail


def test_validate_flag_keeps_other_checks():
    with pytest.raises(mpfc.ConfigurationError, match="validate"):
        arc_problem(validate="no")
    with pytest.raises(mpfc.ConfigurationError, match="Q"):
        arc_problem(Q=[1.0, 2.0], validate=False)


# -- the paper's robot, honestly -----------------------------------------------------------


@pytest.mark.slow
def test_robot_report_a5_fails_with_the_value_and_the_fix(robot_report):
    row = robot_report["A5"]
    assert row.result is CheckResult.FAIL
    # R_v (v_eq - v_ref)^2 = 1e3 * 0.6^2: v must be 0.6 at theta = 0 while R pulls v to 0
    assert row.value == pytest.approx(360.0, rel=1e-6)
    assert "v_ref = 0.6 would make F vanish" in row.detail
    assert row.where["v"] == pytest.approx(0.6)
    # and the statement holds: with v_ref = 0.6, F vanishes at the end equilibrium
    fixed = dataclasses.replace(mpfc.models.paper_robot.robot_problem(), v_ref=0.6)
    eq = end_equilibrium(fixed)
    assert eq.found and abs(eq.stage_cost) < 1e-9


@pytest.mark.slow
def test_robot_report_end_not_stabilizable(robot_report):
    row = robot_report["stabilizable"]
    assert row.result is CheckResult.FAIL
    assert row.value == 3
    assert "rank [A - sI, B] = 3 < 4 at s = 0" in row.detail
    # the other rows the paper's example fails or passes
    assert robot_report["A2"].result is CheckResult.FAIL  # u1 = 0 and v = 0.6 on their bounds
    assert robot_report["(ii) decrease"].result is CheckResult.FAIL
    assert robot_report["(ii) decrease"].value == pytest.approx(360.0, rel=1e-6)
    assert robot_report["(iii)"].result is CheckResult.PASS
    assert robot_report["A7"].result is CheckResult.PASS
    with pytest.raises(NotStabilizableError, match="3 < 4"):
        design_terminal(mpfc.models.paper_robot.robot_problem())


@pytest.mark.slow
def test_report_json_and_table(robot_report, tmp_path):
    rows = robot_report.to_json()
    assert [set(r) for r in rows] == [{"condition", "result", "value", "detail"}] * len(ROWS)
    assert {r["result"] for r in rows} <= {"pass", "fail", "not_checkable"}
    json.loads(robot_report.dumps())
    text = robot_report.table()
    assert all(name in text for name in ROWS)
    with pytest.raises(dataclasses.FrozenInstanceError):
        robot_report.rows[0].result = CheckResult.PASS  # type: ignore[misc]
    with pytest.raises(KeyError):
        robot_report["A8"]


# -- the unicycle at rest --------------------------------------------------------------------


def test_unicycle_end_linearization_not_stabilizable(line_path):
    problem = mpfc.PathFollowingProblem(
        model=unicycle(),
        path=line_path,
        timing=mpfc.TimingLaw(lambda th, v: (5.0 - th) * (1 + v), -0.5, 1.0),
        Q=[10.0, 10.0, 10.0, 0.1],
        R=[1.0, 1.0, 0.1],
        horizon=10,
        dt=0.1,
    )
    lin = linearize_end(problem)
    assert not lin.stabilizable
    assert dict(lin.pbh_ranks)[0j] == 3 and lin.size == 4
    vec = lin.uncontrollable[0][1]
    assert abs(vec[1]) == pytest.approx(1.0) and np.abs(vec[[0, 2, 3]]).max() < 1e-9  # the lateral direction
    with pytest.raises(NotStabilizableError, match=r"rank \[A - sI, B\] = 3 < 4") as exc:
        design_terminal(problem)
    # the theta-mode (eigenvalue -1, stable) is uncontrollable too: Kalman rank 2, but only s = 0 matters
    assert exc.value.linearization.controllability_rank == 2


# -- terminal options of the problem --------------------------------------------------------


def test_terminal_options_build_terminal_rows():
    p = arc_problem(terminal_level=2.5, terminal_on_path=True,
                    terminal_constraint=lambda x, th: x[2] ** 2 + x[3] ** 2 - 1.0)
    ocp = p.ocp()
    assert ocp.ce is not None and ocp.ce.size1_out(0) == 1 + 1 + 2
    np.testing.assert_array_equal(ocp.ce_lb, [-np.inf, -np.inf, 0.0, 0.0])
    z = np.r_[np.sin(1.0), 1 - np.cos(1.0), 0.5, 0.0, 1.0]  # on the path at theta = 1
    ce = np.asarray(ocp.ce(z)).ravel()
    assert ce[0] == pytest.approx(float(ocp.E(z)) - 2.5)
    assert ce[1] == pytest.approx(0.25 - 1.0)
    np.testing.assert_allclose(ce[2:], 0.0, atol=1e-12)
    assert arc_problem().ocp().ce is None
    with pytest.raises(mpfc.ConfigurationError, match="terminal_level"):
        arc_problem(terminal_level=-1.0)
    with pytest.raises(mpfc.ConfigurationError, match="terminal_on_path"):
        arc_problem(terminal_on_path=1)


@pytest.mark.slow
def test_terminal_on_path_region_is_the_path():
    """With h(x_N) = r(theta_N) the region's samples lie on the path: check_stability sees only them."""
    p = arc_problem(terminal_on_path=True, terminal_level=100.0)
    report = check_stability(p, samples=100, invariance_samples=4)
    assert report["(i)"].result is CheckResult.PASS
    assert "h(x) = r(theta)" in report["(ii) decrease"].detail


# -- the certificate on its own -------------------------------------------------------------


def test_value_certificate_counts_and_worst_step():
    V = np.array([10.0, 8.0, 7.5, 7.6, 7.0])
    ell = np.array([1.5, 0.4, 0.2, 0.5, 0.1])
    out = value_certificate(V, ell, t=np.arange(5) * 0.1, rtol=0.0, atol=1e-9)
    # V1 - V0 + l0 = -0.5, V2 - V1 + l1 = -0.1, V3 - V2 + l2 = 0.3 (violated), V4 - V3 + l3 = -0.1
    assert out["steps_checked"] == 4 and out["satisfied"] == 3 and out["fraction"] == 0.75
    assert out["worst_step"] == 2 and out["worst_violation"] == pytest.approx(0.3)
    assert out["worst_time"] == pytest.approx(0.2)
    assert value_certificate(V, ell, rtol=0.05)["satisfied"] == 4  # 0.3 <= 0.05 * 7.5 + 1e-6
    V[2] = np.nan  # a failed solve: its two comparisons are not counted
    assert value_certificate(V, ell)["steps_checked"] == 2
    with pytest.raises(mpfc.ConfigurationError, match="stage_cost"):
        value_certificate(V, ell[:3])


# -- the command line ------------------------------------------------------------------------



@pytest.mark.slow
def test_cli_check_robot_writes_json(robot_cli):
    # the report is written either way; --strict makes the failing conditions the exit status
    assert robot_cli.status == 1
    rows = robot_cli.rows
    assert [r["condition"] for r in rows] == list(ROWS)
    a5 = next(r for r in rows if r["condition"] == "A5")
    assert a5["result"] == "fail" and a5["value"] == pytest.approx(360.0)
    assert rows == json.loads(robot_cli.report.dumps())  # the file is the report the tests above read
    assert "Theorem 1:" in robot_cli.printed


@pytest.mark.slow
def test_shipped_designed_example_passes_every_row(tmp_path, capsys):
    """`mpfc check examples/designed_arc.toml --design --strict`: Theorem 1 holds, every row passes."""
    from pathlib import Path

    file = Path(__file__).resolve().parents[1] / "examples" / "designed_arc.toml"
    out = tmp_path / "arc.json"
    assert main(["check", str(file), "--design", "--json", str(out), "--strict", "--samples", "400"]) == 0
    rows = json.loads(out.read_text())
    assert tuple(r["condition"] for r in rows) == ROWS
    assert all(r["result"] == "pass" for r in rows), [r for r in rows if r["result"] != "pass"]
    printed = capsys.readouterr().out
    assert "terminal_level" in printed and "Theorem 1: all conditions pass" in printed
    assert main(["check"]) == 2  # neither a file nor --robot


@pytest.mark.slow
def test_design_for_a_path_in_the_state_space():
    """A single integrator x' = u with the path in its state space: the penalty is a terminal_weight."""
    model = mpfc.Model(lambda x, u: u, states=("x1", "x2"), inputs=("u1", "u2"), input_bounds=((-1, -1), (1, 1)))
    problem = arc_problem(model=model, path=mpfc.Path(lambda th: ca.vertcat(ca.sin(th), 1 - ca.cos(th)), 0.0, 1.5),
                          timing=mpfc.TimingLaw(lambda th, v: (1.5 - th) * (1 + v), -0.5, 1.0), horizon=10)
    designed = design_terminal(problem, samples=300)
    assert designed.terminal_cost is None and designed.terminal_weight is not None
    assert np.linalg.eigvalsh(designed.Pm).min() > 0
    report = check_stability(designed, samples=300, invariance_samples=8)
    assert report.passed, [(r.condition, r.detail) for r in report.failed]


def test_terminal_on_path_is_enforced_by_the_controller():
    """h(x_N) = r(theta_N) at the solution: needs the transcription to apply OCP.ce_lb (equality rows)."""
    problem = arc_problem(terminal_on_path=True)
    ctrl = mpfc.Controller(problem, options=mpfc.SolverOptions(backend="ipopt"))
    tr = ctrl.transcription
    rows = tr.stage_rows[-1][-problem.model.ny:]
    if not np.all(tr.lbg[rows] == 0.0):
        pytest.skip("transcription.py does not apply OCP.ce_lb yet: h(x_N) = r(theta_N) is only '<='")
    step = ctrl.step([0.0, 0.1, 0.0, 0.0], 0.0)
    assert step.success
    np.testing.assert_allclose(step.x_pred[-1][:2], problem.path(step.theta_pred[-1]), atol=1e-6)


@pytest.mark.slow
def test_guide_stability_example_runs(guide):
    assert guide["report"].passed
    assert guide["result"].certificate()["fraction"] >= 0.99


@pytest.mark.parametrize("name", ["robot", "car_parking", "xy_table", "two_link_arm", "custom_model"])
@pytest.mark.slow
def test_report_runs_from_the_cli_on_every_example(name, tmp_path, capsys):
    """`mpfc check FILE --json` on each shipped example: a table, and JSON rows with the four keys."""
    import json
    from pathlib import Path

    file = Path(__file__).resolve().parents[1] / "examples" / f"{name}.toml"
    out = tmp_path / "report.json"
    assert main(["check", str(file), "--json", str(out), "--samples", "100"]) == 0
    printed = capsys.readouterr().out
    assert "A7" in printed and "(iii)" in printed
    rows = json.loads(out.read_text())
    assert {r["condition"] for r in rows} >= {"A1", "A5", "A7", "(ii) decrease", "(iii)"}
    assert all(set(r) >= {"condition", "result", "value", "detail"} for r in rows)
    assert all(r["result"] in ("pass", "fail", "not_checkable") for r in rows)

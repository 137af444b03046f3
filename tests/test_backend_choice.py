"""The default back-end ``"auto"``: riccati where it takes every feature of the problem, IPOPT
otherwise, with the reason in the controller, the run's record and the commands' output; a
named back-end is never changed."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import mpfc
from mpfc.cli import main
from mpfc.files import problem_file as config
from mpfc.problem.soft import SoftConstraints
from mpfc.solvers import RiccatiSettings, layout_of
from mpfc.solvers.choice import choose_backend, riccati_refusal
from mpfc.solvers.options import options_from_keys

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


@pytest.fixture
def line_problem(unicycle_model, line_path) -> mpfc.PathFollowingProblem:
    return mpfc.PathFollowingProblem(
        model=unicycle_model, path=line_path, timing=mpfc.FirstOrderTiming(lam=0.01, c=0.55, v_max=0.5),
        Q=[1, 1, 1, 1], R=[1, 1, 1], horizon=5, dt=0.1)


def _choice(problem, options=None):
    return choose_backend(problem.ocp(parametric=True), options or mpfc.SolverOptions())


def test_auto_is_the_default_of_options_and_files():
    assert mpfc.SolverOptions().backend == "auto"
    assert options_from_keys({}).backend == "auto"
    assert options_from_keys({"backend": "rti"}).backend == "rti"
    assert mpfc.SolverOptions(backend="riccati").with_backend("auto") == mpfc.SolverOptions()


def test_auto_takes_riccati_where_it_takes_every_feature(line_problem):
    c = _choice(line_problem)
    assert c.backend == "riccati" and c.automatic and c.options.backend == "riccati"
    assert "least-squares cost" in c.reason and "compiled = true" in c.reason
    bounded = dataclasses.replace(line_problem.model, state_bounds=((-np.inf, -1.0, -np.inf), (np.inf, 1.0, np.inf)))
    soft = dataclasses.replace(line_problem, model=bounded, soft=SoftConstraints(state_bounds=1.0))
    c = _choice(soft)
    assert c.backend == "riccati" and "soft constraints" in c.reason
    c = _choice(line_problem, mpfc.SolverOptions(compiled=True))
    assert c.options.compiled and "built on first use" in c.reason
    assert c.line().startswith("backend: riccati compiled (auto: riccati takes every feature")


def test_auto_takes_ipopt_for_what_riccati_refuses(line_problem, user_cost_problem):
    c = _choice(user_cost_problem)
    assert c.backend == "ipopt" and c.automatic and "not least squares" in c.reason
    assert riccati_refusal(user_cost_problem.ocp(parametric=True)) is not None
    ends = dataclasses.replace(line_problem, terminal_on_path=True)
    c = _choice(ends)
    assert c.backend == "ipopt" and "terminal equality" in c.reason
    c = _choice(line_problem, mpfc.SolverOptions(raw={"ipopt.linear_solver": "mumps"}))
    assert c.backend == "ipopt" and "raw solver options" in c.reason
    assert riccati_refusal(line_problem.ocp(parametric=True)) is None


def test_a_named_backend_is_never_changed(line_problem, user_cost_problem):
    for name in ("ipopt", "rti", "sqp"):
        opts = mpfc.SolverOptions(backend=name)
        c = _choice(line_problem, opts)
        assert c.backend == name and not c.automatic and c.options is opts
        assert c.line() == f"backend: {name} (named in the solver options)"
    with pytest.raises(mpfc.ConfigurationError, match="least-squares"):  # riccati named: refused, not replaced
        mpfc.Controller(user_cost_problem, options=mpfc.SolverOptions(backend="riccati"))


def test_auto_refuses_settings_of_one_backend():
    with pytest.raises(mpfc.ConfigurationError, match=r"^riccati: backend 'auto' does not read RiccatiSettings"):
        mpfc.SolverOptions(riccati=RiccatiSettings(cold_start="sqp"))
    with pytest.raises(mpfc.ConfigurationError, match=r"^solver.cold_start: backend 'auto' does not read it"):
        options_from_keys({"cold_start": "sqp"})
    with pytest.raises(mpfc.ConfigurationError, match=r"^backend: expected 'auto' or one of \['ipopt'"):
        mpfc.SolverOptions(backend="acados")
    with pytest.raises(mpfc.ConfigurationError, match=r"^solver.backend: expected 'auto' or one of"):
        options_from_keys({"backend": "acados"})
    with pytest.raises(mpfc.ConfigurationError, match=r"^backend: 'auto' is resolved from the problem"):
        layout_of("auto")


def test_the_controller_and_the_record_say_which_and_why(line_problem, user_cost_problem):
    ctl = mpfc.Controller(line_problem)
    assert ctl.requested_options.backend == "auto" and ctl.options.backend == "riccati"
    assert ctl.backend.name == "riccati" and ctl.backend_choice.automatic
    r = mpfc.simulate(ctl, np.array([0.0, 0.1, 0.0]), duration=0.5)
    assert r.meta["backend"] == "riccati"
    assert r.meta["backend_choice"].startswith("backend: riccati (auto: riccati takes every feature")
    assert r.summary()["backend"] == r.meta["backend_choice"]
    assert r.success and np.nanmax(r.path_error) <= 0.2  # measured 0.1 (the start's offset)
    ctl = mpfc.Controller(user_cost_problem)
    assert ctl.options.backend == "ipopt" and "not least squares" in ctl.backend_choice.reason


def test_commands_print_the_choice(capsys):
    assert main(["run", str(EXAMPLES / "agv_aisle.toml"), "--check"]) == 0
    out = capsys.readouterr().out
    assert "path_following: backend: riccati (auto: riccati takes every feature" in out
    assert main(["run", str(EXAMPLES / "robot.toml"), "--check"]) == 0  # the paper's comparison names IPOPT
    assert "path_following: backend: ipopt (named in the solver options)" in capsys.readouterr().out
    assert config.load(EXAMPLES / "robot.toml").solver.backend == "ipopt"

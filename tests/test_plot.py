"""Figures of mpfc.analysis.plot: layout, contents, saving and argument errors (short robot loops)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from matplotlib.figure import Figure

import mpfc
from mpfc.analysis.plot import plot_comparison, plot_result
from mpfc.errors import ConfigurationError
from mpfc.models.paper_robot import ROBOT_X0, robot_path, robot_problem, robot_tracking_problem

V_BOUNDS = (0.0, 0.6)


@pytest.fixture(scope="module")
def results() -> tuple[mpfc.SimulationResult, mpfc.SimulationResult]:
    pf = mpfc.simulate(mpfc.Controller(robot_problem(), options=mpfc.SolverOptions(backend="ipopt")), ROBOT_X0, duration=1.0, stop_at_end=False)
    tr = mpfc.simulate(mpfc.Controller(robot_tracking_problem(), options=mpfc.SolverOptions(backend="ipopt")), ROBOT_X0, duration=1.0, stop_at_end=False)
    return pf, tr


@pytest.fixture(scope="module")
def path() -> mpfc.Path:
    return robot_path()


@pytest.fixture(scope="module")
def comparison(results, path) -> Figure:
    pf, tr = results
    return plot_comparison(pf, tr, path, v_bounds=V_BOUNDS, title="robot")


def _axes(fig: Figure, label: str):
    (ax,) = [a for a in fig.axes if a.get_label() == label]
    return ax


def _lines(ax, gid: str):
    return [ln for ln in ax.get_lines() if ln.get_gid() == gid]


@pytest.mark.slow
def test_comparison_layout(comparison, results):
    pf, _ = results
    nx, nu = pf.x.shape[1], pf.u.shape[1]
    assert len(comparison.axes) == 1 + (nu + 1) + 2 * nx == 10
    labels = [a.get_label() for a in comparison.axes]
    assert labels == ["plane", "input:u1", "input:u2", "input:v",
                      "tracking:x1", "tracking:x2", "tracking:x3",
                      "path_following:x1", "path_following:x2", "path_following:x3"]
    titles = {a.get_title() for a in comparison.axes} - {""}
    assert titles == {"a) movement in x1-x2 plane", "b) input signals", "c) tracking", "d) path-following"}
    assert comparison.get_suptitle() == "robot"


def test_plane_panel(comparison, results, path):
    pf, tr = results
    ax = _axes(comparison, "plane")
    (path_line,) = _lines(ax, "path")
    assert path_line.get_xdata().size == 1000
    np.testing.assert_allclose(path_line.get_ydata(), path(path.samples(1000))[:, 1])
    trajectories = _lines(ax, "trajectory")
    assert len(trajectories) == 2
    assert [ln.get_xdata().size for ln in trajectories] == [tr.steps, pf.steps]
    np.testing.assert_allclose(trajectories[0].get_xdata(), tr.x[:, 0])
    np.testing.assert_allclose(trajectories[1].get_ydata(), pf.x[:, 1])
    assert trajectories[0].get_linestyle() == "-"
    assert trajectories[1].get_linestyle() == "--"
    headings = _lines(ax, "heading")
    assert 2 <= len(headings) <= 16
    assert ax.get_aspect() == 1.0
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert legend == ["path", "tracking", "path following"]


def test_no_heading_markers(results, path):
    pf, tr = results
    fig = plot_comparison(pf, tr, path, heading_index=None)
    assert _lines(_axes(fig, "plane"), "heading") == []
    assert _lines(_axes(fig, "input:v"), "bound") == []  # no v_bounds given


def test_input_panel_bounds(comparison, results):
    pf, tr = results
    for j, name in enumerate(pf.input_names):
        ax = _axes(comparison, f"input:{name}")
        inputs = _lines(ax, "input")
        assert [ln.get_xdata().size for ln in inputs] == [tr.steps, pf.steps]
        bounds = sorted(float(ln.get_ydata()[0]) for ln in _lines(ax, "bound"))
        np.testing.assert_allclose(bounds, [pf.u_lb[j], pf.u_ub[j]])
    ax_v = _axes(comparison, "input:v")
    (v_line,) = _lines(ax_v, "input")
    np.testing.assert_allclose(v_line.get_ydata(), pf.v)
    assert sorted(float(ln.get_ydata()[0]) for ln in _lines(ax_v, "bound")) == list(V_BOUNDS)


def test_infinite_bounds_skipped(results, path):
    pf, tr = results
    free = dataclasses.replace(pf, u_ub=np.array([np.inf, np.inf]))
    free_tr = dataclasses.replace(tr, u_ub=np.array([np.inf, np.inf]))
    fig = plot_comparison(free, free_tr, path, v_bounds=(0.0, np.inf))
    for name in ("input:u1", "input:u2", "input:v"):
        assert len(_lines(_axes(fig, name), "bound")) == 1


def test_state_panels(comparison, results, path):
    for kind, r in zip(("tracking", "path_following"), results[::-1], strict=True):
        ref = path(r.theta)
        for i, name in enumerate(r.state_names):
            ax = _axes(comparison, f"{kind}:{name}")
            (state,) = _lines(ax, "state")
            (reference,) = _lines(ax, "reference")
            np.testing.assert_allclose(state.get_ydata(), r.x[:, i])
            np.testing.assert_allclose(reference.get_ydata(), ref[:, i])
            assert reference.get_xdata().size == r.steps


@pytest.mark.slow
def test_savefig_png(comparison, results, path, tmp_path):
    out = tmp_path / "fig1.png"
    comparison.savefig(out, dpi=60)
    data = out.read_bytes()
    assert len(data) > 1000 and data.startswith(b"\x89PNG\r\n\x1a\n")
    single = tmp_path / "single.png"
    plot_result(results[0], path, heading_index=2).savefig(single, dpi=60)
    assert single.read_bytes().startswith(b"\x89PNG")


@pytest.mark.parametrize("which", [0, 1])
def test_plot_result(results, path, which):
    r = results[which]
    fig = plot_result(r, path)
    has_v = r.kind == "path_following"
    assert len(fig.axes) == 2 + r.u.shape[1] + int(has_v)
    assert len(_lines(_axes(fig, "plane"), "trajectory")) == 1
    ax_e = _axes(fig, "path_error")
    assert ax_e.get_yscale() == "log"
    (err,) = _lines(ax_e, "path_error")
    assert err.get_xdata().size == r.steps
    assert len(_lines(_axes(fig, "input:u1"), "bound")) == 2


def test_error_different_names(results, path):
    pf, tr = results
    renamed = dataclasses.replace(tr, state_names=("a", "b", "c"))
    with pytest.raises(ConfigurationError, match="tracking: .*state names"):
        plot_comparison(pf, renamed, path)
    renamed = dataclasses.replace(tr, input_names=("speed", "yaw"))
    with pytest.raises(ConfigurationError, match="tracking: .*input names"):
        plot_comparison(pf, renamed, path)


def _empty(r: mpfc.SimulationResult) -> mpfc.SimulationResult:
    nx, nu = r.x.shape[1], r.u.shape[1]
    z = np.zeros(0)
    return dataclasses.replace(
        r, t=z, x=np.zeros((0, nx)), u=np.zeros((0, nu)), theta=z, v=z, path_error=z, solve_time=z,
        iterations=np.zeros(0, dtype=int), cost=z, status=(), fallback=np.zeros(0, dtype=bool),
    )


def test_error_empty_result(results, path):
    pf, tr = results
    with pytest.raises(ConfigurationError, match="path_following: .*at least one step"):
        plot_comparison(_empty(pf), tr, path)
    with pytest.raises(ConfigurationError, match="tracking: .*at least one step"):
        plot_comparison(pf, _empty(tr), path)
    with pytest.raises(ConfigurationError, match="result: .*at least one step"):
        plot_result(_empty(pf), path)


@pytest.mark.parametrize("indices", [(0, 3), (-1, 0), (1, 1), (0,), (0, 1, 2)])
def test_error_projection_indices(results, path, indices):
    pf, tr = results
    with pytest.raises(ConfigurationError, match="projection_indices"):
        plot_comparison(pf, tr, path, projection_indices=indices)
    with pytest.raises(ConfigurationError, match="projection_indices"):
        plot_result(pf, path, projection_indices=indices)


def test_error_other_arguments(results, path):
    pf, tr = results
    with pytest.raises(ConfigurationError, match="heading_index"):
        plot_comparison(pf, tr, path, heading_index=3)
    with pytest.raises(ConfigurationError, match="v_bounds"):
        plot_comparison(pf, tr, path, v_bounds=(1.0, 0.0))
    with pytest.raises(ConfigurationError, match="path"):
        plot_comparison(pf, tr, "not a path")
    with pytest.raises(ConfigurationError, match="tracking"):
        plot_comparison(pf, None, path)
    assert issubclass(ConfigurationError, ValueError)


# -- names: the model's outputs, inputs and states label the axes ----------------------------
@pytest.fixture(scope="module")
def xy_table_runs():
    """Three steps of path following and tracking on the X-Y table, whose output is (px, py)."""
    from pathlib import Path as FilePath

    from mpfc.files import problem_file as config

    pf = config.load(FilePath(__file__).resolve().parent.parent / "examples" / "xy_table.toml")
    runs = [mpfc.simulate(mpfc.Controller(dataclasses.replace(p, horizon=4), options=mpfc.SolverOptions(backend="ipopt")), pf.x0, duration=3 * p.dt,
                          stop_at_end=False) for p in (pf.path_following, pf.tracking)]
    return pf, runs


def test_output_names_are_the_states_an_output_picks_else_numbered():
    model = mpfc.Model(lambda x, u: u, states=["px", "py"], inputs=["ux", "uy"], output=lambda x: [x[1], 2 * x[0]])
    assert model.output_names == ("py", "y2")
    assert mpfc.Model(lambda x, u: u, states=["a", "b"], inputs=2).output_names == ("a", "b")  # no output: the states
    from mpfc.problem.model import output_names

    with pytest.raises(ConfigurationError, match=r"^output: expected a casadi.Function of one 3-vector"):
        output_names(model.h, ["a", "b", "c"])


def test_a_path_in_output_space_is_drawn_on_axes_named_by_the_models_outputs(xy_table_runs):
    pf, (pfr, trr) = xy_table_runs
    assert pf.model.output_names == ("px", "py")
    fig = plot_comparison(pfr, trr, pf.path, output=pf.model.h, heading_index=None)
    plane = _axes(fig, "plane")
    assert (plane.get_xlabel(), plane.get_ylabel()) == ("px", "py")
    for kind in ("tracking", "path_following"):
        assert [_axes(fig, f"{kind}:{n}").get_ylabel() for n in ("px", "py")] == ["px", "py"]
    assert [_axes(fig, f"input:{n}").get_ylabel() for n in ("jx", "jy")] == ["jx", "jy"]
    one = plot_result(pfr, pf.path, output=pf.model.h, heading_index=None)
    assert (_axes(one, "plane").get_xlabel(), _axes(one, "plane").get_ylabel()) == ("px", "py")


def test_the_corridor_figures_plane_is_named_by_the_outputs_or_the_states(xy_table_runs, results, path):
    from mpfc.analysis.plot_corridor import plot_corridor

    pf, (pfr, _) = xy_table_runs
    plane = _axes(plot_corridor({"path following": pfr}, pf.path, output=pf.model.h), "plane")
    assert (plane.get_xlabel(), plane.get_ylabel()) == ("px", "py")
    plane = _axes(plot_corridor({"path following": results[0]}, path), "plane")  # the robot: its states
    assert (plane.get_xlabel(), plane.get_ylabel()) == ("x1", "x2")

"""Animations: `mpfc animate RUN.npz --out FILE` writes the expected frames, for every catalogue model."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import mpfc
from mpfc.analysis.animate import animate, frame_count
from mpfc.cli import main
from mpfc.files import problem_file as config

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
# one shipped example per catalogue model
MODEL_EXAMPLES = {"unicycle": "robot", "bicycle": "car_parking", "xy_table": "xy_table",
                  "two_link_arm": "two_link_arm", "double_integrator": "designed_arc"}
STEPS = 5


def _short_run(stem: str, kind: str = "path_following") -> mpfc.SimulationResult:
    """STEPS closed-loop steps of an example with a short horizon (N = 4)."""
    pf = config.load(EXAMPLES / f"{stem}.toml")
    problem = dataclasses.replace(getattr(pf, kind), horizon=4)
    return mpfc.simulate(mpfc.Controller(problem, options=mpfc.SolverOptions(backend="ipopt")), pf.x0, duration=STEPS * problem.dt, stop_at_end=False)


def test_every_catalogue_model_has_an_example_here():
    assert set(MODEL_EXAMPLES) == set(mpfc.models.CATALOGUE)


@pytest.mark.parametrize("model", sorted(MODEL_EXAMPLES))
@pytest.mark.slow
def test_animate_command_writes_the_frames_for_each_model(model, tmp_path, capsys):
    run = _short_run(MODEL_EXAMPLES[model])
    assert run.steps == STEPS and model in run.meta["model"]
    assert run.prediction.shape == (STEPS, 5, run.prediction.shape[2])  # N + 1 = 5 predicted outputs per step
    assert run.meta["model_params"]  # what draws it to scale
    npz = tmp_path / "run.npz"
    run.save(npz)
    gif = tmp_path / "run.gif"
    assert main(["animate", str(npz), "--out", str(gif), "--stride", "2", "--dpi", "50"]) == 0
    assert f"{math.ceil(STEPS / 2)} frames of 250 x 200 pixels" in capsys.readouterr().out
    with Image.open(gif) as im:
        assert im.format == "GIF"
        assert im.n_frames == math.ceil(STEPS / 2)  # frames at k = 0, 2, 4
        assert im.size == (250, 200)  # a 5 x 4 inch panel at 50 dpi
        # consecutive frames differ: the system moves, the time and the prediction change
        im.seek(0)
        first = np.asarray(im.convert("RGB"), dtype=int)
        im.seek(im.n_frames - 1)
        last = np.asarray(im.convert("RGB"), dtype=int)
    assert np.abs(first - last).sum() > 0


@pytest.mark.slow
def test_side_by_side_mp4_of_path_following_and_tracking(tmp_path):
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")  # in the test extra: never skipped by make test
    pf, tr = _short_run("robot"), _short_run("robot", "tracking")
    out = animate([pf, tr], tmp_path / "robot.mp4", dpi=40)
    assert (out.frames, out.width, out.height) == (STEPS, 400, 160)
    assert out.fps == pytest.approx(10.0)  # real time: 1 / dt
    reader = imageio_ffmpeg.read_frames(str(out.path))
    meta = next(reader)
    reader.close()  # stops its ffmpeg process
    assert tuple(meta["size"]) == (400, 160)
    assert imageio_ffmpeg.count_frames_and_secs(str(out.path))[0] == STEPS
    # a shorter run holds its last frame: frames follow the longer one
    assert frame_count([pf, dataclasses.replace(tr, t=tr.t[:2], prediction=tr.prediction[:2])], 1) == STEPS


@pytest.mark.slow
def test_cli_run_with_animate_writes_the_animation(tmp_path):
    text = (EXAMPLES / "designed_arc.toml").read_text()
    text = text.replace("horizon = 20", "horizon = 4").replace("duration = 8.0", "duration = 0.6")
    text = text.replace("settle_time = 2.0", "settle_time = 0.0\nstop_at_end = false")  # a short run that passes
    file = tmp_path / "short.toml"
    file.write_text(text)
    out = tmp_path / "out"
    assert main(["run", str(file), "--out", str(out), "--quiet", "--animate", "--stride", "3"]) == 0
    with Image.open(out / "animation.gif") as im:
        assert im.n_frames == 2 and im.size == (800, 320)  # 6 steps, every 3rd; two panels side by side
    back = mpfc.SimulationResult.load(out / "path_following.npz")
    assert back.prediction.shape[:2] == (6, 5) and back.path_samples.shape[1] == 3


def test_bad_arguments_are_named(tmp_path):
    run = _short_run("designed_arc")
    with pytest.raises(mpfc.ConfigurationError, match=r"out: expected a file name ending in \.gif or \.mp4"):
        animate(run, tmp_path / "run.avi")
    with pytest.raises(mpfc.ConfigurationError, match="stride: expected an integer >= 1, got 0"):
        animate(run, tmp_path / "run.gif", stride=0)
    with pytest.raises(mpfc.ConfigurationError, match="fps: expected a number"):
        animate(run, tmp_path / "run.gif", fps=-1.0)
    with pytest.raises(mpfc.ConfigurationError, match=r"results\[0\]: no recorded prediction"):
        animate(dataclasses.replace(run, prediction=np.zeros((0, 0, 0))), tmp_path / "run.gif")
    with pytest.raises(mpfc.ConfigurationError, match=r"titles: expected 1 strings"):
        animate(run, tmp_path / "run.gif", titles=["a", "b"])
    assert main(["animate", str(tmp_path / "missing.npz"), "--out", str(tmp_path / "x.gif")]) == 2


def test_the_panels_axes_carry_the_models_output_names_also_from_a_saved_run(tmp_path):
    from matplotlib.figure import Figure

    from mpfc.analysis.animate import _Scene

    run = _short_run("xy_table")  # output (px, py) of the states px, vx, ax, py, vy, ay
    assert run.meta["output_names"] == ["px", "py"]
    run.save(tmp_path / "run.npz")
    for r in (run, mpfc.SimulationResult.load(tmp_path / "run.npz")):
        ax = Figure().add_subplot()
        _Scene(ax, r, "xy_table")
        assert (ax.get_xlabel(), ax.get_ylabel()) == ("px", "py")
    arm = _short_run("two_link_arm")  # an end-effector output is no state: numbered
    assert arm.meta["output_names"] == ["y1", "y2"]


def test_a_corridor_is_drawn_as_the_paths_edges_shifted_along_its_left_normal():
    from matplotlib.figure import Figure

    from mpfc.analysis.animate import _Scene

    run = _short_run("xy_table")
    ax = Figure().add_subplot()
    _Scene(ax, run, "xy_table", mpfc.Corridor(left=0.2, right=0.1))
    left, right = (line.get_xydata() for line in ax.get_lines() if line.get_gid() == "corridor")
    path = run.path_samples[:, 1:][:, :2]
    # the distance of each edge from the path is its width (the path's own ends aside)
    np.testing.assert_allclose(np.linalg.norm(left - path, axis=1)[5:-5], 0.2, rtol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(right - path, axis=1)[5:-5], 0.1, rtol=1e-9)
    with pytest.raises(mpfc.ConfigurationError, match=r"corridor: expected an mpfc.Corridor, got float"):
        _Scene(Figure().add_subplot(), run, "xy_table", 0.2)

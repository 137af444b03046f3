"""The arms through `mpfc export`: the Panda's package builds, runs, and equals the Python controller on the
file's closed loop against MuJoCo; the UR5's exports and builds. The generated code is compiled at -O0
(quick to build; every build has -ffp-contract=off, so the inputs agree to the last bit)."""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from mpfc import deploy
from mpfc.cli import main
from mpfc.files import problem_file as config
from mpfc.scenario import Scenario

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"

pytestmark = [pytest.mark.slow, pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("make") is None,
                                                   reason="needs gcc and make")]


def test_the_panda_package_equals_the_python_controller_on_its_mujoco_loop(tmp_path):
    file = EXAMPLES / "panda_board.toml"
    pf = config.load(file)
    options = replace(pf.solver.with_backend("rti"), compiled=False)
    py = deploy.python_twin(pf.path_following, options, projection=pf.projection, policy=pf.policy)
    deploy.export(py, tmp_path, x0=pf.x0, steps=int(round(pf.duration / pf.path_following.dt)), source=file)
    cc = deploy.load(tmp_path, pf.path_following, options=py.options, gen_cflags="-O0")
    rp, rc = Scenario(pf, controller=py).run(), Scenario(pf, controller=cc).run()
    assert rc.steps == rp.steps > 400  # measured: 452, the board's end reached at 4.51 s
    np.testing.assert_allclose(rc.u, rp.u, rtol=0, atol=1e-9)  # measured: 0.0
    np.testing.assert_allclose(rc.theta, rp.theta, rtol=0, atol=1e-9)
    assert rc.status == rp.status and rc.status_counts["success"] == rc.steps
    assert rc.verdict.passed and rc.path_error_max <= 1e-3  # measured: 0.61 mm on the MuJoCo plant
    # the package's own example (its nominal plant, 600 steps of 10 ms) builds and runs
    example = deploy.run_example(tmp_path, gen_cflags="-O0")
    assert example["steps"] == 600 and example["fallbacks"] == 0


def test_the_ur5_exports_and_builds(tmp_path, capsys):
    out = tmp_path / "ur5"
    assert main(["export", str(EXAMPLES / "ur5_seam.toml"), "--out", str(out)]) == 0
    assert "rti, N = " in capsys.readouterr().out
    example = deploy.run_example(out, gen_cflags="-O0")
    assert example["steps"] > 100 and example["fallbacks"] == 0

"""mpfc as a user installs it: built into an sdist and a wheel, the wheel installed into a new
virtual environment outside the checkout, and its commands run there.

``python -m build`` makes the sdist and then the wheel from the unpacked sdist, so a file that
the sdist misses is missing from the wheel too. Everything runs from a temporary directory with
``PYTHONPATH`` removed, so the package that runs is the installed wheel, not ``src/`` (checked
through ``mpfc.__file__``). pip installs the wheel into the new environment without an index and
without its dependencies: those (NumPy, CasADi, SciPy, Matplotlib, ...) the new environment finds
in the test's own, whose site-packages it sees through a path file written after the install
(installing them anew from the index took most of the module's time, and tested the index, not
the wheel). Compiled code goes to the test run's code cache, as every other test's does.
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import subprocess
import sys
import tarfile
import zipfile
from pathlib import Path

import pytest

import mpfc

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow


def _env(tmp: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    env.update(MPLBACKEND="Agg", PYTHONNOUSERSITE="1")
    env.setdefault("MPFC_CACHE_DIR", str(tmp / "cache"))
    return env


def _run(args: list[str], cwd: Path, env: dict[str, str], timeout: float = 600) -> subprocess.CompletedProcess[str]:
    done = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout, check=False)
    assert done.returncode == 0, f"{' '.join(args)} exited {done.returncode}:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    return done


def _tracked(*folders: str) -> set[str]:
    """The checkout's files under ``folders`` (as git tracks them; without git, as they lie)."""
    try:
        out = subprocess.run(["git", "ls-files", "--", *folders], cwd=ROOT, capture_output=True, text=True, check=True)
        return set(out.stdout.split())
    except (OSError, subprocess.CalledProcessError):
        return {str(p.relative_to(ROOT)) for f in folders for p in (ROOT / f).rglob("*")
                if p.is_file() and "__pycache__" not in p.parts}


@pytest.fixture(scope="module")
def dist(tmp_path_factory) -> dict[str, Path]:
    """The sdist and the wheel, built by ``python -m build`` (in an isolated build environment)."""
    out = tmp_path_factory.mktemp("dist")
    _run([sys.executable, "-m", "build", "--outdir", str(out), str(ROOT)], cwd=out, env=_env(out))
    (sdist,) = out.glob("*.tar.gz")
    (wheel,) = out.glob("*.whl")
    return {"sdist": sdist, "wheel": wheel}


@pytest.fixture(scope="module")
def venv(dist, tmp_path_factory) -> Path:
    """A new virtual environment outside the checkout with the wheel installed by pip (no index, no
    dependencies), which then sees the test environment's site-packages for the dependencies."""
    import sysconfig

    home = tmp_path_factory.mktemp("user")
    env = _env(home)
    _run([sys.executable, "-m", "venv", "--without-pip", str(home / "venv")], cwd=home, env=env)
    python = home / "venv" / "bin" / "python"
    _run([sys.executable, "-m", "pip", "--python", str(python), "install", "--quiet", "--no-index", "--no-deps",
          str(dist["wheel"])], cwd=home, env=env)
    site = _run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], cwd=home, env=env)
    ours = dict.fromkeys(sysconfig.get_paths()[k] for k in ("purelib", "platlib"))
    # plain directory lines: the .pth files in them (this checkout's editable install) stay inactive
    (Path(site.stdout.strip()) / "mpfc_test_dependencies.pth").write_text("".join(f"{p}\n" for p in ours))
    return home / "venv"


def test_the_sdist_carries_the_package_its_runtime_files_and_what_tests_it(dist):
    with tarfile.open(dist["sdist"]) as tar:
        top = f"mpfc-{mpfc.__version__}/"
        names = {n.removeprefix(top) for n in tar.getnames()}
    needed = _tracked("src/mpfc", "examples", "tests") | {"pyproject.toml", "README.md", "CHANGELOG.md"}
    assert needed - names == set()
    assert {"src/mpfc/deploy/c/mpfc.c", "src/mpfc/deploy/c/mpfc.h", "src/mpfc/deploy/c/main.c",
            "src/mpfc/deploy/c/Makefile", "src/mpfc/py.typed"} <= names


def test_the_wheel_holds_every_package_file_and_the_packages_version(dist):
    assert dist["wheel"].name == f"mpfc-{mpfc.__version__}-py3-none-any.whl"
    with zipfile.ZipFile(dist["wheel"]) as whl:
        names = set(whl.namelist())
        metadata = whl.read(f"mpfc-{mpfc.__version__}.dist-info/METADATA").decode()
        entry_points = whl.read(f"mpfc-{mpfc.__version__}.dist-info/entry_points.txt").decode()
    package = {n.removeprefix("src/") for n in _tracked("src/mpfc")}
    assert package - names == set()  # the C runtime, py.typed and every module
    assert {n.split("/")[0] for n in names} == {"mpfc", f"mpfc-{mpfc.__version__}.dist-info"}  # nothing else
    assert f"\nVersion: {mpfc.__version__}\n" in metadata
    assert f"mpfc-{mpfc.__version__}.dist-info/licenses/LICENSE" in names  # the MIT licence text
    assert "License-Expression: MIT" in metadata
    assert "mpfc = mpfc.cli.commands:main" in entry_points


def test_mpfc_runs_from_the_wheel_not_from_the_checkout(venv, tmp_path):
    code = "import mpfc, sys; print(mpfc.__file__); print(mpfc.__version__); print(sys.prefix)"
    lines = _run([str(venv / "bin" / "python"), "-c", code], cwd=tmp_path, env=_env(tmp_path)).stdout.split()
    where, version, prefix = lines
    assert Path(where).is_relative_to(venv) and "site-packages" in Path(where).parts
    assert not Path(where).is_relative_to(ROOT)
    assert version == mpfc.__version__ and Path(prefix) == venv


def test_mpfc_robot_runs_from_the_wheel(venv, tmp_path):
    _run([str(venv / "bin" / "mpfc"), "robot", "--out", "out"], cwd=tmp_path, env=_env(tmp_path))
    out = tmp_path / "out"
    assert (out / "figure1.png").stat().st_size > 10_000
    summary = json.loads((out / "summary.json").read_text())
    # measured: path-following max path error 2.5e-4 m (after the settle time), tracking's 0.12 m
    assert summary["path_following"]["path_error_max"] < 7.5e-4
    assert summary["tracking"]["path_error_max"] > 0.05


def _robot_path_error(x1: float, x2: float, theta: float) -> float:
    """Distance from (x1, x2) to the robot's path point r(theta) (examples/robot.toml's components)."""
    return math.hypot(x1 - theta / 2, x2 - 0.3 * math.sin(2 * math.pi * ((theta + 6) / 6) ** 2))


@pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("make") is None, reason="needs gcc and make")
def test_mpfc_export_of_a_problem_file_builds_and_runs_its_c_example(venv, tmp_path):
    shutil.copy(ROOT / "examples" / "robot.toml", tmp_path / "robot.toml")
    env = _env(tmp_path)
    printed = _run([str(venv / "bin" / "mpfc"), "export", "robot.toml", "--out", "pkg"], cwd=tmp_path, env=env).stdout
    assert "wrote pkg: rti" in printed and "make -C pkg" in printed
    pkg = tmp_path / "pkg"
    for name in ("mpfc.c", "mpfc.h", "main.c", "Makefile"):  # the runtime files shipped in the wheel
        assert (pkg / name).read_bytes() == (ROOT / "src" / "mpfc" / "deploy" / "c" / name).read_bytes()
    # the generated code at -O0: the same program, compiled in a fraction of the time
    _run(["make", "-s", "-j2", "GEN_CFLAGS=-O0", "mpfc_example"], cwd=pkg, env=env)
    ran = _run(["./mpfc_example"], cwd=pkg, env=env).stdout
    assert "150 steps, 0 fallbacks" in ran
    with open(pkg / "closed_loop.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    header = list(rows[0])
    assert len(rows) == 150 and {r["status"] for r in rows} == {"success"}
    # the first two state columns follow t: the robot's position; measured: 2.7e-4 m after 2 s
    # (the start is 0.3 m beside the path), theta -0.012 at 14.9 s (the path ends at 0)
    errors = [_robot_path_error(float(r[header[1]]), float(r[header[2]]), float(r["theta"]))
              for r in rows if float(r["t"]) >= 2.0]
    assert max(errors) < 8e-4
    assert -0.03 < float(rows[-1]["theta"]) <= 0.0

"""The Panda example (examples/panda_board.toml) on its MuJoCo plant: accuracy, speed, and the controller's costs.

Usage: python benchmarks/arm_panda.py [--out benchmarks/results/arm_panda.json]

One run measures, for the rti back-end in Python and compiled (the generated C of the whole step
built into a shared library):

- the closed loop against MuJoCo (0.5 kg payload, joint friction, computed torque at 1 kHz from the
  nominal URDF model): the tool's path error after the settle time (mean, max), its mean speed
  along the path, the orientation error (the angle of R_d^T R), the time to the path's end,
  violations of the joint limits on the plant;
- the feedback time (measurement to input) and the preparation time per step, medians and p99;
- the cold build of the compiled controller (a fresh cache directory), the C compiler's CPU time,
  and whether a weight change reuses the code (no rebuild).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np

import mpfc
from mpfc.files import problem_file as config
from mpfc.models.urdf import chain_of
from mpfc.paths.task import rotation_error
from mpfc.scenario import Scenario

FILE = Path(__file__).resolve().parents[1] / "examples" / "panda_board.toml"


def loop_row(label: str, pf: config.ProblemFile, controller: mpfc.Controller) -> dict:
    r = Scenario(pf, controller=controller).run()
    y = np.array([pf.model.output_of(x) for x in r.x])
    settled = r.t >= pf.settle_time
    angle = np.degrees(rotation_error(y[settled, 3:12], pf.path(r.theta[settled])[:, 3:12]))
    lim = chain_of(pf.model).limits
    q, dq = r.x[:, :7], r.x[:, 7:]
    inside = bool((q > lim.lower).all() and (q < lim.upper).all() and (np.abs(dq) < lim.velocity).all())
    fb = r.feedback_time[1:] * 1e3
    return {"controller": label, "path_error_mean_mm": r.path_error_mean * 1e3, "path_error_max_mm": r.path_error_max * 1e3,
            "tool_speed_m_s": float(np.linalg.norm(np.diff(y[:, :3], axis=0), axis=1).sum() / r.t[-1]),
            "orientation_median_deg": float(np.median(angle)), "orientation_max_deg": float(angle.max()),
            "time_to_end_s": r.time_to_end, "limits_kept": inside and not r.violations,
            "feedback_ms_median": float(np.median(fb)), "feedback_ms_p99": float(np.percentile(fb, 99)),
            "preparation_ms_median": float(np.median(r.preparation_time[1:]) * 1e3)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    pf = config.load(FILE)
    rows, builds = [], []
    rows.append(loop_row("rti, Python", pf, pf.controller("path_following")))
    with tempfile.TemporaryDirectory(prefix="mpfc_cold_") as cache:
        opts = dataclasses.replace(pf.solver, compiled=True, cache_dir=cache)
        t0 = time.perf_counter()
        compiled = mpfc.Controller(pf.path_following, options=opts)
        cold = time.perf_counter() - t0
        b = compiled.build
        q_file = np.asarray(pf.path_following.Q, dtype=float)
        q_file = np.diag(q_file) if q_file.ndim == 2 else q_file
        reused = compiled.update(Q=(1.5 * q_file).tolist())
        builds.append({"controller": "rti, compiled", "cold_build_s": cold, "compile_s": b.compile_seconds,
                       "compiler_cpu_s": b.compiler_cpu_seconds, "code_kB": b.code_bytes / 1e3,
                       "weight_change_reuses_code": bool(reused), "load": os.getloadavg()[0]})
        compiled.update(Q=q_file.tolist())
        rows.append(loop_row("rti, compiled", pf, compiled))
    for row in rows:
        print({k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()}, flush=True)
    for row in builds:
        print({k: (round(v, 3) if isinstance(v, float) else v) for k, v in row.items()}, flush=True)
    if a.out:
        loop_cols = list(rows[0])
        build_cols = list(builds[0])
        doc = {
            "title": "The Panda on the tilted board against MuJoCo",
            "summary": "benchmarks/arm_panda.py: examples/panda_board.toml (7 joints, kinematic model, dt = 10 ms, N = 10, "
                       "rti) against MuJoCo with a 0.5 kg payload and joint friction, computed torque at 1 kHz from the "
                       "nominal URDF model; path errors after the 0.2 s settle time.",
            "date": datetime.date.today().isoformat(),
            "machine": f"{platform.machine()}, {os.cpu_count()} cores of a shared VM",
            "command": "python benchmarks/arm_panda.py --out benchmarks/results/arm_panda.json",
            "versions": {"mpfc": mpfc.__version__, "casadi": ca.__version__, "python": platform.python_version()},
            "tables": [
                {"title": "Closed loop on the MuJoCo plant", "columns": [{"name": c} for c in loop_cols],
                 "rows": [[row[c] for c in loop_cols] for row in rows]},
                {"title": "Cold build of the compiled controller", "columns": [{"name": c} for c in build_cols],
                 "rows": [[row[c] for c in build_cols] for row in builds]},
            ],
        }
        Path(a.out).write_text(json.dumps(doc, indent=2) + "\n")


if __name__ == "__main__":
    main()

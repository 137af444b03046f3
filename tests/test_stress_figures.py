"""How ``mpfc stress`` judges its closed loops: what counts as a feasible start (R2)
and as a recovery (R4), checked on the judgement itself, without the hundreds of loops of a row."""

from __future__ import annotations

import numpy as np
import pytest

from mpfc.stress import FULL_PROBLEMS, loops, r2_starts, r3_plants, r4_faults, runner
from mpfc.stress.config import StressConfig
from mpfc.stress.outcomes import OUTCOMES

ARM = FULL_PROBLEMS[1]  # examples/two_link_arm.toml: joints q'' = u, |u| <= 0.5, q2 in [0.05, 2.8]


@pytest.mark.parametrize(("speed", "viable"), [(0.28, True), (0.35, False)])
def test_r2_viability_is_the_braking_distance_of_the_arm(speed, viable):
    # q2 is 0.1 rad below its limit and moving towards it: braking at |u| = 0.5 needs
    # speed^2 / (2 * 0.5) = 0.078 rad (viable) or 0.1225 rad (lost: at least 0.0225 over)
    x0 = np.array([-0.88, 2.7, 0.0, speed])
    excess = r2_starts._viability(ARM, x0, 10.0)
    assert excess is not None
    if viable:
        assert excess <= r2_starts.VIABLE_TOLERANCE
    else:
        over = speed**2 / (2 * 0.5) - 0.1
        assert excess >= 0.5 * over / 2.75  # scaled by q2's span of 2.75 rad (measured 0.0083)
    assert r2_starts._viable(ARM, "far", x0, 10.0) is viable
    assert r2_starts._viable(ARM, "outside", x0, 10.0) is None


def test_r2_counts_a_start_no_input_can_keep_in_its_bounds_as_infeasible():
    lost = np.array([-1.543, 2.797, -0.176, 0.284])  # a far start of R2's full tier: q2 0.003 from 2.8
    near = loops.problem_file(ARM).x0
    jobs = [(ARM, "rti", "far", lost, 10.0, False), (ARM, "rti", "near", near, 10.0, False)]
    # the loops' records as _r2_run writes them, without "viable" (journaled before the check)
    records = [{"cat": "far", "crash": None, "typed": True, "status0": "infeasible", "reached": False,
                "stalled": False, "failed_steps": 100, "x0": lost.tolist()},
               {"cat": "near", "crash": None, "typed": True, "status0": "success", "reached": True,
                "stalled": False, "failed_steps": 0, "x0": near.tolist()}]
    fig = r2_starts._r2_figures(jobs, lambda fn, js: [dict(r) for r in records], 10.0)
    assert fig["feasible_starts"] == 1 and fig["feasible_reached_end"] == 1.0
    assert fig["inside_bounds_reached_end"] == 0.5  # what the row counted before: the lost start missed
    assert fig["nonviable_near_far"] == [0, 1]
    assert fig["nonviable_failed_at_step_0"] == 1.0 and fig["nonviable_reached_end"] == 0
    assert fig["far_reached_end"] is None  # no far start left that can be kept in its bounds


def test_r4_counts_recovery_from_when_the_solves_compute_within_the_cap_again(monkeypatch):
    import time

    from mpfc.control import faults

    # the waits are a clock's jumps, not sleeps: a step is over the cap only where the test makes
    # it wait, whatever the machine's load (a real 0.5 s cap was passed by ordinary steps on a loaded machine)
    cap, jump, real = 60.0, [0.0], time.perf_counter
    monkeypatch.setattr(time, "perf_counter", lambda: real() + jump[0])
    monkeypatch.setattr(time, "sleep", lambda seconds: jump.__setitem__(0, jump[0] + seconds))

    class Preempted(faults.FaultyBackend):
        """After each injected overrun, the next two solves wait past the cap for a core (wall time, no CPU)."""

        def _run(self, fn, args, kwargs):
            n = self.solves
            out = super()._run(fn, args, kwargs)
            hit = {m for m, _ in self.injected}
            if n not in hit and (n - 1 in hit or n - 2 in hit):
                time.sleep(cap + 0.05)
            return out

    monkeypatch.setattr(faults, "FaultyBackend", Preempted)
    # overrun bursts of 1 at steps 5 and 16 (period 10), max_time = the cap (an overrun sleeps cap + 0.1 s);
    # the third failure in a row makes step 8 a cold start, which fits in the cap
    r = r4_faults._r4_run("robot", "rti", "overrun", 10, 1, 5, 20, cap=cap)
    assert r["crash"] is None and r["bursts"] == 2
    assert r["load_steps"] == 4  # each burst: two steps over the cap by waiting only
    assert r["recovered_wall"] == 0  # by the wall clock: nominal only 3 steps after each burst
    assert r["recovered"] == 2  # by what the controller did: nominal at the first solve it could be


def test_r3_reports_the_delayed_plants_apart():
    # plants 0, 2 without the input delay stay on the path, 1, 3 with it do not (the xy table
    # of R3's full tier: path errors 0.01-0.04 against 48-95 cm)
    runs = [{"crash": None, "reached": k % 2 == 0, "path_error_max": 0.01 if k % 2 == 0 else 50.0 + k,
             "silent": 0, "violations": 20 if k % 2 == 0 else 300, "delay": k % 2} for k in range(4)]
    cfg = StressConfig(problem="robot", backends=("rti",), runs=4, rows=("R3",))
    fig = r3_plants._row_r3(cfg, lambda fn, js: [dict(r) for r in runs])["rti"]
    assert fig["plants"] == 4 and fig["success_rate"] == 0.5 and fig["violations"] == 640
    assert fig["delay_0"]["plants"] == 2 and fig["delay_0"]["success_rate"] == 1.0
    assert fig["delay_0"]["path_error_max"] == pytest.approx(0.01)
    assert fig["delay_1"]["success_rate"] == 0.0 and fig["delay_1"]["path_error_p50"] == pytest.approx(52.0)


def _r2_record(cat, x0, *, reached, stalled=False, failed=0, status0="success", viable=True, crash=None):
    if crash is not None:
        return {"cat": cat, "crash": crash}
    return {"cat": cat, "crash": None, "viable": viable, "typed": True, "status0": status0, "reached": reached,
            "stalled": stalled, "failed_steps": failed, "x0": list(x0)}


def test_r2_records_every_start_with_its_outcome_in_the_paths_plane():
    # the robot's output is (x, y, heading) and its plane outputs 0 and 1: a start lies at x0[:2]
    recs = [_r2_record("near", [-3.0, 0.3, 0.0], reached=True),
            _r2_record("far", [1.0, 4.0, 0.5], reached=False, stalled=True),  # missed, reported stalled
            _r2_record("far", [2.0, -4.0, 0.1], reached=False, failed=3),  # missed, reported failed
            _r2_record("near", [-2.0, 0.5, 0.0], reached=False),  # missed and not reported: silent
            _r2_record("far", [0.0, 3.0, 0.0], reached=False, viable=False),
            _r2_record("outside", [9.0, 0.0, 0.0], reached=False, status0="infeasible_initial_state"),
            _r2_record("outside", [8.0, 0.0, 0.0], reached=False, status0="success"),
            _r2_record("outside", [7.0, 0.0, 0.0], reached=False, status0="max_iter"),
            _r2_record("near", [-1.0, 0.2, 0.0], reached=False, crash="RuntimeError: boom")]
    jobs = [("robot", "rti", r["cat"], np.array(r.get("x0", [-1.0, 0.2, 0.0])), 30.0, True) for r in recs]
    fig = r2_starts._r2_figures(jobs, lambda fn, js: [dict(r) for r in recs], 30.0)
    assert [s[1] for s in fig["starts"]] == ["reached", "reported", "reported", "silent", "nonviable", "classified",
                                             "solved", "unclassified", "crash"]
    assert [s[0] for s in fig["starts"]] == [r["cat"] for r in recs]
    assert [s[2:] for s in fig["starts"]] == [list(j[3][:2]) for j in jobs]  # a crashed start too, from its job
    assert set(OUTCOMES) == {s[1] for s in fig["starts"]}
    plane = r2_starts.path_in_plane("robot", n=50)
    assert plane["indices"] == [0, 1] and len(plane["path"]) == 50
    # the paper's path r(theta) = (theta / 2, 0.3 sin(2 pi ((theta + 6) / 6)^2)) from (-3, 0) to the origin
    assert plane["path"][0] == pytest.approx([-3.0, 0.0], abs=1e-6)
    assert plane["path"][-1] == pytest.approx([0.0, 0.0], abs=1e-6)


def _report():
    starts = [["near", "reached", 0.0, 0.0]] * 7 + [["far", "silent", 3.0, 1.0], ["outside", "classified", 5.0, 0.0]]
    return {"problem": "/x/examples/xy_table.toml", "tier": "full", "runs_per_backend": 9, "machine": "test",
            "plane": {"indices": [0, 1], "path": [[0.0, 0.0], [1.0, 0.5], [2.0, 0.0]]},
            "rows": {"R2": {"rti": {"starts": starts}, "ipopt": {"starts": starts[:7]}},
                     "R3": {"rti": {"silent_violations": 0, "path_errors": [[0, 0.01], [1, 0.03], [0, 0.02], [1, None]]}},
                     "R4": {"rti": {"crashes": 0, "nonfinite_inputs_applied": 0, "poisoned": 0,
                                    "recovered_by_kind": {"max_iter": [4, 4], "overrun": [3, 4]}},
                            "ipopt": {"crashes": 0, "nonfinite_inputs_applied": 0, "poisoned": 0,
                                      "recovered_by_kind": {"max_iter": [2, 4], "overrun": [4, 4]}}},
                     "R5": {"rti": {"sites": 18}}}}


def test_the_reliability_figure_draws_every_start_plant_and_burst():
    from mpfc.stress.figure import plot_reliability

    fig = plot_reliability(_report())
    axes = {ax.get_label(): ax for ax in fig.axes}
    assert set(axes) == {"R2:rti", "R2:ipopt", "R3", "R4"}
    drawn = {}
    for c in axes["R2:rti"].collections:
        drawn[c.get_gid()] = drawn.get(c.get_gid(), 0) + len(c.get_offsets())
    assert drawn == {"reached": 7, "silent": 1, "classified": 1}
    assert "7/8 feasible starts" in axes["R2:rti"].get_title()
    assert [line.get_gid() for line in axes["R2:rti"].get_lines()] == ["path"]
    r3 = {line.get_gid(): line for line in axes["R3"].get_lines()}
    assert set(r3) == {"rti:0", "rti:1"} and list(r3["rti:1"].get_xdata()) == [0.03]  # the NaN plant left out
    heights = [[p.get_height() for p in bars] for bars in axes["R4"].containers]
    assert heights == [[1.0, 0.75], [0.5, 1.0]]


def test_the_reliability_figure_refuses_a_report_without_per_run_data():
    from mpfc.errors import ConfigurationError
    from mpfc.stress.figure import plot_reliability

    with pytest.raises(ConfigurationError, match=r"report: expected an R2, R3 or R4 row .* got rows \['R5'\]"):
        plot_reliability({"rows": {"R5": {"rti": {"sites": 18}}}})


def test_a_row_whose_loops_all_crashed_is_written_without_a_figure(tmp_path):
    # an R3 row with no finished plant has no per-run data to draw: the report and the text are
    # written, the figure is left out (it used to raise after the report was written)
    report = {"problem": "robot", "tier": "full", "runs_per_backend": 2,
              "rows": {"R3": {"rti": {"runs": 2, "crashes": 2, "silent_violations": 0, "path_errors": []}}}}
    runner._write(report, tmp_path)
    assert (tmp_path / "reliability.json").exists() and (tmp_path / "reliability.txt").exists()
    assert not (tmp_path / "reliability.png").exists()


def test_the_plane_has_two_distinct_components_where_the_path_has_them(monkeypatch):
    # a projection onto one component of a 2-D path: the plane adds the other (not the same one
    # twice); a 1-D path has only its own component, plotted against itself
    from types import SimpleNamespace

    import casadi as ca

    x = ca.SX.sym("x", 2)
    for key, dim, h, plane_idx, point in (("plane", 2, x, (0, 1), [3.0, 0.25]),
                                          ("line", 1, x[1], (0, 0), [0.25, 0.25])):
        problem = SimpleNamespace(projection_indices=(0,), path=SimpleNamespace(dim=dim),
                                  model=SimpleNamespace(h=ca.Function("h", [x], [h])))
        monkeypatch.setitem(loops._CACHE, ("file", key), SimpleNamespace(path_following=problem))
        plane = r2_starts._plane(key)
        assert plane.indices == plane_idx
        assert plane.point([3.0, 0.25]) == point


def test_r3_runs_the_same_plants_with_and_without_estimation():
    calls = []

    def pool(fn, jobs):
        calls.extend(jobs)
        return [{"crash": None, "reached": True, "path_error_max": 0.01 if len(j) > 4 else 0.1, "silent": 0,
                 "violations": 0, "delay": j[2] % 2} for j in jobs]

    cfg = StressConfig(problem="robot", backends=("rti",), runs=4, rows=("R3",))
    row = r3_plants._row_r3(cfg, pool)
    assert set(row) == {"rti", "rti+estimation"}
    plain = [j for j in calls if len(j) == 4]
    estimated = [j for j in calls if len(j) == 6]
    assert [j[2] for j in plain] == [j[2] for j in estimated]  # the same seeds: the same plants
    assert all(j[4:] == (True, True) for j in estimated)  # told the delay, estimated
    assert row["rti"]["path_error_p50"] == pytest.approx(0.1) and row["rti+estimation"]["path_error_p50"] == pytest.approx(0.01)

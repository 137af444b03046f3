"""Racing: the lateral-acceleration limit from the car's own motion, problem-file overrides that
remove a key, and the LMS race-car example (its lap time and corridor)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import mpfc
from mpfc.files import problem_file

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
LAP_S = 4.976  # s: the example's flying lap (v_ref 3.0, N = 50), benchmarks/results/racing.json


def _car_lateral_acceleration(r: mpfc.SimulationResult, wheelbase: float = 1.0) -> np.ndarray:
    """The kinematic bicycle's own lateral acceleration speed^2 tan(delta) / wheelbase, per step."""
    return r.u[:, 0] ** 2 * np.tan(r.x[:, 3]) / wheelbase


@pytest.mark.slow
def test_the_lateral_acceleration_limit_from_the_cars_own_motion_holds_on_the_car():
    pf = problem_file.load(EXAMPLES / "race_track.toml")
    out = {}
    for whose in ("path", "motion"):
        p = dataclasses.replace(pf.path_following, speed_limit=mpfc.SpeedLimit(lateral_acceleration=4.0, curvature_of=whose))
        r = mpfc.simulate(mpfc.Controller(p, options=mpfc.SolverOptions(backend="ipopt")), pf.x0, duration=7.0, stop_at_end=False)
        assert set(r.status) == {"success"}
        out[whose] = float(np.abs(_car_lateral_acceleration(r)).max())
    # the car's own: 4.0000003 m/s^2 (measured); the centre line's kappa lets the car reach 4.81
    assert out["motion"] <= 4.0 + 1e-3
    assert out["path"] > 4.4


def test_the_motion_limit_is_checked_and_read_from_files():
    with pytest.raises(mpfc.ConfigurationError, match=r"^speed_limit.curvature_of: expected one of \['path', 'motion'\], got 'car'"):
        mpfc.SpeedLimit(lateral_acceleration=4.0, curvature_of="car")
    with pytest.raises(mpfc.ConfigurationError, match=r"^speed_limit.curvature_of: 'motion' limits the lateral acceleration"):
        mpfc.SpeedLimit(maximum=2.0, curvature_of="motion")
    data = problem_file.read(EXAMPLES / "race_track.toml")
    pf = problem_file.from_dict(problem_file.with_overrides(data, {"speed_limit.curvature_of": "motion"}),
                                base_dir=EXAMPLES)
    assert pf.path_following.speed_limit.curvature_of == "motion"
    with pytest.raises(mpfc.ConfigurationError, match=r"speed_limit.curvature_of: expected one of 'path', 'motion'"):
        problem_file.from_dict(problem_file.with_overrides(data, {"speed_limit.curvature_of": "car"}), base_dir=EXAMPLES)


def test_an_override_removes_a_key_or_a_table():
    data = problem_file.read(EXAMPLES / "race_track.toml")
    out = problem_file.with_overrides(data, {"speed_limit": problem_file.REMOVE,
                                             "path_following.progress_weight": problem_file.REMOVE})
    assert "speed_limit" not in out and "progress_weight" not in out["path_following"]
    assert "speed_limit" in data  # the input is not changed
    pf = problem_file.from_dict(out, base_dir=EXAMPLES)
    assert pf.path_following.speed_limit is None and pf.path_following.progress_weight == 0.0
    with pytest.raises(mpfc.ConfigurationError, match=r"^corridor.soft: not in the problem file, so there is nothing to remove"):
        problem_file.with_overrides(data, {"corridor.soft": problem_file.REMOVE})
    assert problem_file.REMOVE == "(remove)"  # a string: a study file's TOML overrides can write it


def test_speed_weight_zero_beside_a_speed_reference_turns_it_off():
    data = problem_file.read(EXAMPLES / "race_track.toml")
    on = problem_file.with_overrides(data, {"path_following.speed_reference": 3.0, "path_following.speed_weight": 5.0})
    assert problem_file.from_dict(on, base_dir=EXAMPLES).path_following.speed_reference == 3.0
    off = problem_file.with_overrides(on, {"path_following.speed_weight": 0.0})
    p = problem_file.from_dict(off, base_dir=EXAMPLES).path_following
    assert p.speed_reference is None and p.speed_weight == 0.0
    # without speed_weight a speed reference is still an error that names it
    alone = problem_file.with_overrides(on, {"path_following.speed_weight": problem_file.REMOVE})
    with pytest.raises(mpfc.ConfigurationError, match=r"speed_weight: expected a positive weight with speed_reference"):
        problem_file.from_dict(alone, base_dir=EXAMPLES)


def test_soft_constraints_and_constraint_limits_are_read_from_files():
    """``[soft]`` gives the problem its SoftConstraints, ``constraint_limits`` the controller's limits
    c(x, u) <= l; the simulation's own check stays at 0 (the model's c)."""
    data = problem_file.read(EXAMPLES / "race_cars.toml")
    p = problem_file.from_dict(data, base_dir=EXAMPLES).path_following
    assert p.soft == mpfc.SoftConstraints(constraints=10.0) and p.corridor.soft == 1000.0
    np.testing.assert_array_equal(p.constraint_limits, [-1e-3] * 4)
    both = problem_file.with_overrides(data, {"soft.state_bounds": 5.0})
    assert problem_file.from_dict(both, base_dir=EXAMPLES).path_following.soft == mpfc.SoftConstraints(5.0, 10.0)
    hard = problem_file.with_overrides(data, {"soft": problem_file.REMOVE})
    assert problem_file.from_dict(hard, base_dir=EXAMPLES).path_following.soft is None
    with pytest.raises(mpfc.ConfigurationError, match=r"^soft.constraints: expected a positive finite number, got -1.0"):
        problem_file.from_dict(problem_file.with_overrides(data, {"soft.constraints": -1.0}), base_dir=EXAMPLES)
    with pytest.raises(mpfc.ConfigurationError, match=r"^soft.slacks: unknown key"):
        problem_file.from_dict(problem_file.with_overrides(data, {"soft.slacks": 1.0}), base_dir=EXAMPLES)
    with pytest.raises(mpfc.ConfigurationError, match=r"^path_following.constraint_limits: expected 4 entries, got 1"):
        problem_file.from_dict(problem_file.with_overrides(data, {"path_following.constraint_limits": [0.0]}),
                               base_dir=EXAMPLES)


# -- the LMS race car (examples/race_cars.toml) -----------------------------------------------------------
@pytest.mark.slow
def test_the_race_car_laps_the_lms_track_in_its_corridor():
    """The example's flying lap within 5 % of its measured time, the 0.12 m corridor held on the
    plant (the logged positions against a dense centre line), no failed step, no violation of
    |a_long|, |a_lat| <= 4 m/s^2 on the plant, and its goal met (what `mpfc run` exits 0 by)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("racing", Path(__file__).resolve().parent.parent / "benchmarks" / "racing.py")
    racing = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(racing)
    r = racing.run(3.0, 50)
    assert r["finished"]
    assert r["lap_s"] == pytest.approx(LAP_S, rel=0.05)
    assert r["max_deviation_m"] <= 0.12  # measured 0.1184 m from the logged positions (a 0.118 m soft corridor)
    assert r["failures_after_launch"] == 0 and r["failures_launch"] == 0  # measured 0 and 0
    # the controller's limit 4 - 1e-3 m/s^2 keeps the plant inside 4 m/s^2 (measured: no violation;
    # without the margin, 1.1e-5 m/s^2 over in the launch, one real-time iteration a step)
    assert r["violations"] == 0 and r["constraint_violation_max"] == 0.0
    assert r["passed"], r["verdict"]


def test_a_state_only_model_constraint_holds_after_the_measured_state(line_path):
    """A row of c(x, u) of the state alone holds at t_1..t_N (the interval ends), not at the measured
    state: a start a little past it is solved, and the plan comes back inside."""
    import casadi as ca

    model = mpfc.Model(dynamics=lambda x, u: ca.vertcat(u[0] * ca.cos(x[2]), u[0] * ca.sin(x[2]), u[1]),
                       states=("px", "py", "psi"), inputs=("speed", "yaw_rate"), input_bounds=((0.0, -1.0), (1.0, 1.0)),
                       constraints=lambda x, u: ca.vertcat(x[1] - 0.1, u[1] - 0.8))  # py <= 0.1; yaw_rate <= 0.8
    prob = mpfc.PathFollowingProblem(model=model, path=line_path, timing=mpfc.FirstOrderTiming(lam=0.01, c=0.55, v_max=0.5),
                                     Q=[10, 10, 1, 1], R=[0.1, 0.1, 1], horizon=8, dt=0.1)
    step = mpfc.Controller(prob, options=mpfc.SolverOptions(backend="ipopt")).step([0.0, 0.12, -0.5])  # py = 0.12: past the state-only limit, heading back
    assert step.success
    ends = step.x_pred[-prob.horizon:]  # the predicted states at t_1..t_N
    assert np.all(ends[:, 1] <= 0.1 + 1e-6)

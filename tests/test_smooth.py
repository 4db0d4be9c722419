"""The torque-rate / jerk limited planner (method "smooth"), its [timing] keys and the export."""

from pathlib import Path

import numpy as np
import pytest

from shoulder_ctrl import timing
from shoulder_ctrl.errors import InfeasibleError, ProblemFileError
from shoulder_ctrl.problem import load_problem

REF = Path(__file__).resolve().parents[1] / "problems" / "zhang2015_shoulder.toml"
GRID = 400
RATE, HEADROOM = 15.0, 0.8


@pytest.fixture(scope="module")
def ref():
    return load_problem(REF)


@pytest.fixture(scope="module")
def torque_only(ref):
    return timing.plan(ref, "topp", grid_points=GRID)


@pytest.fixture(scope="module")
def smooth(ref):
    return timing.plan(ref, "smooth", grid_points=GRID, torque_headroom=HEADROOM, max_torque_rate=RATE,
                       zero_end_acceleration=True)


def _resample(ref, res, rate=20000.0):
    return res.trajectory.evaluate(timing.model_for(ref), rate=rate)


def test_smooth_is_feasible_and_slower_than_torque_only(smooth, torque_only):
    assert smooth.success, smooth.message
    assert smooth.method == "smooth"
    assert smooth.duration_s >= torque_only.duration_s
    assert smooth.details["torque_only_duration_s"] >= torque_only.duration_s - 1e-9


def test_torque_is_continuous_and_rate_bounded_on_a_fine_resample(ref, smooth):
    smp = _resample(ref, smooth)
    rate = np.abs(np.diff(smp.tau_ff, axis=0) / np.diff(smp.t)[:, None])
    assert rate.max() <= RATE * (1 + 2e-3)
    # continuity: no step bigger than the rate bound allows over one 50 us sample
    assert np.abs(np.diff(smp.tau_ff, axis=0)).max() <= RATE * 5e-5 * 1.01
    assert np.abs(smp.tau_ff).max() <= HEADROOM * 0.3 * (1 + 1e-3)


def test_zero_end_acceleration(ref, smooth):
    s, sd, sdd = smooth.trajectory.path_state(np.array([0.0, smooth.duration_s]))
    assert np.allclose(sd, 0.0, atol=1e-9) and np.allclose(sdd, 0.0, atol=1e-9)
    smp = smooth.trajectory.evaluate(timing.model_for(ref), np.array([0.0, smooth.duration_s]))
    assert np.abs(smp.ddtheta).max() < 1e-6


def test_jerk_bound(ref):
    res = timing.plan(ref, "smooth", grid_points=GRID, max_jerk=3000.0, torque_headroom=1.0, max_torque_rate=None,
                      zero_end_acceleration=False)     # the jerk limit alone, not the shipped [timing]
    assert res.success, res.message
    smp = _resample(ref, res)
    jerk = np.abs(np.diff(smp.ddtheta, axis=0) / np.diff(smp.t)[:, None])
    assert jerk.max() <= 3000.0 * (1 + 2e-3)


def test_huge_limits_give_the_torque_only_duration(ref, torque_only):
    res = timing.plan(ref, "smooth", grid_points=GRID, max_torque_rate=1e6, torque_headroom=1.0,
                      zero_end_acceleration=False)     # not the shipped [timing]
    assert res.success, res.message
    assert torque_only.duration_s <= res.duration_s <= 1.01 * torque_only.duration_s


def test_infeasible_headroom_is_named(ref):
    with pytest.raises(InfeasibleError) as exc:
        timing.plan(ref, "smooth", grid_points=GRID, torque_headroom=0.02)
    assert exc.value.joint in (1, 2, 3)
    assert "torque_headroom" in str(exc.value)


def test_timing_keys_are_validated_and_select_smooth(tmp_path):
    f = tmp_path / "t.toml"
    for bad in ("torque_headroom = 1.5", "torque_headroom = 0", "max_torque_rate = -1",
                "max_torque_rate = [1.0, 2.0]", "max_jerk = 0", "zero_end_acceleration = 1"):
        f.write_text(REF.read_text().split("\n[timing]")[0] + f"\n[timing]\n{bad}\n")
        with pytest.raises(ProblemFileError):
            timing.timing_options(load_problem(f))
    f.write_text(REF.read_text().split("\n[timing]")[0] + "\n[timing]\ntorque_headroom = 0.8\nmax_torque_rate = [15.0, 15.0, 20.0]\n"
                 "rest_to_rest_acceleration = true\n")
    opts = timing.timing_options(load_problem(f))
    assert opts == {"torque_headroom": 0.8, "max_torque_rate": [15.0, 15.0, 20.0], "zero_end_acceleration": True}


def test_export_files_load_back(ref, smooth, tmp_path):
    import json

    from shoulder_ctrl.report.timing import write_export
    files = write_export(smooth.trajectory, timing.model_for(ref), tmp_path, rate=500.0)
    assert [f.name for f in files] == ["trajectory.csv", "trajectory_joint_trajectory.json"]
    smp = smooth.trajectory.evaluate(timing.model_for(ref), rate=500.0)
    header = files[0].read_text().splitlines()[0].split(",")
    assert header[:4] == ["t (s)", "theta1 (rad)", "theta2 (rad)", "theta3 (rad)"]
    data = np.loadtxt(files[0], delimiter=",", skiprows=1)
    assert np.array_equal(data[:, 0], smp.t)                       # printed with %.17g: the same doubles
    for i, name in enumerate(("theta", "dtheta", "ddtheta", "tau_ff")):
        assert np.array_equal(data[:, 1 + 3 * i:4 + 3 * i], getattr(smp, name)), name
    jt = json.loads(files[1].read_text())
    assert jt["joint_names"] == ["joint1", "joint2", "joint3"] and len(jt["points"]) == len(smp.t)
    t = np.array([p["time_from_start"]["sec"] + 1e-9 * p["time_from_start"]["nanosec"] for p in jt["points"]])
    np.testing.assert_allclose(t, smp.t, atol=1e-9)
    for key, name in (("positions", "theta"), ("velocities", "dtheta"), ("accelerations", "ddtheta"),
                      ("effort", "tau_ff")):
        assert np.array_equal(np.array([p[key] for p in jt["points"]]), getattr(smp, name)), key


def test_plan_defaults_to_smooth_when_a_drive_limit_is_set(ref):
    import dataclasses
    raw = dict(ref.raw, timing={"max_torque_rate": 30.0, "torque_headroom": 0.9})
    res = timing.plan(dataclasses.replace(ref, raw=raw))
    assert res.method == "smooth" and res.success, res.message
    assert res.details["peak_torque_rate"].max() <= 30.0 * (1 + 1e-3)


def test_linear_effort_keeps_the_drive_limits_and_the_quintic_is_reported(ref, smooth, tmp_path):
    # the supported interpolation (linear effort at the check rate) within the re-check's tolerance;
    # the quintic's torque-rate excess (the path jerk jumps at knots) measured and named in the section
    lin, quin = smooth.interpolation["linear_effort"], smooth.interpolation["quintic"]
    assert max(lin["torque"]) <= 1 + 1e-3 and max(lin["torque_rate"]) <= 1 + 1e-3
    assert max(quin["torque_rate"]) > 1.1            # measured 1.32 at 1 kHz (docs/export.md)
    from shoulder_ctrl.report.timing import plan_report
    assert "(over max_torque_rate: interpolate the effort linearly)" in plan_report(
        smooth, timing.model_for(ref), tmp_path).markdown


def test_plan_report_shows_before_and_after(ref, smooth, tmp_path):
    from shoulder_ctrl.report.timing import plan_report
    rep = plan_report(smooth, timing.model_for(ref), tmp_path)
    assert rep.success and "Drive limits: before and after" in rep.markdown
    assert f"{smooth.details['torque_only_duration_s']:.4f} s" in rep.markdown


def test_shipped_limits_with_a_jerk_limit(ref):
    # the shipped [timing] (80 % headroom, 15 N*m/s, zero end acceleration) and 3000 rad/s^3 together
    res = timing.plan(ref, "smooth", grid_points=GRID, max_jerk=3000.0)
    assert res.success, res.message
    smp = _resample(ref, res)
    dt = np.diff(smp.t)[:, None]
    assert (np.abs(np.diff(smp.ddtheta, axis=0)) / dt).max() <= 3000.0 * (1 + 2e-3)
    assert (np.abs(np.diff(smp.tau_ff, axis=0)) / dt).max() <= RATE * (1 + 2e-3)


def test_speed_torque_envelope(ref):
    import dataclasses

    from shoulder_ctrl.timing.check import envelope_ratio
    act = dataclasses.replace(ref.actuators, no_load_speed=np.full(3, 8.0))
    env = dataclasses.replace(ref, mechanism=ref.mechanism.with_actuators(act))
    res = timing.plan(env, "smooth", grid_points=GRID)
    assert res.success, res.message
    smp = _resample(env, res)
    assert envelope_ratio(res.limits, smp.tau_ff, smp.dtheta).max() <= 1 + 2e-3
    assert (np.abs(np.diff(smp.tau_ff, axis=0)) / np.diff(smp.t)[:, None]).max() <= RATE * (1 + 2e-3)


# ----------------------------------------------------------------- ruckig beside TOPP (issue 12, item 6)
def _via_states(res):
    """psi, dpsi, ddpsi of the ruckig chain at its breakpoints nearest to each waypoint."""
    tr, pts = res.trajectory, res.details["waypoint_postures"]
    x = tr.ppoly.x
    psi = tr.sample(x)[0]
    t = x[[int(np.argmin(np.linalg.norm(psi - p, axis=1))) for p in pts]]
    return t, tr.sample(t)


def test_ruckig_via_velocities_are_the_time_optimal_profiles(ref, torque_only):
    res = timing.ruckig_plan(ref)
    assert res.success, res.message
    d = res.details
    assert d["via_speed"] == 1.0 and d["via_acceleration"] and d["segment_timing"] and d["waypoints"] == 7
    # the TOPP profile's velocity at the waypoints (time-scaled by min(scale, 1)), not half of it
    topp = timing.plan(ref, "topp")
    path = timing.problem_path(ref)
    s_k = np.linspace(0.0, 1.0, d["waypoints"])
    t_k = np.interp(s_k, topp.trajectory.s, topp.trajectory.t_knots)
    expected = topp.trajectory.sample(t_k)[1] * min(d["scale"], 1.0)
    np.testing.assert_allclose(d["via_velocities"], expected, rtol=1e-9, atol=1e-12)
    t, (psi, dpsi, _) = _via_states(res)
    np.testing.assert_allclose(psi, path.evaluate(s_k)[0], atol=1e-9)
    np.testing.assert_allclose(dpsi, expected, atol=1e-7 * max(1.0, np.abs(expected).max()))   # ruckig's tolerance
    # its duration beside TOPP's for the same path and limits
    assert d["topp_duration_s"] == pytest.approx(torque_only.duration_s, rel=1e-3)
    assert f"TOPP along the same path and limits: {d['topp_duration_s']:.4f} s" in res.message
    assert f"{res.duration_s:.4f} s" in res.message


def test_ruckig_via_accelerations_and_segment_times(ref):
    res = timing.ruckig_plan(ref, via_acceleration=True, segment_timing=True, waypoints=7)
    assert res.success, res.message
    d = res.details
    assert np.abs(d["via_accelerations"][1:-1]).max() > 0
    _, (_, dpsi, ddpsi) = _via_states(res)
    np.testing.assert_allclose(dpsi, d["via_velocities"], atol=1e-7 * max(1.0, np.abs(dpsi).max()))
    np.testing.assert_allclose(ddpsi, d["via_accelerations"], atol=1e-6 * max(1.0, np.abs(ddpsi).max()))
    assert res.max_limit_violation <= 1e-3


def test_ruckig_options_through_plan_and_the_timing_table(ref, tmp_path):
    # the velocities alone on 9 waypoints (exact via states cost time: slower than with the profile's
    # accelerations and segment times, the default)
    vel_only = timing.plan(ref, "ruckig", waypoints=9, via_acceleration=False, segment_timing=False)
    default = timing.plan(ref, "ruckig")
    assert vel_only.success and default.success
    assert vel_only.details["waypoints"] == 9 and not vel_only.details["via_acceleration"]
    assert default.duration_s < vel_only.duration_s
    from shoulder_ctrl.errors import ProblemFileError
    from shoulder_ctrl.problem import load_problem
    text = Path(ref.path).read_text().replace("[timing]", "[timing]\nvia_speed = 2.0", 1)
    (tmp_path / "p.toml").write_text(text)
    with pytest.raises(ProblemFileError, match=r"timing\.via_speed = 2: must be <= 1"):
        load_problem(tmp_path / "p.toml")


def test_ruckig_bad_options_are_named(ref):
    from shoulder_ctrl.errors import InputError
    with pytest.raises(InputError, match="via_speed"):
        timing.ruckig_plan(ref, via_speed=-1.0)
    with pytest.raises(InputError, match=r"via_speed = 2\.0: must be in \[0, 1\]"):
        timing.ruckig_plan(ref, via_speed=2.0)
    with pytest.raises(InputError, match="waypoints"):
        timing.ruckig_plan(ref, waypoints=1)


def test_plan_report_shows_ruckig_beside_topp(ref, tmp_path):
    from shoulder_ctrl.report.timing import plan_report
    res = timing.ruckig_plan(ref)
    rep = plan_report(res, timing.model_for(ref), tmp_path)
    assert f"TOPP along the same path and limits: {res.details['topp_duration_s']:.4f} s" in rep.markdown
    assert rep.summary["details"]["topp_duration_s"] == res.details["topp_duration_s"]


def _geared(ref):
    from shoulder_ctrl.drives import drive_from_catalog
    from shoulder_ctrl.motors.catalog import load_catalog
    from shoulder_ctrl.selection_loop import problem_with_drives
    d = drive_from_catalog(load_catalog(), "faulhaber-3564K012B", "robotis-DYD-11-033")
    return problem_with_drives(ref, (d,) * 3)


def _plan_with(monkeypatch, problem, above, after=None):
    """The smooth plan of ``problem`` with SPEED_ROWS_ABOVE = ``above``, from an empty memory (or the one
    the smooth plan of ``after`` leaves); also whether each IPOPT solve had the speed rows."""
    from shoulder_ctrl.timing import smooth as sm
    sm._MEMORY.clear()
    if after is not None:
        timing.plan(after, "smooth")
    monkeypatch.setattr(sm, "SPEED_ROWS_ABOVE", above)
    used = []
    real = sm._Transcription.solve

    def spy(self, *a, **k):
        used.append(self.speed_rows)
        return real(self, *a, **k)

    monkeypatch.setattr(sm._Transcription, "solve", spy)
    res = timing.plan(problem, "smooth")
    monkeypatch.undo()
    return res, used


def test_speed_rows_are_dropped_only_where_the_speed_cannot_bind(ref, monkeypatch):
    """The selection loop's case: a geared drive planned after the direct drive on the paper's path. The
    start (the direct drive's timing, stretched) uses ~30 % of the geared joint speed limit, so the smooth
    NLP has no speed rows and gives the plan the full NLP gives from the same start (the same optimum: 1e-6
    of the duration, IPOPT's tol 1e-7 and the re-expansion's 1e-3 in s leave less), within the speed
    limit on the fine re-check. The direct drive itself (its 6 rad/s binds) keeps them; so does a first
    plan whose torque-only optimum comes near the limit (the geared drive's TOPP reaches > 90 % of it)."""
    q = _geared(ref)
    fast, used = _plan_with(monkeypatch, q, 0.9, after=ref)
    assert fast.success and used and not any(used)
    full, used_full = _plan_with(monkeypatch, q, 0.0, after=ref)
    assert full.success and all(used_full)
    assert fast.duration_s == pytest.approx(full.duration_s, rel=1e-6)
    assert np.all(fast.max_abs_joint_rate < 0.9 * q.actuators.max_speed)
    direct, used = _plan_with(monkeypatch, ref, 0.9)
    assert direct.success and all(used)
    assert np.max(direct.max_abs_joint_rate / ref.actuators.max_speed) > 0.9
    first, used = _plan_with(monkeypatch, q, 0.9)
    assert first.success and all(used) and first.duration_s == pytest.approx(full.duration_s, rel=1e-6)


def test_a_speed_violation_without_the_rows_puts_them_back(ref, monkeypatch):
    """Rows dropped where the speed does bind (the threshold forced above any use): the fine re-check finds
    the speed exceeded, the full NLP is solved from there, and the plan is the normal one."""
    forced, used = _plan_with(monkeypatch, ref, 1e9)
    assert used[0] is False and used[-1] is True
    normal, _ = _plan_with(monkeypatch, ref, 0.9)
    assert forced.success and forced.duration_s == pytest.approx(normal.duration_s, rel=1e-6)
    assert forced.max_limit_violation <= 1e-3

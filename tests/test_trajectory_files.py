"""Trajectory files a drive can use as they are: times exactly k / rate, exact nanoseconds, full
double precision in CSV and JSON, units in the header; and the check of the trajectory as a drive
interpolates the exported samples (linear effort, quintic positions), against independent
computations (scipy's BPoly, the model's own FK and inverse dynamics, finite differences)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from scipy.interpolate import BPoly, PPoly

from shoulder_ctrl.problem import load_problem
from shoulder_ctrl.report.timing import time_from_start, write_export, write_trajectory_csv
from shoulder_ctrl.timing import check, model_for
from shoulder_ctrl.timing.limits import Limits
from shoulder_ctrl.trajectory import PolyTrajectory, grid_times

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def model():
    return model_for(load_problem(ROOT / "problems" / "zhang2015_shoulder.toml"))


def _move(duration=0.6094, amplitude=(0.3, -0.2, 0.25)):
    """A rest-to-rest minimum-jerk move psi(t) as a PolyTrajectory (one quintic segment)."""
    T, d = duration, np.asarray(amplitude, float)
    # psi = d (10 x^3 - 15 x^4 + 6 x^5), x = t / T: coefficients highest degree first
    c = np.array([6 / T**5, -15 / T**4, 10 / T**3, 0.0, 0.0, 0.0])[:, None, None] * d[None, None, :]
    return PolyTrajectory(PPoly(c, np.array([0.0, T])), "test")


@pytest.mark.parametrize("duration, rate", [(0.6094, 1000.0), (0.61, 1000.0), (1.23456789, 10000.0),
                                            (0.5, 3000.0), (2.0, 1000.0), (0.0104, 333.3)])
def test_times_are_exactly_k_over_rate_and_end_at_the_duration(duration, rate):
    t = grid_times(duration, rate)
    k = np.arange(len(t))
    on_grid = abs(duration * rate - round(duration * rate)) <= 1e-6
    n_grid = len(t) if on_grid else len(t) - 1
    assert np.array_equal(t[:n_grid], k[:n_grid] / rate)          # bit for bit, not linspace
    assert np.all(np.diff(t) > 0) and t[-1] == (round(duration * rate) / rate if on_grid else duration)
    assert np.all(t[:-1] < duration)
    if not on_grid:
        assert t[-1] - t[-2] < 1 / rate                             # the one sample off the grid
    assert len(t) == int(np.ceil(duration * rate - 1e-6)) + 1


def test_time_from_start_is_exact_integer_nanoseconds():
    for k in (0, 1, 609, 123456789):
        d, exact = time_from_start(k, k / 1000.0, 1000.0)
        assert exact and d == {"sec": k // 1000, "nanosec": (k % 1000) * 1_000_000}
        d, exact = time_from_start(k, k / 10000.0, 10000.0)
        assert exact and d["sec"] * 10**9 + d["nanosec"] == k * 100_000
    d, exact = time_from_start(1, 1 / 3000.0, 3000.0)                # 333333.33 ns: rounded, said so
    assert not exact and d == {"sec": 0, "nanosec": 333333}
    d, exact = time_from_start(3, 3 / 3000.0, 3000.0)
    assert exact and d == {"sec": 0, "nanosec": 1_000_000}
    d, exact = time_from_start(610, 0.6094, 1000.0)                   # the end, off the grid
    assert d == {"sec": 0, "nanosec": 609400000}


def test_csv_and_json_load_back_to_full_precision(model, tmp_path):
    traj = _move()
    files = write_export(traj, model, tmp_path, rate=1000.0)
    smp = traj.evaluate(model, rate=1000.0)
    with open(files[0], newline="") as fh:
        rows = list(csv.reader(fh))
    header = rows[0]
    assert header == ["t (s)"] + [f"{q}{j} ({u})" for q, u in (("theta", "rad"), ("dtheta", "rad/s"),
                                                             ("ddtheta", "rad/s^2"), ("tau_ff", "N*m"))
                                 for j in (1, 2, 3)]
    data = np.array([[float(x) for x in r] for r in rows[1:]])
    assert np.array_equal(data[:, 0], smp.t)                           # float equality
    for i, name in enumerate(("theta", "dtheta", "ddtheta", "tau_ff")):
        assert np.array_equal(data[:, 1 + 3 * i:4 + 3 * i], getattr(smp, name)), name
    jt = json.loads(files[1].read_text())
    assert len(jt["points"]) == len(smp.t) == 611
    for key, name in (("positions", "theta"), ("velocities", "dtheta"), ("accelerations", "ddtheta"),
                      ("effort", "tau_ff")):
        assert np.array_equal(np.array([p[key] for p in jt["points"]]), getattr(smp, name)), key
    ns = [p["time_from_start"]["sec"] * 10**9 + p["time_from_start"]["nanosec"] for p in jt["points"]]
    assert ns[:-1] == [k * 1_000_000 for k in range(610)] and ns[-1] == 609_400_000
    # the plan-stage CSV: every column with its unit, the same full precision
    f = write_trajectory_csv(traj, tmp_path / "plan.csv", model, rate=500.0)
    with open(f, newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0][:4] == ["t (s)", "psi_alpha (rad)", "psi_beta (rad)", "psi_gamma (rad)"]
    assert rows[0][-1] == "tau_ff3 (N*m)" and "ddpsi_gamma (rad/s^2)" in rows[0]
    smp = traj.evaluate(model, rate=500.0)
    got = np.array([[float(x) for x in r] for r in rows[1:]])
    assert np.array_equal(got[:, 0], smp.t) and np.array_equal(got[:, -3:], smp.tau_ff)


def test_quintic_segments_match_scipy_bpoly():
    rng = np.random.default_rng(21)
    t = np.cumsum(np.r_[0.0, rng.uniform(0.5e-3, 1.5e-3, 12)])
    p, v, a = (rng.normal(size=(13, 3)) * s for s in (1.0, 10.0, 100.0))
    c = check.quintic_segments(np.diff(t), p, v, a)
    # the segment's start and interior (at its end scipy evaluates the next segment: the jerk jumps there)
    u = np.diff(t)[:, None] * np.linspace(0, 1, 7)[None, :-1]
    mine = check._poly_derivatives(c, u)
    for j in range(3):
        ref = BPoly.from_derivatives(t, np.stack([p[:, j], v[:, j], a[:, j]], axis=1))
        x = (t[:-1, None] + u)
        for d in range(4):
            exp = ref.derivative(d)(x) if d else ref(x)
            np.testing.assert_allclose(mine[d][:, :, j], exp, rtol=1e-9, atol=1e-9 * np.abs(exp).max())
    # a quintic is its own quintic interpolant: the interpolation reproduces it exactly
    poly = np.polynomial.Polynomial(rng.normal(size=6))
    x = np.linspace(0.0, 1.0, 5)
    c = check.quintic_segments(np.diff(x), *(poly.deriv(d)(x)[:, None] for d in range(3)))
    u = np.diff(x)[:, None] * np.linspace(0, 1, 9)[None, :]
    for d, got in enumerate(check._poly_derivatives(c, u)):
        np.testing.assert_allclose(got[:, :, 0], poly.deriv(d)(x[:-1, None] + u), rtol=1e-10, atol=1e-9)


def test_interpolation_check_against_an_independent_computation(model):
    traj = _move(0.3)
    lim = Limits(np.full(3, 0.5), np.full(3, 6.0), np.full(3, 200.0), max_torque_rate=np.full(3, 15.0),
                 max_jerk=np.full(3, 5000.0))
    rate, m = 1000.0, 8
    out = check.interpolation_check(model, traj, lim, rate=rate, per_segment=m)
    smp = traj.evaluate(model, rate=rate)
    h = np.diff(smp.t)
    # linear effort: extremes at the samples, slope on each segment
    np.testing.assert_allclose(out["linear_effort"]["torque"], np.abs(smp.tau_ff).max(axis=0) / 0.5, rtol=1e-15)
    np.testing.assert_allclose(out["linear_effort"]["torque_rate"],
                               (np.abs(np.diff(smp.tau_ff, axis=0)) / h[:, None]).max(axis=0) / 15.0, rtol=1e-15)
    # quintic: scipy's interpolant, the model's FK (Newton rootfinder) and inverse dynamics, and
    # the torque rate by central differences of that torque
    x = (smp.t[:-1, None] + h[:, None] * np.arange(m + 1)[None, :] / m).reshape(-1)
    polys = [BPoly.from_derivatives(smp.t, np.stack([smp.theta[:, j], smp.dtheta[:, j], smp.ddtheta[:, j]], 1))
             for j in range(3)]
    npm = model.np

    def torque(tt):
        th = np.column_stack([P(tt) for P in polys])
        dth = np.column_stack([P.derivative(1)(tt) for P in polys])
        ddth = np.column_stack([P.derivative(2)(tt) for P in polys])
        psi = npm.fk(th, traj.sample(tt)[0])
        K = npm.velocity_map(psi)
        dpsi = np.linalg.solve(K, dth[:, :, None])[:, :, 0]
        ddpsi = np.linalg.solve(K, (ddth - npm.joint_accelerations(psi, dpsi, 0 * dpsi))[:, :, None])[:, :, 0]
        return npm.inverse_dynamics(psi, dpsi, ddpsi), dth, ddth
    inner = x[(x > 1e-6) & (x < traj.duration - 1e-6)]
    tau, dth, ddth = torque(inner)
    e = 1e-7
    dtau = (torque(inner + e)[0] - torque(inner - e)[0]) / (2 * e)
    jerk = np.column_stack([P.derivative(3)(inner) for P in polys])
    q = out["quintic"]
    np.testing.assert_allclose(q["torque"], np.abs(tau).max(axis=0) / 0.5, rtol=1e-9)
    np.testing.assert_allclose(q["speed"], np.abs(dth).max(axis=0) / 6.0, rtol=1e-9)
    np.testing.assert_allclose(q["acceleration"], np.abs(ddth).max(axis=0) / 200.0, rtol=1e-9)
    # one-sided ends of each segment are in the check, not in the interior points here: at least as large
    assert np.all(np.array(q["torque_rate"]) >= np.abs(dtau).max(axis=0) / 15.0 * (1 - 1e-5))
    assert np.all(np.array(q["jerk"]) >= np.abs(jerk).max(axis=0) / 5000.0 * (1 - 1e-9))
    np.testing.assert_allclose(q["torque_rate"], np.abs(dtau).max(axis=0) / 15.0, rtol=2e-2)
    assert out["fk_residual_rad"] < 1e-12 and out["worst"]["quintic"]["kind"] in q


def test_plan_reports_the_interpolation(tmp_path):
    from shoulder_ctrl import timing
    from shoulder_ctrl.report.timing import plan_report
    prob = load_problem(ROOT / "problems" / "zhang2015_shoulder.toml")
    res = timing.plan(prob, "topp", grid_points=100)
    assert res.interpolation["rate_hz"] == 1000.0
    assert res.interpolation["n_samples"] == len(res.trajectory.time_grid(1000.0))
    assert set(res.interpolation["linear_effort"]) == {"torque"}          # topp: no torque-rate limit
    assert max(res.interpolation["linear_effort"]["torque"]) <= 1 + 1e-3   # the samples are the re-check's
    assert res.summary()["interpolation"] == res.interpolation
    rep = plan_report(res, model_for(prob), tmp_path)
    assert "Interpolated between the samples at 1000 Hz: linear effort (the supported interpolation) uses" in rep.markdown

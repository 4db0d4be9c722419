"""Timing: toppra TOPP against an independent CasADi transcription, the fine re-check,
infeasibility explained, the CLI and the main job's stage."""

import dataclasses
import glob
import json
from pathlib import Path

import numpy as np
import pytest

from shoulder_ctrl import timing
from shoulder_ctrl.errors import InfeasibleError, InputError, ProblemFileError
from shoulder_ctrl.paths import ExpressionPath, point_to_point
from shoulder_ctrl.pipeline import _plan as plan_stage
from shoulder_ctrl.problem import load_problem

ROOT = Path(__file__).resolve().parents[1]
REF = ROOT / "problems" / "zhang2015_shoulder.toml"
PATH_PROBLEMS = sorted(f for f in glob.glob(str(ROOT / "problems" / "*.toml")) if "[path]" in Path(f).read_text())


@pytest.fixture(scope="module")
def ref():
    return load_problem(REF)


@pytest.fixture(scope="module")
def ref_plan(ref):
    return timing.plan(ref, "topp")


def with_limits(problem, **kw):
    act = dataclasses.replace(problem.actuators, **{k: np.asarray(v, float) for k, v in kw.items()})
    return dataclasses.replace(problem, mechanism=problem.mechanism.with_actuators(act))


def independent_violation(model, traj, limits, rate=1000.0, seed=0):
    """max |value|/limit - 1 at 1 kHz plus random times, through the model's own numpy adapters."""
    t = np.concatenate([traj.time_grid(rate), np.random.default_rng(seed).uniform(0, traj.duration, 3000)])
    psi, dpsi, ddpsi = traj.sample(t)
    tau = model.np.inverse_dynamics(psi, dpsi, ddpsi)
    dth = model.np.joint_rates(psi, dpsi)
    return max(np.max(np.abs(tau) / limits.max_torque), np.max(np.abs(dth) / limits.max_speed)) - 1


def assert_casadi_agrees(model, top, cas):
    """The CasADi transcription checks toppra: both succeed, their optima (before re-timing) agree to
    0.5 % (different grids and discretisations of one problem), and the CasADi trajectory it returns,
    re-timed where its optimum exceeds the limits between grid points, passes an independent check."""
    assert top.success and cas.details["ipopt_status"] == "Solve_Succeeded", (top.message, cas.message)
    assert cas.success, cas.message                               # feasible after its own fine re-check
    assert abs(cas.nominal_duration_s - top.nominal_duration_s) / cas.nominal_duration_s < 5e-3
    assert cas.nominal_duration_s <= cas.duration_s <= 1.01 * cas.nominal_duration_s   # re-timing only slows, a little
    assert independent_violation(model, cas.trajectory, cas.limits) <= 1e-3


# ----------------------------------------------------------------- the reference problem
def test_reference_cycle_toppra_and_casadi_agree(ref, ref_plan):
    cas = timing.plan(ref, "casadi")
    assert cas.success == (cas.max_limit_violation <= 1e-3)      # never feasible-marked unless checked
    assert_casadi_agrees(ref.model, ref_plan, cas)
    assert abs(ref_plan.duration_s - cas.nominal_duration_s) / cas.nominal_duration_s < 5e-3
    # both bind: the optimum touches the torque and the speed limits
    assert np.max(ref_plan.max_abs_torque) > 0.999 * 0.3
    assert np.max(ref_plan.max_abs_joint_rate) > 0.999 * 6.0
    # slower than the speed bound alone allows, but not absurdly
    assert 0.3 < ref_plan.duration_s < 2.0


def test_reference_plan_is_feasible_everywhere(ref, ref_plan):
    lim = timing.Limits.from_actuators(ref.actuators)
    assert ref_plan.max_limit_violation <= 1e-3
    assert independent_violation(ref.model, ref_plan.trajectory, lim) <= 1e-3
    s = ref_plan.summary()
    for key in ("method", "duration_s", "max_abs_torque", "max_abs_joint_rate", "max_limit_violation", "success"):
        assert key in s
    assert len(s["max_abs_torque"]) == 3 and len(s["max_abs_joint_rate"]) == 3
    json.dumps(s)


@pytest.mark.parametrize("problem_file", PATH_PROBLEMS, ids=lambda f: Path(f).stem)
def test_every_path_problem_toppra_and_casadi_agree(problem_file):
    prob = load_problem(problem_file)
    top = timing.plan(prob, "topp")
    cas = timing.plan(prob, "casadi")
    assert_casadi_agrees(prob.model, top, cas)
    assert abs(cas.nominal_duration_s - top.duration_s) / cas.nominal_duration_s < 5e-3
    assert independent_violation(prob.model, top.trajectory, top.limits) <= 1e-3


def test_trajectory_sampling_is_consistent(ref_plan):
    traj = ref_plan.trajectory
    t = np.linspace(0.01, traj.duration - 0.01, 400)
    h = 1e-7
    psi, dpsi, ddpsi = traj.sample(t)
    pp, dp, _ = traj.sample(t + h)
    pm, dm, _ = traj.sample(t - h)
    # away from the grid points (where sddot jumps) the central differences match
    knots = traj.t_knots
    away = np.min(np.abs(t[:, None] - knots[None, :]), axis=1) > 10 * h
    # central differences at h = 1e-7 s: truncation ~ h^2 |dddpsi|, rounding ~ eps |psi| / h ~ 1e-9 rad/s
    np.testing.assert_allclose(((pp - pm) / (2 * h))[away], dpsi[away], atol=1e-5 * max(1.0, np.abs(dpsi).max()))
    np.testing.assert_allclose(((dp - dm) / (2 * h))[away], ddpsi[away], atol=1e-3 * np.abs(ddpsi).max())
    start, _, _ = traj.sample(np.array([0.0, traj.duration]))
    np.testing.assert_allclose(start[0], [0, np.pi / 6, 0], atol=1e-12 * np.pi / 6)   # of the path's scale (rad)
    _, v, _ = traj.sample(np.array([0.0, traj.duration]))
    np.testing.assert_allclose(v, 0, atol=1e-12)                     # at rest at both ends
    smp = traj.evaluate(ref_plan_model(ref_plan), rate=1000.0)
    assert smp.tau_ff.shape == smp.theta.shape == (len(smp.t), 3)


def ref_plan_model(result):
    return timing.path_dynamics._MODELS[next(iter(timing.path_dynamics._MODELS))]


def test_with_viscous_and_coulomb_friction_agrees_with_casadi(ref):
    prob = with_limits(ref, viscous_friction=[0.004, 0.004, 0.004], coulomb_friction=[0.01, 0.01, 0.01])
    top = timing.plan(prob, "topp")
    cas = timing.plan(prob, "casadi")
    assert_casadi_agrees(prob.model, top, cas)
    assert top.duration_s > timing.plan(ref, "topp").duration_s               # friction costs time
    assert abs(cas.nominal_duration_s - top.duration_s) / cas.nominal_duration_s < 5e-3
    assert independent_violation(prob.model, top.trajectory, top.limits) <= 1e-3


def test_acceleration_limit_is_respected(ref, ref_plan):
    prob = with_limits(ref, max_acceleration=[150.0, 150.0, 150.0])
    top = timing.plan(prob, "topp")
    cas = timing.plan(prob, "casadi")
    assert top.success and top.duration_s > ref_plan.duration_s
    assert_casadi_agrees(prob.model, top, cas)
    assert abs(cas.nominal_duration_s - top.duration_s) / cas.nominal_duration_s < 5e-3
    smp = top.trajectory.evaluate(prob.model, rate=2000.0)
    assert np.max(np.abs(smp.ddtheta)) <= 150.0 * (1 + 1e-3)


# ----------------------------------------------------------------- the fine re-check
def test_fine_recheck_retimes_a_coarse_grid(ref, ref_plan):
    first = timing.plan(ref, "topp", grid_points=20, max_retime=0)
    assert not first.success and first.max_limit_violation > 1e-3     # toppra alone violates between grid points
    fixed = timing.plan(ref, "topp", grid_points=20)
    assert fixed.success and fixed.retime_iterations >= 1
    assert fixed.max_limit_violation <= 1e-3
    assert fixed.retime_cost_s > 0 and fixed.duration_s > fixed.nominal_duration_s
    assert "re-timed" in fixed.message
    assert independent_violation(ref.model, fixed.trajectory, fixed.limits) <= 1e-3
    assert fixed.duration_s >= ref_plan.duration_s * (1 - 1e-3)


def test_check_detects_a_too_fast_trajectory(ref, ref_plan):
    from shoulder_ctrl.trajectory import PathTrajectory
    tr = ref_plan.trajectory
    fast = PathTrajectory(tr.path, tr.s, tr.sdot * 1.1)                # 10 % faster everywhere
    chk = timing.check_trajectory(ref.model, fast, ref_plan.limits)
    assert chk.ratios["speed"].max() == pytest.approx(1.1 * ref_plan.max_abs_joint_rate.max() / 6.0, rel=2e-3)


def test_no_speed_limit_still_gives_a_trajectory(ref):
    prob = with_limits(ref, max_speed=[np.inf, np.inf, np.inf])
    res = timing.plan(prob, "topp")
    assert res.success
    assert res.duration_s < timing.plan(ref, "topp").duration_s
    cas = timing.plan(prob, "casadi")
    assert_casadi_agrees(prob.model, res, cas)
    assert abs(cas.nominal_duration_s - res.duration_s) / cas.nominal_duration_s < 5e-3


def test_modified_limits_share_the_model(ref, ref_plan):
    weak = with_limits(ref, max_torque=[0.25, 0.25, 0.25])
    res = timing.plan(weak, "topp")
    assert res.success and res.duration_s > ref_plan.duration_s
    assert len({id(m) for m in timing.path_dynamics._MODELS.values()}) == len(timing.path_dynamics._MODELS)
    assert timing.model_for(weak) is timing.model_for(ref)


# ----------------------------------------------------------------- infeasibility corpus
INFEASIBLE = [
    ("gravity", dict(max_torque=[0.3, 0.05, 0.3]), None, r"joint 2 needs .* N\*m to hold posture psi = .* at s = .* "
                                                          r"against gravity, but max_torque\[1\] = 0.05 N\*m"),
    ("gravity_at_start", dict(max_torque=[0.02, 0.3, 0.3]), point_to_point([0, 0, 0], [0.3, 0.1, 0.0]),
     r"joint 1 needs 0.1059 N\*m to hold posture psi = \(0.0000, 0.0000, 0.0000\) rad at s = 0.0000"),
    ("serial_or_parallel_singularity", {}, ExpressionPath(("0", "0", "1.7*s")), r"path at s = 0\.\d+ passes through a singular posture"),
    ("euler_singularity", {}, ExpressionPath(("0.2*s", "1.6*s", "0")), r"path at s = 0\.\d+ passes through a singular posture"),
    ("zero_length", {}, ExpressionPath(("0.1", "0.2", "0.3")), r"zero-length path"),
]


@pytest.mark.parametrize("name, limits, path, match", INFEASIBLE, ids=[c[0] for c in INFEASIBLE])
@pytest.mark.parametrize("method", ["topp", "casadi"])
def test_infeasible_problems_are_explained(ref, name, limits, path, match, method):
    prob = with_limits(ref, **limits) if limits else ref
    with pytest.raises(InfeasibleError, match=match) as info:
        timing.plan(prob, method, **({"path": path} if path is not None else {}))
    err = info.value
    assert err.s is not None and 0 <= err.s <= 1
    assert err.psi is not None and np.shape(err.psi) == (3,)
    if limits:
        assert err.joint in (1, 2, 3) and err.needed > err.limit


def test_casadi_reports_infeasible_interior_with_ipopt_status(ref):
    with pytest.raises(InfeasibleError, match=r"IPOPT: Infeasible_Problem_Detected; joint 2 needs"):
        timing.plan(with_limits(ref, max_torque=[0.3, 0.05, 0.3]), "casadi")


def test_bad_method_and_option(ref):
    with pytest.raises(InputError, match="method = 'fastest': must be one of"):
        timing.plan(ref, "fastest")
    with pytest.raises(InputError, match="unknown option"):
        timing.plan(ref, grid_pionts=10)


def test_problem_without_path(tmp_path):
    text = REF.read_text().split("[path]")[0]
    f = tmp_path / "nopath.toml"
    f.write_text(text)
    with pytest.raises(ProblemFileError, match=r"path: required table is missing"):
        timing.plan(load_problem(f))


def test_timing_table_is_validated(tmp_path):
    f = tmp_path / "t.toml"
    f.write_text(REF.read_text().split("\n[timing]")[0] + "\n[timing]\ngrid_points = 300\nrate = 5\n")
    with pytest.raises(ProblemFileError, match=r"timing.rate: unknown key"):
        timing.plan(load_problem(f))
    f.write_text(REF.read_text().split("\n[timing]")[0] + "\n[timing]\ngrid_points = 2\n")
    with pytest.raises(ProblemFileError, match=r"timing.grid_points = 2: must be >= 3"):
        timing.plan(load_problem(f))


# ----------------------------------------------------------------- CLI and the main job
def test_cli_plan_agrees_with_the_library(tmp_path, ref_plan):
    from typer.testing import CliRunner
    from shoulder_ctrl.cli import app
    out = tmp_path / "plan"
    res = CliRunner().invoke(app, ["plan", str(REF), "--method", "topp", "--out", str(out), "--json",
                                   str(tmp_path / "s.json"), "--rate", "500"])
    assert res.exit_code == 0, res.output
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["success"] and s["method"] == "topp"
    assert s["duration_s"] == pytest.approx(ref_plan.duration_s, rel=1e-9)
    for name in ("plan.csv", "plan.json", "plan_torque.png", "plan_speed.png"):
        assert (out / name).is_file()
    rows = np.loadtxt(out / "plan.csv", delimiter=",", skiprows=1)
    assert rows[-1, 0] == pytest.approx(ref_plan.duration_s) and len(rows) == int(np.ceil(ref_plan.duration_s * 500)) + 1


def test_cli_plan_exit_codes(tmp_path):
    from typer.testing import CliRunner
    from shoulder_ctrl.cli import app
    runner = CliRunner()
    res = runner.invoke(app, ["plan", str(REF), "--method", "nope", "--out", str(tmp_path)])
    assert res.exit_code == 2 and "method = 'nope'" in res.output
    bad = tmp_path / "weak.toml"
    bad.write_text(REF.read_text().replace("max_torque = 0.3 ", "max_torque = 0.05 "))
    res = runner.invoke(app, ["plan", str(bad), "--out", str(tmp_path)])
    assert res.exit_code == 1 and "against gravity" in res.output
    assert "Traceback" not in res.output


def test_pipeline_stage_puts_the_trajectory_in_context(tmp_path, ref):
    context = {}
    rep = plan_stage(ref, tmp_path, context)
    assert rep.success and rep.name == "plan"
    assert context["trajectory"].duration == pytest.approx(rep.summary["duration_s"])
    assert (tmp_path / "plan.csv").is_file()


# ----------------------------------------------------------------- ruckig
@pytest.mark.parametrize("problem_file", PATH_PROBLEMS, ids=lambda f: Path(f).stem)
def test_ruckig_is_smooth_torque_feasible_and_through_waypoints(problem_file):
    prob = load_problem(problem_file)
    res = timing.plan(prob, "ruckig")
    assert res.success, res.message
    tr = res.trajectory
    assert independent_violation(prob.model, tr, res.limits) <= 1e-3
    # zero velocity and acceleration at both ends: no torque step for computed torque
    _, v, a = tr.sample(np.array([0.0, tr.duration]))
    vmax, amax = np.abs(tr.sample(tr.time_grid(1000.0))[1]).max(), np.abs(tr.sample(tr.time_grid(1000.0))[2]).max()
    np.testing.assert_allclose(v, 0, atol=1e-9 * vmax)      # zero to rounding of the profile's own scale
    np.testing.assert_allclose(a, 0, atol=1e-9 * amax)
    # acceleration is continuous (jerk-limited): no jumps at the pieces' breakpoints
    x = tr.ppoly.x[1:-1]
    _, _, al = tr.sample(x - 1e-9)
    _, _, ar = tr.sample(x + 1e-9)
    assert np.max(np.abs(al - ar)) < 1e-5 * max(1.0, np.abs(al).max())
    # it passes through the waypoints, at the ends of its segments
    pts = res.details["waypoint_postures"]
    psi_ends = tr.sample(np.array([0.0, tr.duration]))[0]
    np.testing.assert_allclose(psi_ends, pts[[0, -1]], atol=1e-9)
    # the largest feasible scale: 3 % larger kinematic limits break the torque or speed limits
    d, lam = res.details, 1.03
    c = lam if d["scale"] * lam <= 1 else 1.0          # the via states scale like a time scaling below lam = 1
    durations = None if d["segment_durations"] is None else d["segment_durations"] / c
    faster = timing.ruckig_chain._ruckig_chain(pts, d["via_velocities"] * c, lam * d["max_velocity"],
                                               lam**2 * d["max_acceleration"], lam**3 * d["max_jerk"],
                                               d["via_accelerations"] * c**2, durations)
    assert faster.duration < tr.duration
    assert independent_violation(prob.model, faster, res.limits) > 1e-3


# ----------------------------------------------------------------- free point-to-point
P2P = ROOT / "problems" / "shoulder_point_to_point.toml"


@pytest.fixture(scope="module")
def p2p():
    prob = load_problem(P2P)
    return prob, timing.plan(prob, "collocation"), timing.plan(prob, "topp")


def test_collocation_beats_the_geodesic_and_is_feasible(p2p):
    prob, col, geo = p2p
    assert col.success, col.message
    assert col.duration_s < geo.duration_s        # the free path is faster than the fixed geodesic
    assert col.duration_s > 0.8 * geo.duration_s
    assert independent_violation(prob.model, col.trajectory, col.limits) <= 1e-3
    tr = col.trajectory
    psi, v, _ = tr.sample(np.array([0.0, tr.duration]))
    np.testing.assert_allclose(psi, [[-0.4, 0.3, -0.3], [0.5, -0.2, 0.4]], atol=1e-6)   # rad, unit scale
    np.testing.assert_allclose(v, 0, atol=1e-6 * np.abs(tr.sample(tr.time_grid(1000.0))[1]).max())   # IPOPT tol


def test_collocation_torque_rate_regularisation_costs_a_little_time(p2p):
    prob, col, _ = p2p
    reg = timing.plan(prob, "collocation", torque_rate_weight=1e-4)
    assert reg.success
    assert col.duration_s <= reg.duration_s < 1.1 * col.duration_s
    smp0 = col.trajectory.evaluate(prob.model, rate=5000.0)
    smp1 = reg.trajectory.evaluate(prob.model, rate=5000.0)
    tv0 = np.sum(np.abs(np.diff(smp0.tau_ff, axis=0)))
    tv1 = np.sum(np.abs(np.diff(smp1.tau_ff, axis=0)))
    assert tv1 < tv0                                # less torque chatter


def test_collocation_with_boundary_velocity(p2p):
    prob, _, _ = p2p
    from shoulder_ctrl.paths import point_to_point as p2p_path
    path = p2p_path([-0.4, 0.3, -0.3], [0.5, -0.2, 0.4], goal_velocity=[1.0, -0.5, 0.8])
    res = timing.plan(prob, "collocation", path=path)
    assert res.success, res.message
    _, v, _ = res.trajectory.sample(np.array([res.duration_s]))
    np.testing.assert_allclose(v[0], [1.0, -0.5, 0.8], atol=1e-6)   # rad/s, of the unit-scale boundary velocity


# ----------------------------------------------------------------- the motor's speed-torque envelope
W0 = 8.0      # rad/s, no-load speed at the joint: binds on the reference cycle (max_speed 6, max_torque 0.3)


def envelope_excess(model, traj, limits, rate=1000.0, seed=1, extra_t=()):
    """max |tau| / (T (1 - |dtheta| / w0)) - 1 at 1 kHz plus random times, via the model's numpy adapters."""
    t = np.concatenate([traj.time_grid(rate), np.random.default_rng(seed).uniform(0, traj.duration, 3000),
                        np.asarray(extra_t, float)])
    psi, dpsi, ddpsi = traj.sample(t)
    tau = np.abs(model.np.inverse_dynamics(psi, dpsi, ddpsi))
    dth = np.abs(model.np.joint_rates(psi, dpsi))
    avail = limits.max_torque * (1 - dth / limits.no_load_speed)
    return float(np.max(tau / avail)) - 1


@pytest.fixture(scope="module")
def env_problem(ref):
    return with_limits(ref, no_load_speed=[W0] * 3)


@pytest.fixture(scope="module")
def env_plans(env_problem):
    return timing.plan(env_problem, "topp"), timing.plan(env_problem, "casadi")


def test_envelope_linearisation_over_estimates_the_speed_term(ref):
    # the rows given to toppra bound the exact |tau| + (T / w0) |k| sqrt(x) from above, tight at x0
    lim = timing.Limits.from_actuators(with_limits(ref, no_load_speed=[W0, np.inf, 10.0]).actuators)
    path = timing.problem_path(ref)
    s = np.linspace(0.0, 1.0, 50)
    co = timing.coefficients(timing.model_for(ref), path, s)
    rng = np.random.default_rng(3)
    sd0 = rng.uniform(0.2, 2.0, len(s))
    a_e, b_e, c_e, g_e = timing.reachability._envelope_terms(lim, co, co["b"], co["c"], sd0)
    assert a_e.shape == (50, 4) and np.allclose(g_e, 0.3)                 # joints 1 and 3 only
    J = [0, 2]
    slope = 0.3 / np.array([W0, 10.0]) * np.abs(co["k"][:, J])
    for x in (rng.uniform(0, 9, len(s)), sd0**2, np.zeros(len(s))):
        u = rng.uniform(-20, 20, len(s))
        tau = co["a"][:, J] * u[:, None] + co["b"][:, J] * x[:, None] + co["c"][:, J]
        exact = np.hstack([tau, -tau]) + np.hstack([slope, slope]) * np.sqrt(x)[:, None]
        lin = a_e * u[:, None] + b_e * x[:, None] + c_e
        assert np.all(lin >= exact - 1e-12)
    x = sd0**2
    tau = co["a"][:, J] * 0.7 + co["b"][:, J] * x[:, None] + co["c"][:, J]
    np.testing.assert_allclose(a_e * 0.7 + b_e * x[:, None] + c_e,
                               np.hstack([tau, -tau]) + np.hstack([slope, slope]) * sd0[:, None], rtol=1e-12)


def test_envelope_toppra_and_casadi_agree_and_it_binds(env_problem, env_plans):
    top, cas = env_plans
    assert_casadi_agrees(env_problem.model, top, cas)
    assert envelope_excess(env_problem.model, cas.trajectory, cas.limits) <= 1e-3
    chk = timing.check_trajectory(env_problem.model, top.trajectory, top.limits)
    assert chk.ratios["envelope"].max() > 0.999
    # it binds at speed, where the flat limit alone would allow more torque: 2.5 rad/s leaves 69 % of T
    t = top.trajectory.time_grid(1000.0)
    psi, dpsi, ddpsi = top.trajectory.sample(t)
    tau = np.abs(env_problem.model.np.inverse_dynamics(psi, dpsi, ddpsi))
    dth = np.abs(env_problem.model.np.joint_rates(psi, dpsi))
    fast = dth > 2.5
    assert np.max((tau / (0.3 * (1 - dth / W0)))[fast]) > 0.99 and np.max(tau[fast]) < 0.7 * 0.3
    assert top.max_limit_violation <= 1e-3
    assert envelope_excess(env_problem.model, top.trajectory, top.limits) <= 1e-3
    assert independent_violation(env_problem.model, top.trajectory, top.limits) <= 1e-3


def test_envelope_makes_the_cycle_slower(ref, ref_plan, env_plans):
    top, cas = env_plans
    assert top.duration_s > 1.05 * ref_plan.duration_s
    assert cas.nominal_duration_s > 1.05 * timing.plan(ref, "casadi").nominal_duration_s


def test_fine_check_reports_an_envelope_violation(ref, ref_plan, env_problem):
    # the envelope-free optimum uses the full torque at speed: under the envelope it violates it
    lim = timing.Limits.from_actuators(env_problem.actuators)
    chk = timing.check_trajectory(ref.model, ref_plan.trajectory, lim)
    assert chk.worst["kind"] == "envelope" and chk.max_violation > 0.05
    indep = envelope_excess(ref.model, ref_plan.trajectory, lim, extra_t=[chk.worst["t"]])
    assert indep >= chk.max_violation * (1 - 1e-9) and chk.max_violation > 0.95 * indep
    plain = timing.check_trajectory(ref.model, ref_plan.trajectory, ref_plan.limits)
    assert "envelope" not in plain.ratios and plain.max_violation <= 1e-3


def test_envelope_coarse_grid_is_retimed(env_problem, env_plans):
    first = timing.plan(env_problem, "topp", grid_points=20, max_retime=0)
    assert not first.success and first.max_limit_violation > 1e-3
    fixed = timing.plan(env_problem, "topp", grid_points=20)
    assert fixed.success and fixed.retime_iterations >= 1
    assert envelope_excess(env_problem.model, fixed.trajectory, fixed.limits) <= 1e-3
    assert fixed.duration_s >= env_plans[0].duration_s * (1 - 1e-3)


def test_envelope_in_problem_file_and_figures(tmp_path):
    base = REF.read_text().split("\n[timing]")[0]       # the torque-only planner (no drive limits)
    f = tmp_path / "env.toml"
    f.write_text(base.replace("max_speed = 6.0 ", f"max_speed = 6.0\nno_load_speed = {W0} "))
    prob = load_problem(f)
    np.testing.assert_allclose(prob.actuators.no_load_speed, [W0] * 3)
    assert load_problem(REF).actuators.no_load_speed is None
    assert timing.Limits.from_actuators(prob.actuators).has_envelope
    assert not timing.Limits.from_actuators(load_problem(REF).actuators).has_envelope
    f.write_text(base.replace("max_speed = 6.0 ", "max_speed = 6.0\nno_load_speed = [8, 5, 9] "))
    with pytest.raises(ProblemFileError, match=r"actuators.no_load_speed\[1\] = 5(\.0)?: must be > max_speed\[1\] = 6 rad/s"):
        load_problem(f)
    f.write_text(base.replace("max_speed = 6.0 ", "max_speed = 6.0\nno_load_speed = -1 "))
    with pytest.raises(ProblemFileError, match=r"actuators.no_load_speed = -1(\.0)?: must be > 0"):
        load_problem(f)
    f.write_text(base.replace("max_speed = 6.0 ", f"max_speed = 6.0\nno_load_speed = {W0} "))
    rep = plan_stage(load_problem(f), tmp_path / "out", {})
    # the torque-only plan under the envelope succeeds; the stage's one failing criterion is the
    # feedforward's use of the whole limit (no torque_headroom here), judged by the plan stage
    assert rep.summary["success"], rep.summary
    failing = [v.name for v in rep.verdicts if v.status == "fail"]
    assert failing == ["feedback_torque_headroom"], rep.verdicts
    assert (tmp_path / "out" / "plan_torque_speed.png").is_file()
    assert "plan_torque_speed.png" in rep.markdown
    assert "no_load_speed" in rep.summary["limits"]


def test_envelope_collocation_and_ruckig_respect_it(p2p):
    prob = with_limits(p2p[0], no_load_speed=1.3 * p2p[0].actuators.max_speed)
    col = timing.plan(prob, "collocation")
    assert col.success, col.message
    assert envelope_excess(prob.model, col.trajectory, col.limits) <= 1e-3
    assert col.duration_s > p2p[1].duration_s                             # the envelope costs time
    ruck = timing.plan(prob, "ruckig")
    assert ruck.success, ruck.message
    assert envelope_excess(prob.model, ruck.trajectory, ruck.limits) <= 1e-3

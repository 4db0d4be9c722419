"""The design study (issue 23): the family and its mass model, the batched evaluation against the plain
per-design path, known optima, the re-check of reported designs, Dask = local, the [design] table's errors."""

from __future__ import annotations

import json
import re
from types import SimpleNamespace

import numpy as np
import pytest

from conftest import PROBLEMS
from shoulder_ctrl import load_problem
from shoulder_ctrl.design import evaluate as ev
from shoulder_ctrl.design import study as st
from shoulder_ctrl.design.family import (VARIABLES, arc_body, arc_parameters, family_frame, family_members,
                                         middle_axes)
from shoulder_ctrl.design.settings import design_settings
from shoulder_ctrl.errors import ProblemFileError
from shoulder_ctrl.mechanism import rods_body
from shoulder_ctrl.parametric import parameter_vector

DESIGN = PROBLEMS / "design_shoulder.toml"
SEED = 23


@pytest.fixture(scope="module")
def problem():
    return load_problem(DESIGN)


@pytest.fixture(scope="module")
def study_parts(problem):
    s = design_settings(problem)
    fam = st.make_family(problem, s)
    return s, fam, ev.Context(fam, ev.samples(problem, s), s.torque_headroom, links=True)


def _random(fam, n, seed=SEED):
    return fam.lower + np.random.default_rng(seed).random((n, fam.n_free)) * (fam.upper - fam.lower)


# ----------------------------------------------------------------------------- family and mass model
def test_arc_matches_many_short_rods():
    """The arcs' closed forms against the rods' integrals of 4000 chords (chord error O(h^2) ~ 1e-7)."""
    a, r, rho = 1.1, 0.09, 0.7
    s = np.linspace(0.0, a, 4001)
    pts = r * np.stack([np.cos(s), np.sin(s), np.zeros_like(s)], 1)
    segs = [(p, (q - p) / np.linalg.norm(q - p), np.linalg.norm(q - p)) for p, q in zip(pts[:-1], pts[1:])]
    rods = rods_body("arc", segs, rho)
    arc = arc_body("arc", a, r, rho)
    assert arc.mass == pytest.approx(rho * r * a, rel=1e-15)
    assert rods.mass == pytest.approx(arc.mass, rel=1e-6)
    np.testing.assert_allclose(arc.com, rods.com, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(arc.inertia_about_origin, rods.inertia_about_origin, rtol=1e-6, atol=1e-14)
    q = arc_parameters([a], [r], [rho])[0]
    assert q[6] == pytest.approx(rho * r ** 3 * a, rel=1e-14)       # I_zz about O: every point at distance r


def test_paper_and_symmetric_problems_are_family_members():
    paper = load_problem(PROBLEMS / "zhang2015_shoulder.toml").mechanism
    v = family_members(paper, *family_frame(paper))
    assert v["alpha1"] == v["alpha2"] == pytest.approx(np.pi / 2)
    assert v["base_cone"] == pytest.approx(np.arccos(1 / np.sqrt(3))) and v["twist"] == pytest.approx(-2 * np.pi / 3)
    assert family_members(load_problem(PROBLEMS / "zhang2015_rigid.toml").mechanism, *family_frame(paper)) is not None


def test_batched_parameters_equal_the_plain_mechanisms(study_parts):
    """family.parameters (batched) = parameter_vector(family.mechanism(x)) (RigidBody arcs, parallel axis)."""
    _, fam, _ = study_parts
    X = _random(fam, 5)
    P = fam.parameters(X)
    for x, p in zip(X, P):
        np.testing.assert_allclose(p, parameter_vector(fam.mechanism(x)), rtol=1e-13, atol=1e-17)
    # the numpy middle axes are the model's (kinematics.initial_middle_axes of the plain mechanism)
    from shoulder_ctrl.kinematics import initial_middle_axes
    U, V0 = fam.axes(X)
    v = fam.full(X)
    W = middle_axes(U, V0, np.broadcast_to(fam.working_mode, (5, 3)), v[:, :1], v[:, 1:2])
    for k, x in enumerate(X):
        np.testing.assert_allclose(W[k], initial_middle_axes(fam.mechanism(x)), atol=1e-14)


# ----------------------------------------------------------------------------- batched = plain
def test_batched_metrics_equal_the_plain_path(study_parts):
    """Every metric of a batch equals the plain per-design recomputation: workspace.evaluate_orientations on
    the design's bound model, inverse_dynamics along the task, the cycle time by bisection (not the closed
    form). Rounding-level agreement (1e-9 relative; the bisection stops at 2^-60 of a 1e12 bracket in log)."""
    _, fam, ctx = study_parts
    X = np.vstack([_random(fam, 5), fam.lower + 0.5 * (fam.upper - fam.lower)])
    batch = ev.evaluate_block(ctx, X)
    for k, x in enumerate(X):
        plain = ev.plain_metrics(ctx, x)
        for name in ev.METRICS:
            b, p = batch[name][k], plain[name]
            if np.isfinite(p):
                assert b == pytest.approx(p, rel=1e-9, abs=1e-12), (k, name, b, p)
            else:
                assert not np.isfinite(b), (k, name, b, p)


def test_scaled_time_is_the_limit(study_parts):
    """The closed-form least duration T of the uniformly scaled task is where the drive ratio (torque within headroom, speed) reaches 1:
    the task run in T (1 + 1e-9) keeps every limit, in T (1 - 1e-6) breaks one."""
    from dataclasses import replace
    _, fam, ctx = study_parts
    X = np.vstack([fam.lower + 0.5 * (fam.upper - fam.lower), _random(fam, 8, seed=SEED + 1)])
    cycle = ev.evaluate_block(ctx, X)["scaled_time"]
    assert np.isfinite(cycle).sum() >= 3          # (the others reach no task sample: inf)
    for x, T in zip(X[np.isfinite(cycle)], cycle[np.isfinite(cycle)]):
        ratio = [float(ev.torques(fam, x[None], replace(ctx.samples, duration=T * f), ctx.limits,
                                  ctx.headroom)["drive_ratio"][0]) for f in (1 + 1e-9, 1 - 1e-6)]
        assert ratio[0] <= 1.0 + 1e-12 and ratio[1] > 1.0, (x, T, ratio)


def test_batched_time_optimal_timing_matches_toppra(problem):
    """The batched forward-backward TOPP of the paper's design (its own mass model) against the timing
    package's toppra plan under the same limits (0.8 x max_torque, max_speed): the grid's first-order error
    is below 0.3 % at 100 intervals and shrinks with the grid (measured 0.5923 / 0.5928 / 0.5931 s at
    100 / 200 / 800 intervals against 0.5934 s)."""
    from dataclasses import replace
    from shoulder_ctrl.design.topp import min_time
    from shoulder_ctrl.paths import problem_path
    from shoulder_ctrl.timing.limits import Limits
    from shoulder_ctrl.timing.path_dynamics import coefficients, model_for
    from shoulder_ctrl.timing.reachability import topp
    act = problem.actuators
    lim = Limits.from_actuators(act)
    ref = topp(problem, limits=replace(lim, max_torque=0.8 * lim.max_torque)).duration_s
    model = model_for(problem)
    errors = []
    for m in (100, 400):
        s = np.linspace(0.0, 1.0, m + 1)
        co = coefficients(model, problem_path(problem), s)
        T, x = min_time({k: co[k][None] for k in "abckj"}, s, 0.8 * lim.max_torque, lim.max_speed, lim.max_acceleration,
                        np.zeros(3), np.zeros(3))
        errors.append(abs(T[0] - ref) / ref)
        assert x[0, 0] == x[0, -1] == 0.0
    assert errors[0] < 3e-3 and errors[1] < errors[0], (errors, ref)


def test_closed_form_velocity_curve_equals_bisection(study_parts):
    """The maximum velocity curve in closed form (torque limits alone) and by bisection give the same
    time-optimal durations (a population of random designs: 1e-12 relative; the same ones untimable)."""
    from shoulder_ctrl.design.topp import min_time
    _, fam, ctx = study_parts
    smp = ctx.samples
    X = _random(fam, 30, seed=SEED + 2)
    pm = ev._parametric()
    G = len(smp.grid_psi)
    out = np.asarray(pm.np.call("path_coefficients", *(np.tile(a, (30, 1)) for a in (smp.grid_psi, smp.grid_d1, smp.grid_d2)),
                                np.repeat(fam.parameters(X), G, axis=0))).reshape(30, G, 15)
    co = {k: out[..., 3 * i:3 * i + 3] for i, k in enumerate("abckj")}
    tmax, vmax, amax = ctx.limits
    args = (smp.grid_s, 0.8 * tmax, vmax, amax, np.zeros(3), np.zeros(3))
    T1, x1 = min_time(co, *args, closed_form=True)
    T2, x2 = min_time(co, *args, closed_form=False)
    fin = np.isfinite(T1)
    assert fin.sum() >= 10 and np.array_equal(fin, np.isfinite(T2))
    np.testing.assert_allclose(T1[fin], T2[fin], rtol=1e-12)
    with pytest.raises(ValueError, match="closed-form"):
        min_time(co, smp.grid_s, 0.8 * tmax, vmax, amax, np.full(3, 0.01), np.zeros(3), closed_form=True)


# ----------------------------------------------------------------------------- known optima
def _settings(problem, **changes):
    from dataclasses import replace
    return replace(design_settings(problem), **changes)


def test_home_conditioning_finds_the_isotropic_orthogonal_design(problem):
    """Only the dexterity at home counts, the paper's axes fixed, alpha1, alpha2 free: NSGA-II finds
    1/kappa = 1. For these axes (angle(U_i, V_i0) = 90 deg) the isotropic set is the line alpha1 = pi/2
    (any alpha2); the 90/90 design is on it (1 to the closed-form inverse condition number's sqrt(eps))."""
    v = design_settings(problem).variables
    paper = family_members(problem.mechanism, *family_frame(problem.mechanism))
    variables = dict(v) | {k: paper[k] for k in ("base_cone", "platform_cone", "twist")} | \
        {"alpha1": (1.2, 1.9), "alpha2": (1.2, 1.9)}
    s = _settings(problem, objectives=("home_dexterity",), variables=variables, min_reach_margin=0.0,
                  min_singularity=0.0, min_dexterity=0.0, duration=20.0, population=20, evaluations=400)
    fam = st.make_family(problem, s)
    ctx = ev.Context(fam, ev.samples(problem, s), s.torque_headroom, links=False)
    assert ev.evaluate_block(ctx, [[np.pi / 2, np.pi / 2]])["home_dexterity"][0] == pytest.approx(1.0, abs=1e-7)
    evaluate = lambda X: (st.objectives(s, ev.evaluate_block(ctx, X)), st.constraints(s, ev.evaluate_block(ctx, X)))   # noqa: E731
    X, F, G, done, _, _ = st.optimise(evaluate, fam.lower, fam.upper, 1, 4, population=20, evaluations=400, seed=SEED)
    best = X[np.argmin(F[:, 0])]
    assert -F.min() > 0.999 and done == 400
    assert best[0] == pytest.approx(np.pi / 2, abs=5e-3)
    from shoulder_ctrl.design.refine import refine_one
    xr = refine_one(ctx, s, best)                  # the refinement never makes it worse
    assert -st.objectives(s, ev.evaluate_block(ctx, xr[None]))[0, 0] >= -F.min() - 1e-12


def test_convex_toy_single_objective():
    """A convex quadratic with a known minimiser inside the box and one active linear constraint:
    NSGA-II gets close, the gradient refinement to 1e-6."""
    target = np.array([0.3, -0.2, 0.5])
    # minimise |x - target|^2 s.t. x0 + x1 + x2 <= 0.4 (active: target sums to 0.6): the minimiser is
    # the projection target - (0.2 / 3) (1, 1, 1)
    opt = target - 0.2 / 3

    def evaluate(X):
        X = np.atleast_2d(X)
        return np.sum((X - target) ** 2, axis=1)[:, None], (X.sum(axis=1) - 0.4)[:, None]

    lo, hi = -np.ones(3), np.ones(3)
    X, F, G, done, gens, hist = st.optimise(evaluate, lo, hi, 1, 1, population=30, evaluations=1500, seed=SEED)
    best = X[np.argmin(F[:, 0])]
    assert np.linalg.norm(best - opt) < 0.05 and (G <= 0).all()
    from shoulder_ctrl.design.refine import refine_one
    ctx = SimpleNamespace(family=SimpleNamespace(lower=lo, upper=hi))
    xr = refine_one(ctx, None, best, evaluate=evaluate)
    np.testing.assert_allclose(xr, opt, atol=1e-6)
    # the same seed gives the same run
    X2, F2, *_ = st.optimise(evaluate, lo, hi, 1, 1, population=30, evaluations=1500, seed=SEED)
    np.testing.assert_array_equal(F, F2)


# ----------------------------------------------------------------------------- the study
@pytest.fixture(scope="module")
def small_study(problem):
    s = _settings(problem, population=16, evaluations=96, chosen=2)
    return s, st.run_design(problem, s)


def test_reported_designs_pass_a_finer_recheck(problem, small_study):
    """Every reported design (front, chosen) meets every constraint on a grid finer than the study's and
    than its own re-check (3 x the cone's resolution: 27 x its cells, 9 x the task samples, 3 x the timing
    grid), recomputed here by the plain path."""
    s, result = small_study
    assert result.success and result.front and result.evaluations == 96
    fam = result.family
    fine = ev.Context(fam, ev.samples(problem, s, fine=3), s.torque_headroom)
    assert len(fine.samples.cone_psi) == 27 * len(ev.samples(problem, s).cone_psi)
    for pt in result.front:
        x = np.array([pt.variables[v] for v in fam.free])
        m = ev.plain_metrics(fine, x)
        assert not st.violations(s, m), (pt.variables, m)
        assert m["min_reach_margin"] >= s.min_reach_margin and m["drive_ratio"] <= 1.0
    assert len(result.chosen) == 2 and result.baseline is not None and result.baseline.metrics


def test_drive_sizing_of_the_front(small_study):
    """The motor selection sizes each front design's drives on the task: its own inverse dynamics (the
    motors' joint_loads) gives the design's peak torque of the plain path on the same samples, and the
    lightest feasible drives weigh what their catalogue rows say."""
    s, result = small_study
    for pt in list(result.front) + [result.baseline]:
        d = pt.drives
        assert d["load_peak_torque_Nm"] == pytest.approx(pt.metrics["peak_torque"], rel=1e-9), d
        assert d["drive_mass_kg"] == pytest.approx(sum(j["mass_kg"] for j in d["drives"]), rel=1e-12)
        assert d["drive_mass_kg"] > 0 and len(d["drives"]) == 3


def test_local_cluster_equals_local(problem, small_study):
    distributed = pytest.importorskip("distributed")
    s, local = small_study
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cl, \
            distributed.Client(cl) as client:
        remote = st.run_design(problem, s, scheduler=client)
    assert remote.where.startswith("dask") and local.where == "local"
    assert remote.evaluations == local.evaluations
    assert [p.variables for p in remote.front] == [p.variables for p in local.front]
    assert [p.metrics for p in remote.front] == [p.metrics for p in local.front]


def test_outputs_and_problem_files(problem, small_study, tmp_path):
    from shoulder_ctrl.report.design import write_design
    from shoulder_ctrl.report.figures import figures_enabled
    s, result = small_study
    with figures_enabled(False):
        write_design(result, problem, tmp_path)
    header = (tmp_path / "pareto.csv").read_text().splitlines()[0].split(",")
    for col in ("alpha1_rad", "frame_radius_m", "linear_density_kg_per_m", "cycle_time_s", "moving_mass_kg",
                "peak_torque_Nm", "min_dexterity_1", "drive_mass_kg", "drive_cost"):
        assert col in header
    files = sorted((tmp_path / "designs").glob("*.toml"))
    assert len(files) == len(result.chosen)
    from shoulder_ctrl.tuning.survey import survey_region
    for r, (f, k) in enumerate(zip(sorted(files), result.chosen)):
        written = load_problem(f)
        mech = written.mechanism
        # the tuning surveys its gains over the study's required workspace, about the study's torsion axis
        region = survey_region(written)
        assert region is not None and region.max_tilt == s.max_tilt and region.torsion == tuple(s.torsion)
        np.testing.assert_allclose(region.torsion_axis, s.torsion_axis, rtol=0, atol=1e-15)
        pt = result.front[k]
        np.testing.assert_allclose(mech.link_angle_pairs[0], [pt.variables["alpha1"], pt.variables["alpha2"]], rtol=1e-15)
        fam = result.family
        np.testing.assert_allclose(parameter_vector(mech), fam.parameters(np.array([pt.variables[v] for v in fam.free]))[0],
                                   rtol=1e-12, atol=1e-16)


# ----------------------------------------------------------------------------- the [design] table
def _with_design(tmp_path, table: str):
    text = DESIGN.read_text()
    head = text.split("\n[design]\n")[0] + "\n"
    f = tmp_path / "d.toml"
    f.write_text(head + table)
    return f


BASE = """[design]
duration = 2.0
[design.variables]
alpha1 = [1.2, 1.9]
"""


@pytest.mark.parametrize("table, match", [
    (BASE + "alpah2 = 1.5\n", r"design\.variables\.alpah2.*did you mean 'alpha2'"),
    (BASE.replace("duration", "durration"), r"design\.durration.*did you mean 'duration'"),
    (BASE + "alpha2 = [1.9, 1.2]\n", r"design\.variables\.alpha2 = \[1\.9, 1\.2\]: the lower bound must be below"),
    (BASE + "twist = [1, 2, 3]\n", r"design\.variables\.twist = .*must be a number \(rad, fixed\) or \[lower, upper\]"),
    (BASE + "frame_radius = -0.1\n", r"design\.variables\.frame_radius = -0\.1: must lie in"),
    (BASE.replace("[design.variables]", 'objectives = ["cycle_tme"]\n[design.variables]'),
     r"design\.objectives\[0\] = 'cycle_tme': must be one of .*did you mean 'cycle_time'"),
    (BASE.replace("duration = 2.0\n", ""), r"design\.duration: required key is missing"),
    (BASE.replace("alpha1 = [1.2, 1.9]", "alpha1 = 1.5"), r"design\.variables: no variable is free"),
    (BASE + "[design.constraints]\nmin_dexterity = 2\n", r"design\.constraints\.min_dexterity = 2: must be <= 1"),
    (BASE.replace("duration = 2.0", "duration = 2.0\nresolution = 1"), r"design\.resolution = 1: must be an integer"),
])
def test_bad_design_tables_are_one_line_errors(tmp_path, table, match):
    f = _with_design(tmp_path, table)
    with pytest.raises(ProblemFileError) as exc:
        load_problem(f)
    msg = str(exc.value)
    assert "\n" not in msg and str(f) in msg and re.search(match, msg), msg


def test_good_minimal_table_loads(tmp_path):
    s = design_settings(load_problem(_with_design(tmp_path, BASE)))
    assert s.free == ("alpha1",) and s.variables["alpha2"] == pytest.approx(np.pi / 2)
    assert set(s.variables) == set(VARIABLES)


def test_cli_design(tmp_path):
    from shoulder_ctrl.cli import main
    out = tmp_path / "out"
    assert main(["design", str(DESIGN), "--evaluations", "32", "--population", "16", "--no-figures",
                 "--no-main-job", "--out", str(out)]) == 0
    assert (out / "pareto.csv").is_file() and (out / "design.json").is_file()
    assert list((out / "designs").glob("*.toml")) and not (out / "recommended").exists()
    summary = json.loads((out / "design.json").read_text())
    assert summary["main_job"] == {"status": "skipped", "reason": "--no-main-job"}
    assert "skipped (--no-main-job)" in (out / "design.md").read_text()


def test_main_job_runs_on_the_recommended_design(problem, small_study, tmp_path, monkeypatch):
    """The study's files, then the main job on design 1's problem file as it was written, into
    recommended/, its verdict in design.json and design.md. The main job is cut to its analysis stage
    here (the whole job takes minutes; the stages are the pipeline's own, tested in test_main_job), and
    each chosen design's workspace maps are drawn over the required workspace."""
    from shoulder_ctrl import pipeline
    from shoulder_ctrl.report.design import write_study
    s, result = small_study
    monkeypatch.setattr(pipeline, "STAGES", pipeline.STAGES[:1])
    seen = []
    job = write_study(result, problem, tmp_path, figures=True, progress=lambda *a: seen.append(a[2:]),
                      deploy_build=False)
    assert job.problem_file == str(tmp_path / "designs" / "design_shoulder_design1.toml")
    assert [n for n, _, _ in job.stages] == ["analysis"] and seen[0] == ("analysis", None, None)
    report = json.loads((tmp_path / "recommended" / "summary.json").read_text())
    assert report["problem"]["path"] == job.problem_file and report["problem"]["name"] == "design_shoulder_design1"
    summary = json.loads((tmp_path / "design.json").read_text())
    assert summary["main_job"]["status"] == job.status == report["decision"]["status"]
    assert summary["main_job"]["stages"][0]["status"] == report["analysis"]["status"]
    page = (tmp_path / "design.md").read_text()
    assert f"**{job.status}**" in page and "recommended/index.md" in page
    maps = summary["workspace_maps"]
    assert [m["design"] for m in maps] == [1, 2] and all((tmp_path / m["figure"]).is_file() for m in maps)
    # every chosen design reaches its whole required workspace (the study's constraint, here on the map's grid)
    assert all(m["reachable_fraction"] == 1.0 for m in maps), maps


def test_interrupted_main_job_keeps_the_study(problem, small_study, tmp_path, monkeypatch):
    """An interrupt in the main job's stage propagates; the study's files are in place (design.json says
    the main job did not finish) and recommended/ was not created (the pipeline's staged folder)."""
    import signal
    from shoulder_ctrl import interrupts, pipeline
    from shoulder_ctrl.report.design import write_study
    s, result = small_study

    def stage(problem, out, context):
        raise interrupts.Interrupted(signal.SIGINT)
    monkeypatch.setattr(pipeline, "STAGES", [("analysis", stage)])
    with pytest.raises(interrupts.Interrupted):
        write_study(result, problem, tmp_path, figures=False, deploy_build=False)
    summary = json.loads((tmp_path / "design.json").read_text())
    assert summary["main_job"] == {"status": "not run", "reason": "interrupted before its end"}
    assert (tmp_path / "pareto.csv").is_file() and (tmp_path / "designs" / "design_shoulder_design1.toml").is_file()
    assert not (tmp_path / "recommended").exists()


def test_cli_design_bad_option(tmp_path, capsys):
    from shoulder_ctrl.cli import main
    assert main(["design", str(DESIGN), "--evaluations", "0", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: --evaluations = 0: must be an integer") and "\n" not in err

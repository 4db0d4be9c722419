"""The free-axes design family (issue 23, ``[design] family = "free"``): a member equal to a symmetric design
gives that design's parameter vector and metrics, batched = plain, the known optimum of home conditioning,
the written problem files, the table's errors."""

from __future__ import annotations

import re
from types import SimpleNamespace

import numpy as np
import pytest

from conftest import PROBLEMS
from shoulder_ctrl import load_problem
from shoulder_ctrl.design import evaluate as ev
from shoulder_ctrl.design import study as st
from shoulder_ctrl.design.family import family_frame, family_members
from shoulder_ctrl.design.free_family import FREE_VARIABLES, FreeFamily, free_axes
from shoulder_ctrl.design.settings import design_settings
from shoulder_ctrl.errors import ProblemFileError
from shoulder_ctrl.parametric import bind, parameter_vector

DESIGN = PROBLEMS / "design_shoulder.toml"
SEED = 23
FREE = """[design]
family = "free"
duration = 2.0
[design.variables]
alpha1 = [1.3, 1.8]
alpha2 = [[1.3, 1.8], 1.5, [1.4, 1.7]]
u_tilt = [-0.2, 0.2]
u_turn = [-0.2, 0.2]
v_tilt = [-0.2, 0.2]
v_turn = [-0.2, 0.2]
linear_density = [0.4, 0.8]
"""


def _with_design(tmp_path, table: str, name="f.toml"):
    head = DESIGN.read_text().split("\n[design]\n")[0] + "\n"
    f = tmp_path / name
    f.write_text(head + table)
    return f


@pytest.fixture(scope="module")
def free(tmp_path_factory):
    problem = load_problem(_with_design(tmp_path_factory.mktemp("free"), FREE))
    s = design_settings(problem)
    fam = st.make_family(problem, s)
    return problem, s, fam, ev.Context(fam, ev.samples(problem, s), s.torque_headroom, links=True)


def _random(fam, n, seed=SEED):
    return fam.lower + np.random.default_rng(seed).random((n, fam.n_free)) * (fam.upper - fam.lower)


def test_settings_of_the_free_family(free):
    problem, s, fam, _ = free
    assert isinstance(fam, FreeFamily) and s.family == "free" and set(s.variables) == set(FREE_VARIABLES)
    assert s.free == ("alpha1_1", "alpha1_2", "alpha1_3", "alpha2_1", "alpha2_3") + tuple(
        f"{n}_{i}" for n in ("u_tilt", "u_turn", "v_tilt", "v_turn") for i in (1, 2, 3)) + ("linear_density",)
    assert s.variables["alpha2_2"] == 1.5 and s.variables["alpha2_3"] == (1.4, 1.7)
    paper = family_members(problem.mechanism, *family_frame(problem.mechanism))
    # the cone angle (~0.96 rad) from arccos of unit-vector dot products (condition ~1.2): a few
    # correctly rounded operations, so 64 ulp of the value leaves any libm build room and nothing else
    assert s.variables["base_cone"] == pytest.approx(paper["base_cone"], rel=64 * np.finfo(float).eps)
    assert s.summary()["units"]["u_tilt_1"] == "rad" and s.summary()["family"] == "free"


def test_shipped_free_problem():
    """problems/design_shoulder_free.toml: the free family, 18 variables (link angles and axis angles per
    limb), the paper's axes as the reference (its members' zero tilts are the paper's design)."""
    problem = load_problem(PROBLEMS / "design_shoulder_free.toml")
    s = design_settings(problem)
    fam = st.make_family(problem, s)
    assert s.family == "free" and fam.n_free == 18 and not any(v in fam.free for v in ("base_cone", "linear_density"))
    ref = dict(fam.values) | {v: 0.0 for v in fam.values if v.startswith(("u_", "v_"))} | {f"alpha{j}_{i}": np.pi / 2 for j in (1, 2)
                                                                           for i in (1, 2, 3)}
    U, V0 = free_axes([[ref[v] for v in FREE_VARIABLES]], fam.axis, fam.reference)
    # unit vectors (scale 1) from a chain of about ten trig and vector operations of condition ~1:
    # 64 ulp of 1 allows any libm's rounding, and no wrong axis (those differ at order 1)
    tol = 64 * np.finfo(float).eps
    np.testing.assert_allclose(U[0], problem.mechanism.base_axes, rtol=0, atol=tol)
    np.testing.assert_allclose(V0[0], problem.mechanism.platform_axes, rtol=0, atol=tol)


def test_parametrisation_tilt_and_turn_are_exact_angles(free):
    """Tilt alone moves U_i along its meridian by that angle (a cone-angle change), turn alone sideways by
    that angle; the axes are unit; all zero is the symmetric reference (the paper's axes here)."""
    problem, _, fam, _ = free
    v = np.tile([fam.values[n] for n in FREE_VARIABLES], (3, 1))
    i = FREE_VARIABLES.index
    v[1, i("u_tilt_2")] = 0.3
    v[2, i("v_turn_3")] = -0.25
    U, V0 = free_axes(v, fam.axis, fam.reference)
    # unit vectors (scale 1) from a chain of about ten trig and vector operations of condition ~1:
    # 64 ulp of 1 allows any libm's rounding, and no wrong axis (those differ at order 1)
    tol = 64 * np.finfo(float).eps
    np.testing.assert_allclose(U[0], problem.mechanism.base_axes, rtol=0, atol=tol)
    np.testing.assert_allclose(V0[0], problem.mechanism.platform_axes, rtol=0, atol=tol)
    np.testing.assert_allclose(np.linalg.norm(U, axis=-1), 1.0, rtol=1e-15)
    cone = lambda a: np.arccos(a @ fam.axis)                 # noqa: E731
    # angles of scale 1 rad; arccos at 0.3 rad amplifies a unit vector's rounding by 1 / sin(0.3) = 3.4:
    # 1e-12 is ~4500 ulp of 1 (any libm), a wrong tilt would be off at order 0.01-0.3
    assert cone(U[1, 1]) - cone(U[0, 1]) == pytest.approx(0.3, abs=1e-12)
    assert np.arccos(U[1, 1] @ U[0, 1]) == pytest.approx(0.3, abs=1e-12)
    assert np.arccos(np.clip(V0[2, 2] @ V0[0, 2], -1, 1)) == pytest.approx(0.25, abs=1e-7)
    assert cone(V0[2, 2]) > cone(V0[0, 2]) - 1e-12           # sideways: off its cone, outward on the sphere
    np.testing.assert_array_equal(np.delete(U[1], 1, 0), np.delete(U[0], 1, 0))


def test_member_equal_to_a_symmetric_design_gives_its_metrics(free):
    """(a) The free member of a symmetric design (link angles equal per limb, every tilt 0) has the symmetric
    family's parameter vector and, evaluated in one batch, the same metrics (to 1e-9 relative)."""
    problem, _, _, _ = free
    s = design_settings(load_problem(DESIGN))
    sym = st.make_family(problem, s)
    X = _random(sym, 4)
    full = sym.full(X)
    ctx_sym = ev.Context(sym, ev.samples(problem, s), s.torque_headroom, links=True)
    rows = []
    fam = None
    for row in full:
        vals = dict(zip(sym.names, row))
        fv = FreeFamily.member_values(None, vals) | {n: vals[n] for n in ("frame_radius", "connecting_radius",
                                                                           "linear_density")}
        fam = FreeFamily(sym.template, sym.axis, sym.reference, sym.working_mode, fv, tuple(FREE_VARIABLES),
                         np.zeros(len(FREE_VARIABLES)), np.ones(len(FREE_VARIABLES)))
        rows.append([fv[n] for n in FREE_VARIABLES])
    rows = np.array(rows)
    np.testing.assert_array_equal(fam.parameters(rows), sym.parameters(X))      # bit for bit
    a, b = ev.evaluate_block(ctx_sym, X), ev.evaluate_block(ev.Context(fam, ctx_sym.samples, s.torque_headroom), rows)
    for k in ev.METRICS:
        if k.startswith("drive_"):
            continue                                        # no drive table in either context (NaN)
        np.testing.assert_allclose(b[k], a[k], rtol=1e-9, atol=0, err_msg=k)
    np.testing.assert_allclose(fam.link_mass(rows), sym.link_mass(X), rtol=1e-14)


def test_batched_equals_plain_for_random_free_designs(free):
    """(b) evaluate_block (one batch of the parametric Functions) = plain_metrics (each design's own bound
    model, evaluate_orientations, inverse dynamics, bisection) for random free designs, to 1e-9."""
    _, _, fam, ctx = free
    X = _random(fam, 3, seed=5)
    P = fam.parameters(X)
    for x, p in zip(X, P):
        # an entry that is 0 one way is rounding residue the other (an axis component from sines and
        # cosines: up to a few ulp of the unit vector, e.g. sin(pi) = 1.2e-16): the absolute part is 64 ulp
        # of the vector's scale (its largest entry), the relative part covers the rest
        atol = 64 * np.finfo(float).eps * np.abs(p).max()
        np.testing.assert_allclose(p, parameter_vector(fam.mechanism(x)), rtol=1e-13, atol=atol)
    batch = ev.evaluate_block(ctx, X)
    names = ("moving_mass", "cycle_time", "peak_torque", "rms_torque", "min_dexterity", "gci", "home_dexterity",
             "min_reach_margin", "min_singularity", "min_link_angle", "drive_ratio")
    plains = [ev.plain_metrics(ctx, x) for x in X]
    for j, plain in enumerate(plains):
        for k in names:
            # rel 1e-9 of the value; a value near 0 (a margin at its bound) compared to 1e-9 of the metric's
            # scale over these designs (its largest magnitude), not to an absolute 1e-12 of whatever unit
            scale = max(abs(float(q[k])) for q in plains)
            assert batch[k][j] == pytest.approx(plain[k], rel=1e-9, abs=1e-9 * scale), (k, j)
        # the scaled time: the batch's closed-form roots against the plain path's bisection (44 halvings of
        # the log of [1e-3, 1e3]: relative width 14 / 2^44 ~ 8e-13)
        assert batch["scaled_time"][j] == pytest.approx(plain["scaled_time"], rel=1e-9)


def test_home_conditioning_free_axes_reaches_isotropy(tmp_path):
    """(c) Only the dexterity at home counts, the link angles 90 deg fixed, all twelve axis angles free
    (+-0.3 rad about the paper's axes): NSGA-II (seed 23, 60 x 40 = 2400 designs) reaches isotropy, the
    orthogonal design's 1/kappa = 1, within 0.01 (it reaches 0.996; 0.986 after 1200 designs)."""
    table = FREE.replace('duration = 2.0', 'duration = 20.0\nobjectives = ["home_dexterity"]').replace(
        "alpha1 = [1.3, 1.8]\nalpha2 = [[1.3, 1.8], 1.5, [1.4, 1.7]]\n", "").replace(
        "u_tilt = [-0.2, 0.2]\nu_turn = [-0.2, 0.2]\nv_tilt = [-0.2, 0.2]\nv_turn = [-0.2, 0.2]\n",
        "u_tilt = [-0.3, 0.3]\nu_turn = [-0.3, 0.3]\nv_tilt = [-0.3, 0.3]\nv_turn = [-0.3, 0.3]\n").replace(
        "linear_density = [0.4, 0.8]\n", "[design.constraints]\nmin_reach_margin = 0.0\nmin_singularity = 0.0\n"
                                          "min_dexterity = 0.0\n")
    problem = load_problem(_with_design(tmp_path, table))
    s = design_settings(problem)
    fam = st.make_family(problem, s)
    assert fam.n_free == 12
    ctx = ev.Context(fam, ev.samples(problem, s), s.torque_headroom, links=False)
    assert ev.evaluate_block(ctx, np.zeros((1, 12)))["home_dexterity"][0] == pytest.approx(1.0, abs=1e-7)

    def evaluate(X):
        m = ev.evaluate_block(ctx, X)
        return st.objectives(s, m), st.constraints(s, m)
    X, F, G, done, _, _ = st.optimise(evaluate, fam.lower, fam.upper, 1, 4, population=40, evaluations=2400, seed=SEED)
    assert done == 2400 and (G <= 0).all()
    assert -F.min() > 0.99
    best = X[np.argmin(F[:, 0])]
    assert np.abs(best).max() > 1e-3          # not the reference itself: the optimiser found an isotropic design


def test_written_problem_file_loads_as_the_design(free, tmp_path):
    """(d) The problem file of a free design (per-limb base_axes, platform_axes, link_angles, three rigid
    link bodies each) loads with its model equal to the design's: parameters and inverse dynamics on
    random states (1e-9 relative); pareto.csv's columns are per limb with units; the geometry figure's data
    has each limb's own link angles."""
    from shoulder_ctrl.report.design import design_problem, geometry_data, pareto_columns
    from shoulder_ctrl.toml_writer import toml_text
    problem, s, fam, ctx = free
    x = _random(fam, 1, seed=11)[0]
    pt = st._point(fam, x, ev.plain_metrics(ctx, x), s)
    result = SimpleNamespace(family=fam, refined=(), front=(pt,), settings=s, chosen=(0,))
    f = tmp_path / "design1.toml"
    f.write_text(toml_text(design_problem(result, problem, 0, 1)))
    written = load_problem(f)
    mech = written.mechanism
    assert "design" not in written.raw and np.asarray(mech.link_angle_pairs).shape == (3, 2)
    assert len({round(a, 12) for a in mech.link_angle_pairs[:, 1]}) == 3          # per limb
    p_design = fam.parameters(x[None])[0]
    # the absolute part, for entries that are zero in the design, is 64 ulp of the vector's largest entry
    # (as the family's own comparison above): a zero recomputed through trigonometry rounds to ~1e-16 of it
    np.testing.assert_allclose(parameter_vector(mech), p_design, rtol=1e-12,
                               atol=64 * np.finfo(float).eps * np.abs(p_design).max())
    m_file, m_design = bind(parameter_vector(mech), mech), bind(p_design, fam.mechanism(x))
    rng = np.random.default_rng(3)
    psi, dpsi, ddpsi = (rng.uniform(-a, a, (20, 3)) for a in (0.3, 1.0, 3.0))
    t1 = np.asarray(m_file.np.inverse_dynamics(psi, dpsi, ddpsi))
    t2 = np.asarray(m_design.np.inverse_dynamics(psi, dpsi, ddpsi))
    np.testing.assert_allclose(t1, t2, rtol=1e-9, atol=1e-9 * np.abs(t2).max())
    cols = pareto_columns(result)
    for c in ("alpha1_1_rad", "alpha2_3_rad", "u_tilt_1_rad", "v_turn_3_rad", "base_cone_rad", "linear_density_kg_per_m"):
        assert c in cols
    assert "alpha1_rad" not in cols
    g = geometry_data(result, problem)["designs"][0]
    a1, a2 = fam.link_angles(x[None])
    ang = lambda a, b: np.arccos(np.clip(np.sum(a * b, -1), -1, 1))     # noqa: E731
    np.testing.assert_allclose(ang(g["U"], g["W"]), a1[0], atol=1e-9)
    np.testing.assert_allclose(ang(g["W"], g["V"]), a2[0], atol=1e-9)


BAD = [
    (FREE.replace('family = "free"', 'family = "fre"'), r"design\.family = 'fre': must be one of 'symmetric', 'free'"),
    (FREE + "alpha3 = 1.5\n", r"design\.variables\.alpha3.*unknown"),
    (FREE.replace("u_tilt = [-0.2, 0.2]", "u_tilt = [0.2, -0.2]"),
     r"design\.variables\.u_tilt = \[0\.2, -0\.2\]: the lower bound must be below"),
    (FREE.replace("u_tilt = [-0.2, 0.2]", "u_tilt = [-1.5, 0.2]"), r"design\.variables\.u_tilt = .*must lie in \[-1\.4, 1\.4\] rad"),
    (FREE.replace("u_tilt = [-0.2, 0.2]", "u_tilt = [0.1, 0.2, 0.3, 0.4]"),
     r"design\.variables\.u_tilt = .*must be a number \(rad, fixed\) or \[lower, upper\].*three of them"),
    (FREE.replace("alpha2 = [[1.3, 1.8], 1.5, [1.4, 1.7]]", "alpha2 = [[1.3, 1.8], 1.5, [1.7, 1.4]]"),
     r"design\.variables\.alpha2\[2\] = \[1\.7, 1\.4\]: the lower bound"),
    (FREE + "base_cone = [0.8, 1.0]\n", r"design\.variables\.base_cone = \[0\.8, 1\]: must be a number \(rad, fixed\)$"),
    (FREE + "twist = true\n", r"design\.variables\.twist = True: must be a number"),
    (FREE.replace('family = "free"\n', ""),
     r"design\.variables\.u_tilt = \[-0\.2, 0\.2\]: a variable of the free family \(design\.family = 'free'\)"),
]


@pytest.mark.parametrize("table, match", BAD)
def test_bad_free_tables_are_one_line_errors(tmp_path, table, match):
    f = _with_design(tmp_path, table)
    with pytest.raises(ProblemFileError) as exc:
        design_settings(load_problem(f))
    msg = str(exc.value)
    assert "\n" not in msg and str(f) in msg and re.search(match, msg), msg


def test_refinement_of_a_free_design_is_slsqp_and_no_worse(free):
    """--refine on the free family: SLSQP (IPOPT's symbolic p(x) is the symmetric family's), the refined
    design feasible and no objective worse than the start's on the study grid (the epsilon-constraint rule),
    the mass lower."""
    from dataclasses import replace
    from shoulder_ctrl.design.refine import refine_design
    problem, s, fam, ctx = free
    s = replace(s, objectives=("moving_mass",))
    free = ("alpha1_2", "u_tilt_1", "v_turn_3", "linear_density")      # four of them: a fast test
    idx = [fam.free.index(v) for v in free]
    fam = replace(fam, free=free, lower=fam.lower[idx], upper=fam.upper[idx])
    ctx = replace(ctx, family=fam)
    X = _random(fam, 30, seed=2)
    m = ev.evaluate_block(ctx, X)
    ok = (st.constraints(s, m) <= 0).all(axis=1)
    assert ok.any()
    x0 = X[np.argmax(ok)]
    x, note = refine_design(ctx, s, x0)
    assert note.startswith("slsqp: ")
    F0, F1 = (st.objectives(s, ev.evaluate_block(ctx, y[None]))[0] for y in (x0, x))
    assert (st.constraints(s, ev.evaluate_block(ctx, x[None])) <= 0).all()
    assert (F1 <= F0 + 1e-12 * np.abs(F0)).all()
    # the mass falls with the density and alpha1_2 (the constraints inactive there): both to their lower bounds
    assert F1[0] < F0[0] - 1e-3 and x[3] == pytest.approx(0.4, rel=1e-4) and x[0] == pytest.approx(1.3, rel=1e-4)


def test_small_free_study_writes_loadable_problem_files(free, tmp_path):
    """A whole free-axes study (40 designs) through run_design and write_design: its re-checked front, the
    paper's geometry with the family's arcs as the reference, and chosen problem files that load with the
    front design's parameter vector."""
    from dataclasses import replace
    from shoulder_ctrl.report.design import write_design
    from shoulder_ctrl.report.figures import figures_enabled
    problem, s, fam, _ = free
    s = replace(s, population=20, evaluations=40, chosen=2, objectives=("moving_mass", "min_dexterity"))
    result = st.run_design(problem, s)
    assert result.family.kind == "free" and result.evaluations == 40
    assert result.reference is not None and result.reference.variables["u_tilt_1"] == 0.0
    with figures_enabled(False):
        write_design(result, problem, tmp_path, maps=False)
    files = sorted((tmp_path / "designs").glob("*.toml"))
    assert len(files) == len(result.chosen) >= 1
    for f, k in zip(files, result.chosen):
        pt = result.front[k]
        x = np.array([pt.variables[v] for v in fam.free])
        np.testing.assert_allclose(parameter_vector(load_problem(f).mechanism), fam.parameters(x[None])[0],
                                   rtol=1e-12, atol=1e-16)


def test_free_context_pickles_with_the_same_metrics(free):
    """The free family's evaluation context as sent to Dask workers (pickled) gives the same metrics."""
    import pickle
    _, _, fam, ctx = free
    X = _random(fam, 4, seed=9)
    a = ev.evaluate_block(ctx, X)
    b = ev.evaluate_block(pickle.loads(pickle.dumps(ctx)), X)
    for k in ev.METRICS:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)

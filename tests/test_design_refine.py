"""The IPOPT refinement of chosen designs (issue 23 item 2): its CasADi model against the batched evaluator,
known optima (a kink minimum of the peak torque, the mass at its bounds), the choice between IPOPT and
SLSQP, and a study refined with it."""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from conftest import HANG_S, PROBLEMS
from shoulder_ctrl import load_problem
from shoulder_ctrl.design import evaluate as ev
from shoulder_ctrl.design import study as st
from shoulder_ctrl.design.family import family_frame, family_members
from shoulder_ctrl.design.refine import refine_design
from shoulder_ctrl.design.refine_ipopt import refine_ipopt, symbolic_parameters, task_model
from shoulder_ctrl.design.settings import design_settings
from shoulder_ctrl.errors import InputError

DESIGN = PROBLEMS / "design_shoulder.toml"


@pytest.fixture(scope="module")
def problem():
    return load_problem(DESIGN)


def _setup(problem, objectives, free):
    """Settings, context: the paper's geometry but the ``free`` variables (name -> bounds)."""
    s0 = design_settings(problem)
    paper = family_members(problem.mechanism, *family_frame(problem.mechanism))
    s = replace(s0, objectives=objectives, variables=dict(s0.variables) | paper | free)
    fam = st.make_family(problem, s)
    return s, ev.Context(fam, ev.samples(problem, s), s.torque_headroom, links=False)


def test_casadi_model_equals_the_evaluator(problem):
    """p(x) rebuilt in CasADi = Family.parameters (the arcs' closed forms, the cones); the NLP's torques, rates
    and accelerations along the task = the batched evaluator's (rounding), its moving mass the evaluator's."""
    import casadi as ca
    s = design_settings(problem)
    fam = st.make_family(problem, s)
    ctx = ev.Context(fam, ev.samples(problem, s), s.torque_headroom, links=False)
    X = fam.lower + np.random.default_rng(11).random((4, fam.n_free)) * (fam.upper - fam.lower)
    x = ca.MX.sym("x", fam.n_free)
    tau, dth, ddth, mass = task_model(ctx, x)
    f = ca.Function("f", [x], [symbolic_parameters(fam, x), tau, dth, ddth, mass])
    dyn = ev.torques(fam, X, ctx.samples, ctx.limits, ctx.headroom)
    batch = ev.evaluate_block(ctx, X)
    for k, xk in enumerate(X):
        p, t, d1, d2, m = (np.asarray(a) for a in f(xk))
        np.testing.assert_allclose(p.ravel(), fam.parameters(xk[None])[0], rtol=1e-14, atol=1e-18)
        for got, want in ((t, dyn["tau"][k]), (d1, dyn["dtheta"][k]), (d2, dyn["ddtheta"][k])):
            assert np.abs(got - want).max() <= 1e-12 * np.abs(want).max()
        assert m.item() == pytest.approx(batch["moving_mass"][k], rel=1e-15)


def test_peak_torque_kink_minimum(problem):
    """Only alpha1 free, the peak torque alone: its minimum (alpha1 = 1.4862 rad, constraints inactive) is a
    kink where two (sample, joint) torques tie. IPOPT's epigraph lands on it from either side to the bounded
    scalar search's accuracy on the same evaluator; the two largest |tau| then agree to 1e-7 (the kink)."""
    from scipy.optimize import minimize_scalar
    s, ctx = _setup(problem, ("peak_torque",), {"alpha1": (1.2, 1.9)})
    f = lambda a: ev.evaluate_block(ctx, np.array([[a]]))["peak_torque"][0]        # noqa: E731
    ref = minimize_scalar(f, bounds=(1.45, 1.52), method="bounded", options={"xatol": 1e-12})
    for x0 in (1.3, 1.8):
        r = refine_ipopt(ctx, s, np.array([x0]))
        assert r.accepted >= 1 and "converged" in r.message, r.message
        assert abs(r.x[0] - ref.x) < 1e-6 and r.end <= ref.fun * (1 + 1e-9), (r, ref)
        assert r.end == pytest.approx(f(r.x[0]), rel=1e-15) and not (st.constraints(s, ev.evaluate_block(ctx, r.x[None])) > 0).any()
        tau = np.sort(np.abs(ev.torques(ctx.family, r.x[None], ctx.samples, ctx.limits, ctx.headroom)["tau"]).ravel())
        assert tau[-2] == pytest.approx(tau[-1], rel=1e-7)


def test_moving_mass_at_its_bounds(problem):
    """Only the link angles free, the moving mass alone (linear in them, 3 rho (alpha1 r1 + alpha2 r2)): the
    least mass is at the lower corner, which meets every constraint; IPOPT walks there through its trust
    region (the box's margin is the finite-difference step, 1e-6 of the range)."""
    s, ctx = _setup(problem, ("moving_mass",), {"alpha1": (1.4, 1.75), "alpha2": (1.4, 1.75)})
    corner = np.array([1.4, 1.4])
    assert (st.constraints(s, ev.evaluate_block(ctx, corner[None])) <= 0).all()
    r = refine_ipopt(ctx, s, np.array([1.6, 1.7]))
    np.testing.assert_allclose(r.x, corner, rtol=0, atol=1e-6 * 0.35 * 1.01)
    fam = ctx.family
    assert r.end == pytest.approx(fam.link_mass(r.x[None])[0] + fam.fixed_mass(), rel=1e-15)


def test_ipopt_where_smooth_else_slsqp(problem):
    """refine_design: IPOPT when an objective is smooth, SLSQP otherwise (refine_ipopt refuses those, one line)."""
    s, ctx = _setup(problem, ("min_dexterity",), {"alpha1": (1.2, 1.9)})
    x, note = refine_design(ctx, s, np.array([1.5]))
    assert note.startswith("slsqp: ")
    with pytest.raises(InputError, match=r"objectives = \['min_dexterity'\]: the IPOPT refinement needs one of moving_mass"):
        refine_ipopt(ctx, s, np.array([1.5]))
    s2 = replace(s, objectives=("min_dexterity", "peak_torque"))
    x2, note2 = refine_design(ctx, s2, np.array([1.6]))
    assert note2.startswith("ipopt: peak_torque ")
    F = lambda s_, x_: st.objectives(s_, ev.evaluate_block(ctx, np.atleast_2d(x_)))[0]     # noqa: E731
    assert (F(s2, x2) <= F(s2, [1.6]) + 1e-12).all()         # no objective worse, dexterity included


def test_refined_study(problem):
    """A study with --refine and a smooth objective: each chosen design refined by IPOPT (said in
    refine_notes), never worse than its front design on any objective and feasible on the finer grid."""
    s = replace(design_settings(problem), objectives=("peak_torque", "moving_mass"), population=16, evaluations=48,
                chosen=1, refine=True)
    result = st.run_design(problem, s)
    assert result.refined and len(result.refine_notes) == len(result.chosen)
    fam = result.family
    study = ev.Context(fam, ev.samples(problem, s), s.torque_headroom, links=False)
    fine = ev.Context(fam, ev.samples(problem, s, fine=2), s.torque_headroom)
    free = lambda pt: np.array([pt.variables[v] for v in fam.free])          # noqa: E731
    for r, i, note in zip(result.refined, result.chosen, result.refine_notes):
        assert note.startswith("ipopt: peak_torque"), note
        assert r.feasible and not st.violations(s, ev.plain_metrics(fine, free(r)))
        F = st.objectives(s, ev.evaluate_block(study, np.vstack([free(r), free(result.front[i])])))
        assert (F[0] <= F[1] + 1e-12 * np.abs(F[1])).all(), (F, note)   # on the study grid, where it was accepted
    assert result.summary()["refine_notes"] == list(result.refine_notes)


def test_ctrl_c_inside_the_ipopt_refinement(tmp_path):
    """The command line signalled inside an IPOPT iteration of the refinement (interrupts.point in the
    solver's iteration callback, an event, not a sleep): exit 130, the one line last, no traceback, nothing
    written."""
    out = tmp_path / "out"
    env = dict(os.environ, SHOULDER_CTRL_TEST_SIGNAL_AT="ipopt:design_refine", MPLBACKEND="Agg")
    res = subprocess.run([sys.executable, "-m", "shoulder_ctrl.cli", "design", str(DESIGN), "--evaluations", "32",
                          "--population", "16", "--refine", "--no-figures", "--no-main-job", "--out", str(out)],
                         capture_output=True, text=True, env=env, timeout=HANG_S, start_new_session=True)
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 130, res.stderr
    assert "test: SIGINT at ipopt:design_refine" in lines and lines[-1] == "error: interrupted by SIGINT", res.stderr
    assert "Traceback" not in res.stderr and not out.exists()

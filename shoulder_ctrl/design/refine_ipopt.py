"""IPOPT refinement of chosen designs where the objective is smooth (issue 23 item 2).

The objectives the parametric CasADi model expresses exactly, as smooth functions of the design
variables x (the family's parameter vector p(x) rebuilt symbolically: :func:`symbolic_parameters`, equal
to :meth:`~.family.Family.parameters`):

* ``moving_mass``: 3 rho (alpha1 r1 + alpha2 r2) + the platform and payload;
* ``peak_torque`` as an epigraph: min t s.t. -t <= tau_ij(p(x)) <= t at every task sample i and joint j,
  tau = b u^2 + c + f_v k u + f_c tanh(k u / eps) from the parametric ``path_coefficients`` at u = 1 / duration
  (the evaluator's definition, :func:`~.evaluate.scaled_task`);
* ``rms_torque`` as an epigraph: min t s.t. mean_i tau_ij^2 <= t^2, t >= 0, every joint j.

The drive ratio's pieces are smooth too and enter exactly: |tau_ij| <= headroom max_torque_j,
|k_ij| u <= max_speed_j, |j_ij| u^2 <= max_acceleration_j. Each design x0 is refined by the
epsilon-constraint problem of :mod:`.refine`: minimise the first smooth objective of the study, the other
smooth objectives at most their value at x0; the study's other objectives and constraints (cycle time,
dexterity, reach and singularity margins, link clearance, drive mass: extremes over samples, or
steps) enter linearised at the current point (batched central differences of the evaluator) inside a
trust region |x - x_k| <= delta (upper - lower). Each IPOPT solution is checked by the batched
evaluator on the study grid: accepted when it is feasible, no objective is worse than at x0 and the
minimised one is better than at x_k; else delta is quartered. The outer loop stops after
:data:`MAX_OUTER` accepted steps, or when delta falls below :data:`MIN_DELTA`. IPOPT runs through
:func:`shoulder_ctrl.interrupts.nlpsol` (Ctrl-C stops it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import interrupts
from .evaluate import Context, _parametric, evaluate_block
from .family import VARIABLES
from .study import PENALTY

#: objectives the NLP expresses exactly
SMOOTH = ("moving_mass", "peak_torque", "rms_torque")
#: outer steps (IPOPT solves accepted); the trust region (fraction of each variable's range): first, floor,
#: ceiling; a subproblem step below MIN_STEP (fraction of the range) ends the refinement (converged)
MAX_OUTER, DELTA, MIN_DELTA, MAX_DELTA, MIN_STEP = 30, 0.25, 1e-4, 0.5, 1e-9
#: central-difference step of the linearised metrics, fraction of each variable's range
STEP = 1e-6


@dataclass(frozen=True)
class IpoptRefinement:
    """One design's refinement.

    Attributes
    ----------
    x : ndarray (n_free,)
        The refined design (x0 when no step was accepted).
    objective : str
        The objective minimised; ``start``, ``end`` its value at x0 and at x (study grid).
    accepted, solves, iterations : int
        Steps accepted, IPOPT solves, IPOPT iterations in all.
    message : str
    """

    x: np.ndarray
    objective: str
    start: float
    end: float
    accepted: int
    solves: int
    iterations: int
    message: str


def symbolic_parameters(family, x):
    """p(x) of the family (:mod:`shoulder_ctrl.parametric`'s layout) for a CasADi vector x (n_free,): the same
    formulas as :meth:`~.family.Family.parameters` (symmetric cones, thin arcs), symbolic."""
    import casadi as ca
    v = [x[family.free.index(n)] if n in family.free else family.values[n] for n in VARIABLES]
    a1, a2, bc, pc, tw, r1, r2, rho = v
    k, e1 = np.asarray(family.axis, float), np.asarray(family.reference, float)
    k, e1, e2 = ca.DM(k), ca.DM(e1), ca.DM(np.cross(k, e1))

    def cone(beta, az):                      # limb's axis (3,)
        return ca.cos(beta) * k + ca.sin(beta) * (ca.cos(az) * e1 + ca.sin(az) * e2)

    def arc(a, r):                           # family.arc_parameters, (10,)
        m, kk, s3 = rho * r * a, rho * r ** 2, rho * r ** 3
        sxx, syy = s3 * (a / 2 + ca.sin(2 * a) / 4), s3 * (a / 2 - ca.sin(2 * a) / 4)
        return ca.vertcat(m, kk * ca.sin(a), kk * (1 - ca.cos(a)), 0, syy, sxx, sxx + syy, -s3 * ca.sin(a) ** 2 / 2,
                          0, 0)

    phi = 2 * np.pi * np.arange(3) / 3
    t = family.template
    frame, conn = arc(a1, r1), arc(a2, r2)
    return ca.vertcat(*[cone(bc, phi[i]) for i in range(3)], *[cone(pc, phi[i] + tw) for i in range(3)],
                      *([a1, a2] * 3), ca.DM(np.asarray(family.working_mode, float)), ca.DM(np.asarray(t.gravity, float)),
                      t.actuators.coulomb_smoothing, frame, frame, frame, conn, conn, conn, ca.DM(family._fixed_pi))


def task_model(ctx: Context, x):
    """CasADi expressions of design x (symbolic, n_free) on ``ctx``'s task at its duration: tau, the joint rates
    dtheta and accelerations ddtheta, each (Mt, 3) (the evaluator's definitions, module docstring), and the
    moving mass."""
    import casadi as ca
    fam, smp = ctx.family, ctx.samples
    pm = _parametric()
    p = symbolic_parameters(fam, x)
    M = len(smp.task_psi)
    f = pm.functions["path_coefficients"].map(M)
    out = f(ca.DM(smp.task_psi.T), ca.DM(smp.task_d1.T), ca.DM(smp.task_d2.T), p).T          # (M, 15)
    b, c, k, jj = out[:, 3:6], out[:, 6:9], out[:, 9:12], out[:, 12:15]
    act = fam.template.actuators
    u = 1.0 / smp.duration
    fv = ca.repmat(ca.DM(np.asarray(act.viscous_friction, float)).T, M, 1)
    fc = ca.repmat(ca.DM(np.asarray(act.coulomb_friction, float)).T, M, 1)
    tau = b * u * u + c + fv * k * u + fc * ca.tanh(k * u / act.coulomb_smoothing)
    v = [x[fam.free.index(n)] if n in fam.free else fam.values[n] for n in VARIABLES]
    mass = 3 * v[7] * (v[0] * v[5] + v[1] * v[6]) + fam.fixed_mass()
    return tau, k * u, jj * u * u, mass


def refine_ipopt(ctx: Context, settings, x0) -> IpoptRefinement:
    """The IPOPT refinement of design x0 (n_free,) (module docstring).

    Raises
    ------
    InputError
        No objective of the settings is smooth (:data:`SMOOTH`).
    """
    import casadi as ca
    from ..errors import InputError
    from .settings import OBJECTIVES
    from .study import PENALTY, constraints, objectives as signed
    smooth = [o for o in settings.objectives if o in SMOOTH]
    if not smooth:
        raise InputError(f"objectives = {list(settings.objectives)}: the IPOPT refinement needs one of "
                         f"{', '.join(SMOOTH)} (the others are extremes over samples: SLSQP refines them)")
    fam = ctx.family
    lo, hi = fam.lower, fam.upper
    n = len(lo)
    h = STEP * (hi - lo)
    x0 = np.clip(np.asarray(x0, float), lo + h, hi - h)
    F0 = signed(settings, evaluate_block(ctx, x0[None]))[0]
    goal = smooth[0]
    j_goal = settings.objectives.index(goal)

    # the NLP in z = (x, t_peak, t_rms), its parameters the linearised rows (the trust region: z's bounds)
    x = ca.MX.sym("x", n)
    tp, tr = ca.MX.sym("t_peak"), ca.MX.sym("t_rms")
    tau, dth, ddth, mass = task_model(ctx, x)
    value = {"moving_mass": mass, "peak_torque": tp, "rms_torque": tr}
    tmax, vmax, amax = ctx.limits
    L = ctx.headroom * tmax
    rows, lbg, ubg = [], [], []

    def add(expr, lower, upper):
        rows.append(ca.vec(expr))
        size = ca.vec(expr).numel()
        lbg.append(np.broadcast_to(lower, size).ravel())
        ubg.append(np.broadcast_to(upper, size).ravel())
    M = tau.shape[0]
    if "peak_torque" in smooth:
        add(tau - ca.repmat(tp, M, 3), -np.inf, 0.0)
        add(tau + ca.repmat(tp, M, 3), 0.0, np.inf)
    if "rms_torque" in smooth:
        add(ca.sum1(tau * tau).T / M - ca.repmat(tr * tr, 3, 1), -np.inf, 0.0)
    # the drive ratio's pieces, exactly (vec of an (M, 3) matrix: joint by joint)
    add(tau, -np.repeat(L, M), np.repeat(L, M))
    add(dth, -np.repeat(vmax, M), np.repeat(vmax, M))
    fin = np.isfinite(amax)
    if fin.any():
        add(ddth[:, np.nonzero(fin)[0].tolist()], -np.repeat(amax[fin], M), np.repeat(amax[fin], M))
    # linearised rows r(x_k) + grad r (x - x_k) <= bound - backoff, as A x <= ub (A (n_lin, n), ub (n_lin,) parameters)
    rows_of = _row_values(settings)
    n_lin = rows_of(_zeros()).shape[1]
    A, ub = ca.MX.sym("A", n_lin, n), ca.MX.sym("ub", n_lin)
    if n_lin:
        add(ca.mtimes(A, x) - ub, -np.inf, 0.0)
    for o in smooth[1:]:              # the other smooth objectives at most their value at x0
        add(value[o], -np.inf, OBJECTIVES[o][1] * F0[settings.objectives.index(o)])
    nlp = {"x": ca.vertcat(x, tp, tr), "p": ca.vertcat(ca.vec(A), ub), "f": value[goal], "g": ca.vertcat(*rows)}
    opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes", "ipopt.tol": 1e-10,
            "ipopt.max_iter": 200, "ipopt.hessian_approximation": "limited-memory"}
    solver = interrupts.nlpsol("design_refine", "ipopt", nlp, opts)
    lbg, ubg = np.concatenate(lbg), np.concatenate(ubg)
    bound = rows_of(_zeros(), bounds=F0)
    constraint_row = np.arange(n_lin) >= sum(o not in SMOOTH for o in settings.objectives)

    xk, Fk = x0, F0
    backoff = np.zeros(n_lin)
    delta, accepted, solves, iters = DELTA, 0, 0, 0
    last = "no step accepted"
    while accepted < MAX_OUTER and delta >= MIN_DELTA:
        interrupts.check()
        m = evaluate_block(ctx, np.vstack([xk, xk + np.diag(h), xk - np.diag(h)]))
        R = rows_of(m)                                                     # (2 n + 1, n_lin)
        grad = (R[1:n + 1] - R[n + 1:]).T / (2 * h)                        # (n_lin, n)
        ok = np.isfinite(grad).all(axis=1) & (np.abs(R) < PENALTY / 2).all(axis=0)
        Am = np.where(ok[:, None], grad, 0.0)
        ubv = np.where(ok, bound - backoff - R[0] + grad @ xk, 1.0)        # a row without a gradient drops out
        box_lo, box_hi = np.maximum(lo + h, xk - delta * (hi - lo)), np.minimum(hi - h, xk + delta * (hi - lo))
        z0 = np.concatenate([xk, [max(float(m["peak_torque"][0]), 1e-12), max(float(m["rms_torque"][0]), 1e-12)]])
        sol = solver(x0=z0, p=np.concatenate([Am.ravel(order="F"), ubv]), lbg=lbg, ubg=ubg,
                     lbx=np.concatenate([box_lo, [0.0, 0.0]]), ubx=np.concatenate([box_hi, [np.inf, np.inf]]))
        stats = solver.stats()
        solves += 1
        iters += int(stats.get("iter_count", 0))
        xn = np.clip(np.asarray(sol["x"]).ravel()[:n], lo, hi)
        if not stats.get("success", False):
            delta /= 4
            last = f"IPOPT: {stats.get('return_status')}"
            continue
        step = np.max(np.abs(xn - xk) / (hi - lo))
        if step < MIN_STEP:
            last = "converged (the subproblem's solution is the current design)"
            break
        mn = evaluate_block(ctx, xn[None])
        Fn, Gn = signed(settings, mn)[0], constraints(settings, mn)[0]
        if (Gn <= 0).all() and (Fn <= F0 + 1e-12 * np.abs(F0)).all() and Fn[j_goal] < Fk[j_goal] - 1e-12 * abs(Fk[j_goal]):
            if step >= 0.99 * delta:                 # the step reached the trust region: widen it
                delta = min(2 * delta, MAX_DELTA)
            xk, Fk = xn, Fn
            accepted += 1
            backoff /= 2
            last = "step accepted"
            continue
        # refused: the linearised constraints the step broke back off by twice their excess (at most what half
        # the smaller region can give: x_k's side stays feasible), and a smaller region
        delta /= 2
        excess = rows_of(mn)[0] - bound
        cap = 0.5 * delta * np.abs(grad) @ (hi - lo)
        backoff = np.where(ok & constraint_row & (excess > 0), np.minimum(backoff + 2 * np.maximum(excess, 0), cap),
                           backoff)
        last = "the evaluator refused the step (infeasible or an objective worse on the study grid)"
    sense = OBJECTIVES[goal][1]
    return IpoptRefinement(xk, goal, float(sense * F0[j_goal]), float(sense * Fk[j_goal]), accepted, solves, iters,
                           f"{goal} {sense * F0[j_goal]:.6g} -> {sense * Fk[j_goal]:.6g} in {accepted} accepted of "
                           f"{solves} IPOPT solves ({iters} iterations); last: {last}")


def _zeros() -> dict:
    from .evaluate import METRICS
    return {k: np.zeros(1) for k in METRICS}


def _row_values(settings):
    """The function metrics -> values (N, n_lin) of the rows the NLP linearises: the non-smooth objectives
    (sense-signed; ``bounds=F0``: their bounds, F0's entries) and the study's constraints but the drive ratio
    (g; bounds 0)."""
    from .study import _terms, objectives as signed
    lin = [i for i, o in enumerate(settings.objectives) if o not in SMOOTH]

    def rows(m, bounds=None):
        F = signed(settings, m)
        cons = [np.where(np.isfinite(g), g, PENALTY) for name, g in _terms(settings, m) if name != "drive_ratio"]
        if bounds is not None:
            return np.concatenate([np.asarray(bounds, float)[lin], np.zeros(len(cons))])
        return np.column_stack([F[:, lin]] + [np.asarray(c, float) for c in cons]) if (lin or cons) else \
            np.zeros((len(F), 0))
    return rows

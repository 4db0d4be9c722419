"""Gradient refinement of chosen designs: IPOPT (:mod:`.refine_ipopt`) when the study has an objective
the parametric CasADi model expresses smoothly (moving mass, peak or RMS torque), else SLSQP (scipy) on
the study grid, gradients by central differences whose 2 n + 1 designs are evaluated in one batch
(:func:`~.evaluate.evaluate_block`); :func:`refine_design` chooses.

Each design x0 is refined by the epsilon-constraint problem

    minimise  F_1(x)  subject to  F_j(x) <= F_j(x0) (j > 1),  g(x) <= 0,  lower <= x <= upper

(F in the study's sense-signed form), so an accepted result weakly dominates x0 on the study grid.
The objectives are maxima and minima over samples (piecewise smooth): the step is accepted only if
the refined design is feasible and no objective is worse, else x0 is kept.
"""

from __future__ import annotations

import numpy as np

from .. import interrupts
from .evaluate import Context, evaluate_block

#: central-difference step, as a fraction of each variable's range
STEP = 1e-6
#: SLSQP iterations per design
MAX_ITER = 40
#: the constraints are imposed as g <= -MARGIN (SLSQP ends on active constraints to its tolerance)
MARGIN = 1e-9


def _fg(ctx: Context, settings, X):
    from .study import constraints, objectives
    m = evaluate_block(ctx, X)
    return objectives(settings, m), constraints(settings, m)


def refine_one(ctx: Context, settings, x0, evaluate=None):
    """The refined design (n_free,) of x0 (module docstring); ``evaluate(X) -> (F, G)`` (default: the
    batched evaluation of ``ctx``)."""
    from scipy.optimize import minimize
    evaluate = evaluate or (lambda X: _fg(ctx, settings, X))
    lo, hi = ctx.family.lower, ctx.family.upper
    n = len(lo)
    h = STEP * (hi - lo)
    cache: dict = {}

    def at(x):
        key = tuple(np.round(x, 15))
        if key not in cache:
            interrupts.check()
            X = np.vstack([x, x + np.diag(h), x - np.diag(h)])
            F, G = evaluate(X)
            cache.clear()
            cache[key] = (F[0], G[0], (F[1:n + 1] - F[n + 1:]) / (2 * h[:, None]), (G[1:n + 1] - G[n + 1:]) / (2 * h[:, None]))
        return cache[key]

    x0 = np.clip(np.asarray(x0, float), lo + h, hi - h)
    F0, G0, _, _ = at(x0)
    cons = [{"type": "ineq", "fun": lambda x: -MARGIN - at(x)[1], "jac": lambda x: -at(x)[3].T}]
    if len(F0) > 1:
        cons.append({"type": "ineq", "fun": lambda x: F0[1:] - at(x)[0][1:], "jac": lambda x: -at(x)[2][:, 1:].T})
    res = minimize(lambda x: at(x)[0][0], x0, jac=lambda x: at(x)[2][:, 0], method="SLSQP",
                   bounds=list(zip(lo + h, hi - h)), constraints=cons, options={"maxiter": MAX_ITER, "ftol": 1e-10})
    x = np.clip(res.x, lo, hi)
    F, G = evaluate(x[None, :])
    if (G[0] <= 0).all() and (F[0] <= F0 + 1e-12 * np.abs(F0)).all() and (G0 <= 0).all():
        return x
    if (G[0] <= 0).all() and not (G0 <= 0).all():
        return x
    return x0


def refine_design(ctx: Context, settings, x0) -> tuple:
    """(refined design (n_free,), a line saying how): IPOPT when an objective is smooth
    (:data:`~.refine_ipopt.SMOOTH`) and the family is the symmetric one (its p(x) is rebuilt symbolically),
    else SLSQP (:func:`refine_one`; the free-axes family always)."""
    from .refine_ipopt import SMOOTH, refine_ipopt
    if getattr(ctx.family, "kind", "symmetric") == "symmetric" and any(o in SMOOTH for o in settings.objectives):
        r = refine_ipopt(ctx, settings, x0)
        return r.x, f"ipopt: {r.message}"
    x = refine_one(ctx, settings, x0)
    lo, hi = ctx.family.lower, ctx.family.upper
    start = np.clip(np.asarray(x0, float), lo + STEP * (hi - lo), hi - STEP * (hi - lo))    # refine_one's start
    return x, "slsqp: " + ("no step accepted" if np.array_equal(x, start) else "step accepted")


def refine(ctx: Context, settings, designs) -> list[np.ndarray]:
    """:func:`refine_design` of each design of ``designs`` (each (n_free,)), the designs alone."""
    return [refine_design(ctx, settings, x)[0] for x in designs]

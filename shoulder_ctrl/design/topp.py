"""Time-optimal timing of a path for a population of designs at once: the forward-backward
integration of x = sdot^2 on a fixed grid (the classical numerical-integration TOPP), vectorised
over designs.

Along psi(s), s in [0, 1], with u = sddot and x = sdot^2 the joint torque and rates are
tau = a u + b x + c + f_v k sqrt(x) (+ the Coulomb term, bounded by its magnitude f_c), dtheta = k sqrt(x),
ddtheta = k u + j x (a, b, c, k, j the path coefficients of :mod:`shoulder_ctrl.timing.path_dynamics`).
At grid point i and a given x the admissible u form an interval (every joint's
|tau| <= L = headroom max_torque - f_c and |ddtheta| <= max_acceleration are linear in u). The
maximum velocity curve x_max(s_i) (the largest x with a non-empty interval and |k| sqrt(x) <= max_speed)
is found by bisection; the forward pass from rest x_0 = 0 takes x_{i+1} = min(x_max, x_i + 2 ds u_max(i, x_i)),
the backward pass from rest x_M = 0 takes x_i = min(x_i, x_{i+1} - 2 ds u_min(i + 1, x_{i+1})), and
T = sum 2 ds / (sqrt(x_i) + sqrt(x_{i+1})). First-order in ds: the tests compare it with toppra's plan.
"""

from __future__ import annotations

import numpy as np

#: bisection steps of the maximum velocity curve (relative precision 2^-50 of its bracket)
BISECTION = 50
#: |a| below which u does not enter a joint's torque (the constraint then bounds x alone)
A_TINY = 1e-14
#: largest sdot^2 considered, 1/s^2 (where no limit binds)
X_CAP = 1e12


def _u_range(a, r, L):
    """(lo, hi) of u with |a u + r| <= L for every joint (last axis), elementwise over the leading axes;
    lo > hi where none. a, r (..., 3); L (3,)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        big = np.abs(a) > A_TINY
        u1 = np.where(big, (-L - r) / a, -np.inf)
        u2 = np.where(big, (L - r) / a, np.inf)
        lo = np.where(big, np.minimum(u1, u2), np.where(np.abs(r) <= L, -np.inf, np.inf))
        hi = np.where(big, np.maximum(u1, u2), np.where(np.abs(r) <= L, np.inf, -np.inf))
    return lo.max(axis=-1), hi.min(axis=-1)


def _interval(co, x, lim):
    """(lo, hi) of admissible u at x (shape of co's leading axes); ``co`` a dict of (..., 3) arrays."""
    L, fv, amax = lim
    sx = np.sqrt(np.maximum(x, 0.0))[..., None]
    xx = np.asarray(x)[..., None]
    lo, hi = _u_range(co["a"], co["b"] * xx + co["c"] + fv * co["k"] * sx, L)
    if np.isfinite(amax).any():
        lo2, hi2 = _u_range(co["k"], co["j"] * xx, np.where(np.isfinite(amax), amax, 1e300))
        lo, hi = np.maximum(lo, lo2), np.minimum(hi, hi2)
    return lo, hi


def _mvc_bisection(co, lim, xs):
    """The maximum velocity curve (N, M + 1) by bisection on [0, top] (top: the speed bound, else doubled
    until infeasible)."""
    top = np.where(np.isfinite(xs), xs, 1.0)
    for _ in range(60):
        lo, hi = _interval(co, top, lim)
        grow = (lo <= hi) & ~np.isfinite(xs) & (top < X_CAP)
        if not grow.any():
            break
        top = np.where(grow, 2 * top, top)
    lo, hi = _interval(co, top, lim)
    ok_top = lo <= hi
    a_, b_ = np.zeros_like(top), top.copy()
    for _ in range(BISECTION):
        mid = 0.5 * (a_ + b_)
        lo, hi = _interval(co, mid, lim)
        f = lo <= hi
        a_, b_ = np.where(f, mid, a_), np.where(f, b_, mid)
    return np.where(ok_top, top, a_)


def _mvc_closed(co, L, xs):
    """The maximum velocity curve (N, M + 1) in closed form for torque limits alone (no viscous friction,
    no acceleration limit): each joint's u-interval has ends linear in x with the common slope -b/a, so
    it meets another joint's where a pair of lines cross; with x = 0 admissible the bound is the least
    crossing to the right; a joint with a = 0 bounds x by |b x + c| <= L."""
    a, b, c = co["a"], co["b"], co["c"]
    big = np.abs(a) > A_TINY
    with np.errstate(divide="ignore", invalid="ignore"):
        sa = np.where(big, a, 1.0)
        e1, e2 = (-L - c) / sa, (L - c) / sa
        lo0 = np.where(big, np.minimum(e1, e2), 0.0)
        hi0 = np.where(big, np.maximum(e1, e2), 0.0)
        slope = np.where(big, -b / sa, 0.0)
        # lo_j(x) <= hi_k(x): (lo0_j - hi0_k) + (slope_j - slope_k) x <= 0, for joints j != k (both with a != 0)
        d = slope[..., :, None] - slope[..., None, :]
        gap = hi0[..., None, :] - lo0[..., :, None]
        pair = big[..., :, None] & big[..., None, :] & (d > 0)
        xb = np.where(pair, gap / np.where(pair, d, 1.0), np.inf).min(axis=(-1, -2))
        # joints with a = 0: |b x + c| <= L
        bz = np.where(big, np.inf, np.where(b > 0, (L - c) / np.where(b != 0, b, 1.0),
                                            np.where(b < 0, (-L - c) / np.where(b != 0, b, 1.0), np.inf)))
    return np.minimum(np.minimum(xb, bz.min(axis=-1)), xs)


def min_time(co: dict, s: np.ndarray, torque: np.ndarray, speed: np.ndarray, acceleration: np.ndarray,
             viscous: np.ndarray, coulomb: np.ndarray, *, closed_form: bool | None = None
             ) -> tuple[np.ndarray, np.ndarray]:
    """Time-optimal durations of N designs' paths from rest to rest (module docstring).

    Parameters
    ----------
    co : dict of ndarray (N, M + 1, 3)
        a, b, c, k, j at the grid s (the path coefficients).
    s : ndarray (M + 1,)
        Uniform grid on [0, 1].
    torque, speed, acceleration : ndarray (3,)
        The limits (torque already times the headroom; np.inf where none).
    viscous, coulomb : ndarray (3,)
        Friction coefficients.
    closed_form : bool, optional
        The maximum velocity curve in closed form (default when there is no viscous friction and no
        acceleration limit) or by bisection (always possible; the tests check that they agree).

    Returns
    -------
    T : ndarray (N,)
        s; inf where the path cannot be timed (a posture statically over the limit, or a point of zero
        velocity bound).
    x : ndarray (N, M + 1)
        sdot^2 along the grid, 1/s^2.
    """
    L = np.asarray(torque, float) - np.abs(coulomb)
    lim = (L, np.asarray(viscous, float), np.asarray(acceleration, float))
    ds = float(s[1] - s[0])
    kmax = np.abs(co["k"]).max(axis=-1)
    with np.errstate(divide="ignore"):
        xs = np.min((np.asarray(speed, float) / np.abs(co["k"])) ** 2, axis=-1)      # (N, M+1), inf if k = 0
    lo0, hi0 = _interval(co, np.zeros(kmax.shape), lim)
    static_ok = lo0 <= hi0
    linear = not np.any(lim[1]) and not np.isfinite(lim[2]).any()
    if closed_form is None:
        closed_form = linear
    if closed_form and not linear:
        raise ValueError("min_time: the closed-form velocity bound needs no viscous friction and no acceleration limit")
    xmax = _mvc_closed(co, L, xs) if closed_form else _mvc_bisection(co, lim, xs)
    xmax = np.where(static_ok, xmax, 0.0)
    xmax = np.minimum(xmax, X_CAP)
    N, n = xmax.shape
    if closed_form:                   # the u-interval's ends as lines in x, per point: min / max of 3 lines
        a = co["a"]
        big = np.abs(a) > A_TINY
        with np.errstate(divide="ignore", invalid="ignore"):
            sa = np.where(big, a, 1.0)
            e1, e2 = (-L - co["c"]) / sa, (L - co["c"]) / sa
            lo0 = np.where(big, np.minimum(e1, e2), -np.inf)
            hi0 = np.where(big, np.maximum(e1, e2), np.inf)
            slope = np.where(big, -co["b"] / sa, 0.0)

        def u_hi(i, xi):
            return np.min(hi0[:, i] + slope[:, i] * xi[:, None], axis=-1)

        def u_lo(i, xi):
            return np.max(lo0[:, i] + slope[:, i] * xi[:, None], axis=-1)
    else:
        def u_hi(i, xi):
            return _interval({k: v[:, i] for k, v in co.items()}, xi, lim)[1]

        def u_lo(i, xi):
            return _interval({k: v[:, i] for k, v in co.items()}, xi, lim)[0]
    x = np.empty((N, n))
    x[:, 0] = 0.0
    for i in range(n - 1):
        hi = u_hi(i, x[:, i])
        x[:, i + 1] = np.minimum(xmax[:, i + 1], np.maximum(x[:, i] + 2 * ds * np.where(np.isfinite(hi), hi, X_CAP), 0.0))
    x[:, -1] = 0.0
    for i in range(n - 2, -1, -1):
        lo = u_lo(i + 1, x[:, i + 1])
        x[:, i] = np.minimum(x[:, i], np.maximum(x[:, i + 1] - 2 * ds * np.where(np.isfinite(lo), lo, -X_CAP), 0.0))
    r = np.sqrt(x)
    with np.errstate(divide="ignore"):
        T = np.sum(2 * ds / (r[:, 1:] + r[:, :-1]), axis=1)
    bad = ~static_ok.all(axis=1) | ~np.isfinite(np.stack([co[k] for k in "abc"])).all(axis=(0, 2, 3))
    return np.where(bad, np.inf, T), x

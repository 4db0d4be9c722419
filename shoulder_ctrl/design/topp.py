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


def min_time(co: dict, s: np.ndarray, torque: np.ndarray, speed: np.ndarray, acceleration: np.ndarray,
             viscous: np.ndarray, coulomb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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
    # maximum velocity curve by bisection on [0, top]; top doubles until infeasible or the speed bound
    top = np.where(np.isfinite(xs), xs, 1.0)
    for _ in range(60):
        lo, hi = _interval(co, top, lim)
        grow = (lo <= hi) & ~np.isfinite(xs) & (top < 1e12)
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
    xmax = np.where(ok_top, top, a_)
    xmax = np.where(static_ok, xmax, 0.0)
    N, n = xmax.shape
    x = np.empty((N, n))
    x[:, 0] = 0.0
    for i in range(n - 1):
        sub = {k: v[:, i] for k, v in co.items()}
        _, hi = _interval(sub, x[:, i], lim)
        x[:, i + 1] = np.minimum(xmax[:, i + 1], np.maximum(x[:, i] + 2 * ds * np.where(np.isfinite(hi), hi, 1e300), 0.0))
    x[:, -1] = 0.0
    for i in range(n - 2, -1, -1):
        sub = {k: v[:, i + 1] for k, v in co.items()}
        lo, _ = _interval(sub, x[:, i + 1], lim)
        x[:, i] = np.minimum(x[:, i], np.maximum(x[:, i + 1] - 2 * ds * np.where(np.isfinite(lo), lo, -1e300), 0.0))
    r = np.sqrt(x)
    with np.errstate(divide="ignore"):
        T = np.sum(2 * ds / (r[:, 1:] + r[:, :-1]), axis=1)
    bad = ~static_ok.all(axis=1) | ~np.isfinite(np.stack([co[k] for k in "abc"])).all(axis=(0, 2, 3))
    return np.where(bad, np.inf, T), x

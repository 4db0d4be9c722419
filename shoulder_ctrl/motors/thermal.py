"""The motor's two-node thermal network: exact steps, periodic steady state, cold-start transient.

The datasheet's network: winding (capacity ``C_w = tau_w / R_th1``) and housing
(``C_h = tau_m / R_th2``) with R_th1 winding-housing and R_th2 housing-ambient::

    C_w dT_w/dt = P(T_w) - (T_w - T_h) / R_th1
    C_h dT_h/dt = (T_w - T_h) / R_th1 - (T_h - T_a) / R_th2

integrated exactly for the cycle's losses (binned, energy-exact) and solved for the periodic
steady state of the repeated cycle (the hottest the winding gets after many cycles); without
the time constants only the steady state of the mean loss is available. Temperatures in degC,
losses in W, thermal resistances in K/W, time constants in s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .options import REFERENCE_TEMPERATURE_C, SizingOptions


def thermal_matrices(R_th1, R_th2, tau_w, tau_m, h):
    """Exact discretisation of the two-node thermal network for a step of ``h`` s.

    State x = (T_w - T_a, T_h - T_a), input the winding loss P (W), constant over the step:
    ``x(t + h) = Ad x(t) + Bd P``.

    Parameters
    ----------
    R_th1, R_th2 : array_like, shape S
        Winding-housing and housing-ambient thermal resistances, K/W.
    tau_w, tau_m : array_like, shape S
        Thermal time constants of the winding (C_w R_th1) and of the motor (C_h R_th2), s.
    h : float or array_like broadcastable to S
        Step, s.

    Returns
    -------
    Ad : ndarray, shape S + (2, 2)
    Bd : ndarray, shape S + (2,)
        K/W.
    """
    R1, R2, tw, tm = np.broadcast_arrays(*(np.asarray(a, float) for a in (R_th1, R_th2, tau_w, tau_m)))
    Cw, Ch = tw / R1, tm / R2
    a11, a12 = -1.0 / (R1 * Cw), 1.0 / (R1 * Cw)
    a21, a22 = 1.0 / (R1 * Ch), -1.0 / (R1 * Ch) - 1.0 / (R2 * Ch)
    A = np.stack([np.stack([a11, a12], -1), np.stack([a21, a22], -1)], -2)
    tr, det = a11 + a22, a11 * a22 - a12 * a21
    disc = np.sqrt(np.maximum(tr**2 - 4 * det, 0.0))   # > 0 for every RC network
    l1, l2 = (tr + disc) / 2, (tr - disc) / 2
    h = np.broadcast_to(np.asarray(h, float), l1.shape)
    e1, e2 = np.exp(l1 * h), np.exp(l2 * h)
    # Sylvester's formula for a 2x2 matrix with distinct eigenvalues
    c0 = (l1 * e2 - l2 * e1) / (l1 - l2)
    c1 = (e1 - e2) / (l1 - l2)
    eye = np.eye(2)
    Ad = c0[..., None, None] * eye + c1[..., None, None] * A
    # Bd = A^-1 (Ad - I) B with B = (1/C_w, 0)
    Ainv = np.stack([np.stack([a22, -a12], -1), np.stack([-a21, a11], -1)], -2) / det[..., None, None]
    Bd = np.einsum("...ij,...jk,k->...i", Ainv, Ad - eye, np.array([1.0, 0.0])) / Cw[..., None]
    return Ad, Bd


@dataclass(frozen=True)
class ThermalSteadyState:
    """Winding temperature of the repeated cycle (periodic steady state), arrays of shape S.

    Attributes
    ----------
    winding_max_C, winding_mean_C, housing_max_C : ndarray
        degC; ``inf`` where the losses run away (they grow with temperature faster than the
        motor sheds them).
    loss_mean_W : ndarray
        Mean copper loss over the period at the steady temperatures, W.
    iterations : int
    """

    winding_max_C: np.ndarray
    winding_mean_C: np.ndarray
    housing_max_C: np.ndarray
    loss_mean_W: np.ndarray
    iterations: int


def periodic_thermal(loss25, period, R_th1, R_th2, tau_w, tau_m, options: SizingOptions,
                     *, tol: float = 1e-6, max_iter: int = 100) -> ThermalSteadyState:
    """Periodic steady state of the two-node network under a repeated, binned loss profile.

    Parameters
    ----------
    loss25 : ndarray, shape S + (M,)
        Mean copper loss in each of M equal bins of the period, at 25 degC (W); the loss at the
        winding temperature T is ``loss25 * options.loss_factor(T)``.
    period : float
        s.
    R_th1, R_th2, tau_w, tau_m : ndarray, shape S
        Thermal data (NaN time constants: only the steady state of the mean loss is computed).

    Notes
    -----
    With the loss frozen at a temperature profile the cycle map is affine,
    ``x_M = Phi x_0 + g``, so the periodic state is ``x_0 = (I - Phi)^-1 g``; the temperature
    dependence of the loss is then iterated to its fixed point (monotone from the ambient, so it
    converges to the physical solution or grows without bound: runaway).
    """
    loss25 = np.asarray(loss25, float)
    S, M = loss25.shape[:-1], loss25.shape[-1]
    Ta = options.ambient_temperature_C
    R1, R2 = (np.broadcast_to(np.asarray(a, float), S) for a in (R_th1, R_th2))
    tw, tm = (np.broadcast_to(np.asarray(a, float), S) for a in (tau_w, tau_m))
    transient = np.isfinite(tw) & np.isfinite(tm)
    # steady-state-only rows use placeholder time constants; their result is replaced below
    tw_c = np.where(transient, tw, 1.0)
    tm_c = np.where(transient, tm, 1.0)
    h = period / M
    Ad, Bd = thermal_matrices(R1, R2, tw_c, tm_c, h)
    Phi, _ = thermal_matrices(R1, R2, tw_c, tm_c, period)
    IminusPhi_inv = np.linalg.inv(np.eye(2) - Phi)
    a11, a12, a21, a22 = Ad[..., 0, 0], Ad[..., 0, 1], Ad[..., 1, 0], Ad[..., 1, 1]
    b1, b2 = Bd[..., 0], Bd[..., 1]
    # start from the steady state of the mean loss: T = Ta + (R1 + R2) P25_mean f(T), solved by
    # Newton from the ambient (the map is convex: monotone convergence to the physical root,
    # or no root at all: runaway)
    k = (R1 + R2) * loss25.mean(-1)
    T = np.full(S, float(Ta))
    runaway = np.zeros(S, bool)
    for _ in range(60):
        gT = Ta + k * options.loss_factor(T) - T
        dg = k * _loss_factor_slope(options, T) - 1.0
        runaway |= (dg >= 0) & (gT > 1e-9)
        step = np.where(runaway, 0.0, -gT / np.where(dg < 0, dg, -1.0))
        T = T + step
        if np.all(np.abs(step) < 1e-9):
            break
    runaway |= T > 1000.0
    Tw_bins = np.broadcast_to(np.where(runaway, Ta, T)[..., None], S + (M,)).copy()
    xs_h = np.zeros(S + (M,))
    active = ~runaway
    it = 0
    for it in range(1, max_iter + 1):
        P = loss25 * options.loss_factor(np.minimum(Tw_bins, 1e4))
        g1, g2 = np.zeros(S), np.zeros(S)
        for b in range(M):
            g1, g2 = a11 * g1 + a12 * g2 + b1 * P[..., b], a21 * g1 + a22 * g2 + b2 * P[..., b]
        x1 = IminusPhi_inv[..., 0, 0] * g1 + IminusPhi_inv[..., 0, 1] * g2
        x2 = IminusPhi_inv[..., 1, 0] * g1 + IminusPhi_inv[..., 1, 1] * g2
        new = np.empty_like(Tw_bins)
        new_h = np.empty_like(Tw_bins)
        for b in range(M):
            new[..., b] = Ta + x1
            new_h[..., b] = x2
            x1, x2 = a11 * x1 + a12 * x2 + b1 * P[..., b], a21 * x1 + a22 * x2 + b2 * P[..., b]
        # steady state of the mean loss where the time constants are unknown
        Pm = P.mean(-1)
        ss = Ta + (R1 + R2) * Pm
        new = np.where(transient[..., None], new, ss[..., None])
        # Newton in the slow mode: a uniform shift d of the temperatures moves the mean winding
        # temperature by s d, s = (R_th1 + R_th2) mean_b(loss25_b f'(T_b)) (the DC gain times the
        # mean loss change), so the fixed point is one step of d = (mean change) / (1 - s) away
        s = (R1 + R2) * (loss25 * _loss_factor_slope(options, np.minimum(Tw_bins, 1e4))).mean(-1)
        shift = (new.mean(-1) - Tw_bins.mean(-1)) * np.where(s < 0.999, s / (1.0 - s), 0.0)
        new = new + shift[..., None]
        runaway |= ~np.isfinite(new).all(-1) | (new.max(-1) > 1000.0)
        new = np.where(runaway[..., None], Ta, new)
        # each candidate stops on its own change (its result does not depend on its neighbours)
        change = np.abs(new - Tw_bins).max(-1) if M else np.zeros(S)
        Tw_bins = np.where(active[..., None], new, Tw_bins)
        xs_h = np.where(active[..., None], new_h, xs_h)
        active &= ~(change < tol) & ~runaway
        if not active.any():
            break
    else:
        runaway |= active & (change > 1e-2)               # not settled: treat as runaway
    P = loss25 * options.loss_factor(np.minimum(Tw_bins, 1e4))
    Pm = P.mean(-1)
    housing = np.where(transient, Ta + xs_h.max(-1), Ta + R2 * Pm)
    w_max = np.where(runaway, np.inf, Tw_bins.max(-1))
    w_mean = np.where(runaway, np.inf, Tw_bins.mean(-1))
    return ThermalSteadyState(w_max, w_mean, np.where(runaway, np.inf, housing), Pm, it)


def _loss_factor_slope(options: SizingOptions, T):
    """d loss_factor / dT, 1/K."""
    dT = np.asarray(T, float) - REFERENCE_TEMPERATURE_C
    a, k = options.copper_coefficient, options.magnet_coefficient
    kf = 1.0 + k * dT
    return a / kf**2 - 2.0 * k * (1.0 + a * dT) / kf**3


def thermal_transient(loss25, period, R_th1, R_th2, tau_w, tau_m, options: SizingOptions,
                      n_cycles: int, *, substeps: int = 1):
    """Winding and housing temperatures from a cold start (ambient) over repeated cycles.

    A plain time-stepping of the same network for one candidate, with the loss evaluated at
    the current winding temperature at every step (used for the thermal figure, and in the
    tests as an independent check of :func:`periodic_thermal`).

    Parameters
    ----------
    loss25 : ndarray, shape (M,)
        Binned loss at 25 degC, W.
    R_th1, R_th2, tau_w, tau_m : float
    n_cycles : int
    substeps : int
        Steps per bin.

    Returns
    -------
    t : ndarray, shape (n_cycles * M * substeps + 1,)
        s.
    T_w, T_h : ndarray, same shape
        degC.
    """
    loss25 = np.asarray(loss25, float)
    M = len(loss25)
    h = period / M / substeps
    Ad, Bd = thermal_matrices(R_th1, R_th2, tau_w, tau_m, h)
    Ta = options.ambient_temperature_C
    n = n_cycles * M * substeps
    # the recursion in Python floats (the loss depends on the state, so it cannot be vectorised):
    # loss_factor(T) = (1 + a dT) / (1 + k dT)^2 written out, dT = T - 25 degC
    (a11, a12), (a21, a22) = Ad.tolist()
    b1, b2 = Bd.tolist()
    ca_, km = float(options.copper_coefficient), float(options.magnet_coefficient)
    dT0 = float(Ta) - REFERENCE_TEMPERATURE_C
    bins = [float(v) for v in loss25 for _ in range(substeps)]
    w, hs = [0.0] * (n + 1), [0.0] * (n + 1)
    x1 = x2 = 0.0
    k = 0
    for _ in range(n_cycles):
        for L in bins:
            dT = dT0 + x1
            P = L * ((1.0 + ca_ * dT) / (1.0 + km * dT) ** 2)
            x1, x2 = a11 * x1 + a12 * x2 + b1 * P, a21 * x1 + a22 * x2 + b2 * P
            k += 1
            w[k], hs[k] = x1, x2
    t = np.arange(n + 1) * h
    return t, Ta + np.array(w), Ta + np.array(hs)

"""The PD + feedforward loop predicted tick by tick from the linearised plant, and step figures.

:func:`predict_response` samples the plant's error dynamics linearised about the reference
(:func:`joint_linearisation`) exactly at every tick and runs the controller as the simulator runs
it (encoders, delay, differences, saturation); :func:`bandwidth_from_step` and
:func:`step_metrics` read bandwidth, overshoot and settling from a sampled response.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .plant import _continuous_plant, _zoh
from .target import DEFAULT_RATE_HZ


def linearisation_function(model):
    """casadi.Function psi, dpsi, ddpsi -> (JF (3x9), JPhi (9x9)) for the joint-space linearisation.

    JF = d tau / d(psi, dpsi, ddpsi) of the inverse dynamics, JPhi = d(theta, dtheta, ddtheta) /
    d(psi, dpsi, ddpsi); ``JF JPhi^-1 = [A_theta, A_omega, M_theta]`` are the derivatives of the
    joint torque with respect to the joint angles, rates and accelerations (:func:`joint_linearisation`).
    """
    import casadi as ca
    f = model.functions
    psi, dpsi, ddpsi = (ca.SX.sym(n, 3) for n in ("psi", "dpsi", "ddpsi"))
    x = ca.vertcat(psi, dpsi, ddpsi)
    tau = f["inverse_dynamics"](psi, dpsi, ddpsi)
    y = ca.vertcat(f["ik"](psi), f["joint_rates"](psi, dpsi), f["joint_accelerations"](psi, dpsi, ddpsi))
    return ca.Function("joint_linearisation", [psi, dpsi, ddpsi],
                       [ca.densify(ca.jacobian(tau, x)), ca.densify(ca.jacobian(y, x))],
                       ["psi", "dpsi", "ddpsi"], ["JF", "JPhi"])


_LINEARISATION = "_tuning_linearisation"


def linearisation_pending(model) -> list:
    """:func:`joint_linearisation`'s compiled Function for ``model``, still to compile: ``[(ident, build,
    install)]`` as :func:`shoulder_ctrl.simulation.cache.compile_pending` takes it, or [] when compiled."""
    if _LINEARISATION in model.__dict__:
        return []

    def install(fun):
        model.__dict__.setdefault(_LINEARISATION, (fun, {}))
    return [((id(model), _LINEARISATION), lambda: linearisation_function(model), install)]


def joint_linearisation(model, psi, dpsi, ddpsi):
    """A_theta, A_omega, M_theta, each (N, 3, 3): tau ~ tau* + A_theta de + A_omega de' + M_theta de''.

    The inverse dynamics linearised about a reference (psi, dpsi, ddpsi), each (N, 3), in the
    joint coordinates the controller acts on (e = theta - theta_ref).
    """
    entry = model.__dict__.get(_LINEARISATION)
    if entry is None:
        from ..codegen import compiled
        entry = model.__dict__[_LINEARISATION] = (compiled(linearisation_function(model)), {})
    fun, maps = entry
    n = len(psi)
    if n not in maps:
        if len(maps) > 16:
            maps.clear()
        maps[n] = fun.map(n).buffer()
    buf, evaluate = maps[n]
    # an (n, 3) C-ordered array is CasADi's column-major 3 x n input; each dense output sample
    # is column-major, so the (n, 9, r) buffers hold the transposed Jacobians
    ins = [np.ascontiguousarray(a, dtype=float) for a in (psi, dpsi, ddpsi)]
    JF_t, JPhi_t = np.empty((n, 9, 3)), np.empty((n, 9, 9))
    for i, a in enumerate(ins):
        buf.set_arg(i, memoryview(a))
    buf.set_res(0, memoryview(JF_t))
    buf.set_res(1, memoryview(JPhi_t))
    evaluate()
    JF, JPhi = JF_t.transpose(0, 2, 1), JPhi_t.transpose(0, 2, 1)
    D = np.linalg.solve(JPhi.transpose(0, 2, 1), JF.transpose(0, 2, 1)).transpose(0, 2, 1)
    return D[:, :, 0:3], D[:, :, 3:6], 0.5 * (D[:, :, 6:9] + D[:, :, 6:9].transpose(0, 2, 1))


@dataclass(frozen=True)
class LoopSettings:
    """The sampled loop as the simulator runs it (what :func:`predict_response` reproduces).

    Attributes
    ----------
    rate_hz : float
    delay_ticks : int
        Measurement delay, ticks.
    exact : bool
        Exact state (no delay, exact rates) instead of encoders.
    resolution : ndarray, shape (3,)
        Encoder resolution at the joint, rad (0: none).
    velocity_cutoff : float or None
        Hz.
    actuator_lag : float
        s.
    """

    rate_hz: float = DEFAULT_RATE_HZ
    delay_ticks: int = 0
    exact: bool = True
    resolution: tuple = (0.0, 0.0, 0.0)
    velocity_cutoff: float | None = None
    actuator_lag: float = 0.0


def _wrap(a):
    """Angles wrapped to (-pi, pi]: ``np.angle(np.exp(1j * a))`` without ``np.angle``'s Python wrapper."""
    z = np.exp(1j * a)
    return np.arctan2(z.imag, z.real)


def _quantiser(res):
    """theta -> the encoder reading of theta (rad, wrapped) for resolutions ``res`` (3,) (0: none)."""
    res = np.asarray(res, float)
    on = res > 0
    if not on.any():
        return _wrap
    div = np.where(on, res, 1.0)
    return lambda theta: _wrap(np.where(on, res * np.floor(theta / div + 0.5), theta))


def _quantise(theta, res):
    return _quantiser(res)(theta)


#: state magnitude (rad, rad/s) at which a predicted response counts as diverged (an unstable loop):
#: the prediction stops there, its error is inf from that tick on and ``diverged_at`` names the tick
DIVERGED = 1e9


def predict_response(plant_model, controller_model, reference, kp, kd, loop: LoopSettings, duration: float,
                     initial_offset=(0.0, 0.0, 0.0), max_torque=None) -> dict:
    """The PD + feedforward loop predicted by the linearised, sampled error dynamics.

    The plant's error dynamics about the reference, M_theta e'' + A_omega e' + A_theta e =
    tau - tau*(t) (:func:`joint_linearisation` of the *plant* model, tau* its inverse dynamics
    along the reference, averaged over each tick), are sampled exactly (zero-order hold) at every
    tick; the controller is run as the simulator runs it: tau = tau_ff + Kp (theta_ref - theta_m) +
    Kd (dtheta_ref - v) with tau_ff from the *controller's* model, encoder readings theta_m
    quantised and delayed, v the filtered backward difference, saturation at ``max_torque``.
    The smoothed Coulomb friction is not linearised (its slope at rest is far steeper than the
    friction the error's rates see): its torque at each tick's predicted joint rate is applied.
    kp, kd are (3,) (the diagonal law the simulator's PDFeedforward runs) or (3, 3) gain matrices
    of a coupled PD law (the LQR comparison, :func:`lqr_comparison`), applied as Kp @ error.

    Returns
    -------
    dict
        ``t`` (n,), ``e`` (n, 3) joint error theta - theta_ref (rad), ``tau`` (n, 3) commanded
        torque, ``saturated`` (n, 3) bool, ``psi`` (n, 3) predicted platform posture, ``diverged_at``
        the tick from which the response had diverged (|state| >= :data:`DIVERGED`; ``e`` inf and
        ``tau``, ``psi`` NaN from there) or None.
    """
    from ..simulation import sample_reference
    ts = 1.0 / loop.rate_hz
    n = int(round(duration / ts))
    t = np.arange(n + 1) * ts
    tm = t[:-1] + 0.5 * ts
    psi_r, dpsi_r, ddpsi_r = sample_reference(reference, t)
    psi_m, dpsi_m, ddpsi_m = sample_reference(reference, tm)
    pm = plant_model
    tau_a = pm.np.inverse_dynamics(psi_r, dpsi_r, ddpsi_r)
    tau_mid = pm.np.inverse_dynamics(psi_m, dpsi_m, ddpsi_m)
    tau_star = (tau_a[:-1] + 4 * tau_mid + tau_a[1:]) / 6.0          # tick averages (Simpson)
    tau_ff = controller_model.np.inverse_dynamics(psi_r[:-1], dpsi_r[:-1], ddpsi_r[:-1])
    theta_r = np.unwrap(pm.np.ik(psi_r), axis=0)
    dtheta_r = pm.np.joint_rates(psi_r, dpsi_r)
    A_th, A_om, M = joint_linearisation(pm, psi_r[:-1], dpsi_r[:-1], ddpsi_r[:-1])
    # the smoothed Coulomb friction c tanh(dtheta / s) is kept as the nonlinearity it is: its slope
    # c / s at the reference rate (largest at rest) would act as viscous damping far beyond the
    # smoothing band the error's rates leave at once, so it is taken out of A_omega and its actual
    # torque at each tick's joint rate is applied instead
    act = pm.mechanism.actuators
    c_fric = np.asarray(getattr(act, "coulomb_friction", np.zeros(3)), float) * np.ones(3)
    s_fric = float(getattr(act, "coulomb_smoothing", 1.0))
    coulomb = bool(np.any(c_fric > 0))
    if coulomb:
        # d/dx tanh(x) = sech(x)^2 = 4 z / (1 + z)^2 with z = exp(-2 |x|): no overflow where the reference
        # rate is many smoothing widths from rest (cosh(x)^2 overflows beyond |x| ~ 355), z just underflows to 0
        z = np.exp(-2.0 * np.abs(dtheta_r[:-1] / s_fric))
        slope = c_fric / s_fric * (4.0 * z / (1.0 + z) ** 2)                    # (n, 3)
        A_om = A_om - slope[:, :, None] * np.eye(3)
    lag = loop.actuator_lag
    Ac, Bc = _continuous_plant(M, A_om, A_th, lag)
    Ad, Bd = _zoh(Ac, Bc, ts)
    Bu, Bw = Bd[..., :3], Bd[..., 3:]
    w = np.zeros((n, 3))
    if lag > 0:                  # the lag delays the feed-forward: -T_a dtau*/dt at the joint
        w = -lag * np.gradient(tau_a, ts, axis=0)[:-1]
    # the initial state as the simulator sets it
    psi0 = psi_r[0] + np.asarray(initial_offset, float)
    theta0 = theta_r[0] + np.angle(np.exp(1j * (pm.np.ik(psi0) - theta_r[0])))
    dtheta0 = pm.np.joint_rates(psi0, dpsi_r[0])
    nx = Ad.shape[-1]
    x = np.zeros(nx)
    x[0:3], x[3:6] = theta0 - theta_r[0], dtheta0 - dtheta_r[0]
    kp, kd = np.asarray(kp, float), np.asarray(kd, float)
    kp, kd = (g if g.ndim == 2 else np.diag(np.broadcast_to(g, (3,))) for g in (kp, kd))   # (3,) or (3, 3)
    tmax = np.full(3, np.inf) if max_torque is None else np.asarray(max_torque, float)
    res = np.asarray(loop.resolution, float)
    d = 0 if loop.exact else int(loop.delay_ticks)
    alpha = 1.0 if loop.velocity_cutoff is None else 1.0 - math.exp(-2 * math.pi * loop.velocity_cutoff * ts)
    quantise = _quantiser(res)
    past = [quantise(theta0 - j * ts * dtheta0) for j in range(d + 1, 0, -1)]
    prev, buf, v = past[0], list(past[1:]), dtheta0.copy()
    e_out, tau_out, sat = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3), bool)
    # the loop below runs the same floating-point operations in the same order as the
    # simulator-like tick it stands for; only Python overhead is taken out of it (ufuncs
    # called directly, the reference's friction term per tick computed once for all ticks,
    # the zero lag input skipped)
    neg_tmax = -tmax
    tanh_ref = np.tanh(dtheta_r[:-1] / s_fric) if coulomb else None
    exact = loop.exact
    diverged = None
    for k in range(n):
        if k % 32 == 0 and not np.abs(x).max() < DIVERGED:    # an unstable loop: stop before it overflows
            diverged = k
            e_out[k:], tau_out[k:], sat[k:] = np.inf, np.nan, True
            break
        e, de = x[0:3], x[3:6]
        th_r, dth_r = theta_r[k], dtheta_r[k]
        if exact:
            theta_m, v = th_r + e, dth_r + de
        else:
            buf.append(quantise(th_r + e))
            theta_m = buf.pop(0)
            raw = _wrap(theta_m - prev) / ts
            prev = theta_m
            v = v + alpha * (raw - v)
        u = tau_ff[k] + kp @ _wrap(th_r - theta_m) + kd @ (dth_r - v)
        us = np.minimum(np.maximum(u, neg_tmax), tmax)
        sat[k] = np.abs(u) > tmax
        if k == 0 and lag > 0:   # the torque loop starts at the first command, as in the simulator
            x[6:9] = us - tau_star[0]
        e_out[k], tau_out[k] = e, u
        if coulomb:
            x = Ad[k] @ x + Bu[k] @ (us - tau_star[k] - c_fric * (np.tanh((dth_r + x[3:6]) / s_fric) - tanh_ref[k]))
        else:
            x = Ad[k] @ x + Bu[k] @ (us - tau_star[k] - 0.0)
        if lag > 0:
            x = x + Bw[k] @ w[k]
    K = pm.np.velocity_map(psi_r[:-1])
    with np.errstate(invalid="ignore"):       # the ticks after a divergence: inf error, NaN posture
        dpsi_err = np.linalg.solve(K, e_out[..., None])[..., 0]
    return {"t": t[:-1], "e": e_out, "tau": tau_out, "saturated": sat, "psi": psi_r[:-1] + dpsi_err,
            "psi_ref": psi_r[:-1], "diverged_at": diverged}


def bandwidth_from_step(t, y) -> float:
    """-3 dB bandwidth (Hz) of a sampled system from its unit-step response y (settled at the end).

    G(e^(j w T)) = sum_k (y_k - y_(k-1)) e^(-j w k T) with y_(-1) = 0: the frequency response
    measured from the response itself (no model), exact for a response that has settled.
    """
    from scipy.optimize import brentq
    y = np.asarray(y, float)
    if not np.isfinite(y).all():      # a diverged (unstable) response has no bandwidth
        return float("nan")
    ts = float(t[1] - t[0])
    dy = np.diff(np.concatenate([[0.0], y]))
    k = np.arange(len(y))
    G = lambda w: np.abs(np.exp(-1j * np.outer(np.atleast_1d(w), k) * ts) @ dy)
    g0 = float(G(0.0)[0])
    w = np.geomspace(1e-2, math.pi / ts, 800)
    mag = _grid_magnitude(w, dy, ts)
    below = np.nonzero(mag < g0 / math.sqrt(2))[0]
    if not below.size or below[0] == 0:
        return float("nan")
    i = below[0]
    return float(brentq(lambda x: G(x)[0] - g0 / math.sqrt(2), w[i - 1], w[i], xtol=1e-9)) / (2 * math.pi)


def _grid_magnitude(w, dy, ts, block: int = 64):
    """|sum_k dy_k e^(-j w k T)| on a grid w (n,) for dy (N,), in blocks of ``block`` samples.

    e^(-j w k T) = e^(-j w k0 T) e^(-j w (k - k0) T): the phases of one block are computed once
    and each block's sum is turned by its start's phase (n (block + N / block) exponentials
    instead of n N). Agrees with the direct sum to rounding (about 1e-13 relative); it only
    brackets the crossing, which :func:`bandwidth_from_step` then finds on the direct sum.
    """
    n_samples = len(dy)
    pad = -n_samples % block
    d = np.concatenate([dy, np.zeros(pad)]).reshape(-1, block)            # (blocks, block)
    inner = np.exp(-1j * np.outer(w, np.arange(block)) * ts)             # (n, block)
    start = np.exp(-1j * np.outer(w, np.arange(d.shape[0]) * block) * ts)  # (n, blocks)
    return np.abs(np.sum(start * (inner @ d.T), axis=1))


def step_metrics(t, e, e0: float) -> dict:
    """Overshoot (%) and 2 % settling time (s) of a recovery e(t) from e0 towards 0.

    As ``control.step_info`` on y = 1 - e / e0: overshoot = max(y - 1, 0) * 100, settling = the
    first sample after the last one with |e| > 0.02 |e0|.
    """
    e = np.asarray(e, float) / e0
    y = 1.0 - e
    out = np.nonzero(np.abs(e) > 0.02)[0]
    settle = float(t[out[-1] + 1]) if out.size and out[-1] + 1 < len(t) else (0.0 if not out.size else float("inf"))
    return {"overshoot_pct": float(max(y.max() - 1.0, 0.0) * 100), "settling_time": settle}

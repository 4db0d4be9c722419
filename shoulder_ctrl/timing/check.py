"""The fine re-check of a timed trajectory against the limits, and the re-timing rule.

Feasible means feasible everywhere
----------------------------------
toppra enforces the limits at grid points only. Every trajectory is re-sampled at the check
rate (default 1 kHz) *and* with at least 10 samples per grid interval, and evaluated with the
model's exact inverse dynamics. The violation is relative: max over samples and joints of
|value| / limit - 1. If it exceeds ``tolerance`` (default 0.1 %), the violated limits are
tightened (per joint and per kind, by the violation found) and the problem re-solved, until
the check holds; the extra duration is reported as ``retime_cost_s``.

:func:`check_trajectory` is the check; :func:`tightened_scale` is the rule by which the
planners tighten a violated limit before they re-solve.
"""

from __future__ import annotations

import weakref

import casadi as ca
import numpy as np

from ..batch import BatchFunction
from ..codegen import compiled
from ..trajectory import Trajectory
from .limits import Limits
from .result import CheckResult


class _JointQuantities:
    """dtheta, ddtheta, tau from (psi, dpsi, ddpsi) in one compiled, mapped call.

    Built directly from the model's ``joint_rates``, ``joint_accelerations`` and
    ``inverse_dynamics`` (friction included), not from the path coefficients, so the fine
    re-check is independent of the coefficient derivation.
    """

    def __init__(self, model):
        psi, dpsi, ddpsi = ca.SX.sym("psi", 3), ca.SX.sym("dpsi", 3), ca.SX.sym("ddpsi", 3)
        f = model.functions
        out = ca.vertcat(f["joint_rates"](psi, dpsi), f["joint_accelerations"](psi, dpsi, ddpsi),
                         f["inverse_dynamics"](psi, dpsi, ddpsi))
        self.fun = BatchFunction(compiled(ca.Function("timing_check", [psi, dpsi, ddpsi], [out], {"cse": True})))

    def __call__(self, psi, dpsi, ddpsi):
        out = self.fun(psi, dpsi, ddpsi)[0]
        return out[:, 0:3], out[:, 3:6], out[:, 6:9]


_CHECKS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def _joint_quantities(model, psi, dpsi, ddpsi):
    """dtheta, ddtheta, tau (each (N, 3)) with the exact model, one batched call."""
    fn = _CHECKS.get(model)
    if fn is None:
        fn = _CHECKS[model] = _JointQuantities(model)
    return fn(psi, dpsi, ddpsi)


# ======================================================================= fine re-check
def check_trajectory(model, traj: Trajectory, limits: Limits, *, rate: float = 1000.0,
                     per_interval: int = 10, knots=None) -> CheckResult:
    """Re-sample ``traj`` at ``rate`` Hz and ``per_interval`` samples per interval of ``knots``.

    Every sample is evaluated with the model's exact joint rates, accelerations and inverse
    dynamics (friction included); the torque rate and the joint jerk are the finite differences
    of the torque and of the joint accelerations between consecutive samples (samples closer
    than 1e-7 s merged), with the trajectory also sampled at 10 x ``rate`` and 1 us either side
    of every knot when either is limited. Ratios |value| / limit per kind; with a speed-torque envelope
    also "envelope": |tau| / (T (1 - |dtheta| / no_load_speed)), the torque over the torque the
    envelope allows at that speed (see :func:`envelope_ratio`).

    Parameters
    ----------
    knots : ndarray, shape (K + 1,), optional
        Times of the planner's grid points, s (default: the trajectory's ``t_knots`` if any).
    """
    t = [traj.time_grid(rate)]
    knots = getattr(traj, "t_knots", None) if knots is None else knots
    if knots is not None and len(knots) > 1:
        # per interval: per_interval samples from its start, plus its end approached from the
        # left (the planners' accelerations jump at grid points, so both one-sided limits count)
        frac = np.append(np.arange(per_interval) / per_interval, 1.0 - 1e-9)
        t.append((knots[:-1, None] + np.diff(knots)[:, None] * frac[None, :]).ravel())
    if np.isfinite(limits.max_torque_rate).any() or np.isfinite(limits.max_jerk).any():
        # rates are differences: sample 10x finer, and 1 us either side of every knot and end
        # (one-sided derivatives there, where a rate peaks at a boundary)
        edges = np.array([0.0, traj.duration]) if knots is None else np.asarray(knots, float)
        t += [traj.time_grid(10 * rate), np.clip(np.concatenate([edges - 1e-6, edges + 1e-6]), 0.0, traj.duration)]
    t = np.unique(np.concatenate(t))
    psi, dpsi, ddpsi = traj.sample(t)
    dth, ddth, tau = _joint_quantities(model, psi, dpsi, ddpsi)
    keep = np.concatenate([[True], np.diff(t) > 1e-7])
    dt = np.diff(t[keep])[:, None]
    tau_rate, jerk = np.abs(np.diff(tau[keep], axis=0) / dt), np.abs(np.diff(ddth[keep], axis=0) / dt)
    dth, ddth, tau = np.abs(dth), np.abs(ddth), np.abs(tau)
    r = {"torque": tau / limits.max_torque, "speed": dth / limits.max_speed,
         "acceleration": ddth / limits.max_acceleration}
    for name, value, lim in (("torque_rate", tau_rate, limits.max_torque_rate), ("jerk", jerk, limits.max_jerk)):
        if np.isfinite(lim).any():
            r[name] = value / lim
    if limits.has_envelope:
        r["envelope"] = envelope_ratio(limits, tau, dth)
    ratios = {k: v.max(axis=0) for k, v in r.items()}
    kind = max(ratios, key=lambda k: ratios[k].max())
    j = int(np.argmax(ratios[kind]))
    t_of = t[keep][1:] if kind in ("torque_rate", "jerk") else t
    worst = {"kind": kind, "joint": j + 1, "t": float(t_of[int(np.argmax(r[kind][:, j]))]),
             "ratio": float(ratios[kind][j])}
    viol = max(0.0, max(float(v.max()) for v in ratios.values()) - 1.0)
    return CheckResult(viol, ratios, worst, len(t), tau.max(axis=0), dth.max(axis=0), ddth.max(axis=0),
                       tau_rate.max(axis=0), jerk.max(axis=0))


# ======================================================================= the drive's view
#: interpolations a drive may apply between the exported samples (see :func:`interpolation_check`)
INTERPOLATIONS = ("linear_effort", "quintic")


def quintic_segments(h, p, v, a):
    """Coefficients of the quintic Hermite polynomial of each segment, lowest degree first.

    On segment k (length ``h[k]``) the polynomial q(u) = sum_i c[i, k] u^i, u in [0, h[k]],
    matches position, velocity and acceleration at both ends: q(0) = p[k], q'(0) = v[k],
    q''(0) = a[k], q(h) = p[k + 1], q'(h) = v[k + 1], q''(h) = a[k + 1] (what ROS 2's
    joint_trajectory_controller interpolates when a point has all three).

    Parameters
    ----------
    h : ndarray, shape (K,)
        Segment lengths, s (> 0).
    p, v, a : ndarray, shape (K + 1, n)
        Values and first and second time derivatives at the samples.

    Returns
    -------
    ndarray, shape (6, K, n)
    """
    h = np.asarray(h, float)[:, None]
    p, v, a = (np.asarray(x, float) for x in (p, v, a))
    p0, v0, a0, p1, v1, a1 = p[:-1], v[:-1], a[:-1], p[1:], v[1:], a[1:]
    dp = p1 - p0 - v0 * h - 0.5 * a0 * h**2
    dv = v1 - v0 - a0 * h
    da = a1 - a0
    c3 = (10 * dp - 4 * dv * h + 0.5 * da * h**2) / h**3
    c4 = (-15 * dp + 7 * dv * h - da * h**2) / h**4
    c5 = (6 * dp - 3 * dv * h + 0.5 * da * h**2) / h**5
    return np.stack([p0, v0, 0.5 * a0, c3, c4, c5])


def _poly_derivatives(c, u):
    """Value and first three derivatives of polynomials ``c`` (6, K, n) at local times ``u``
    (K, m): each of shape (K, m, n)."""
    out = []
    for d in range(4):
        acc = np.zeros((c.shape[1], u.shape[1], c.shape[2]))
        for i in range(5, d - 1, -1):            # Horner on the d-th derivative's coefficients
            coef = c[i] * float(np.prod(np.arange(i - d + 1, i + 1)))
            acc = acc * u[:, :, None] + coef[:, None, :]
        out.append(acc)
    return out


def _wrap_sx(x):
    return ca.atan2(ca.sin(x), ca.cos(x))


class _JointSpaceTorque:
    """tau and dtau/dt from a joint-space state (theta, dtheta, ddtheta, dddtheta), one compiled,
    mapped call.

    psi by two Newton steps on ik(psi) = theta from a guess (the planned posture at that time,
    within ~1e-9 rad of the answer); dpsi = K^-1 dtheta; ddpsi = K^-1 (ddtheta - ddtheta(psi, dpsi, 0));
    the jerk likewise through the time derivative of ``joint_accelerations``; tau from
    ``inverse_dynamics`` and dtau/dt as its directional derivative along (dpsi, ddpsi, dddpsi).
    Also the FK residual max |wrap(ik(psi) - theta)|, rad.
    """

    def __init__(self, model):
        f = model.functions
        P, D, A, J = (ca.SX.sym(n, 3) for n in ("P", "D", "A", "J"))
        x, z = ca.vertcat(P, D, A), ca.SX.zeros(3)
        jdot = ca.Function("jdot", [P, D, A], [ca.jtimes(f["joint_accelerations"](P, D, A), x, ca.vertcat(D, A, z))])
        taudot = ca.Function("taudot", [P, D, A, J], [ca.jtimes(f["inverse_dynamics"](P, D, A), x, ca.vertcat(D, A, J))])
        guess, th, dth, ddth, dddth = (ca.SX.sym(n, 3) for n in ("guess", "theta", "dtheta", "ddtheta", "dddtheta"))
        psi = guess
        for _ in range(2):
            psi = psi - ca.solve(f["velocity_map"](psi), _wrap_sx(f["ik"](psi) - th))
        K = f["velocity_map"](psi)
        dpsi = ca.solve(K, dth)
        ddpsi = ca.solve(K, ddth - f["joint_accelerations"](psi, dpsi, z))
        dddpsi = ca.solve(K, dddth - jdot(psi, dpsi, ddpsi))
        out = ca.vertcat(f["inverse_dynamics"](psi, dpsi, ddpsi), taudot(psi, dpsi, ddpsi, dddpsi),
                         ca.mmax(ca.fabs(_wrap_sx(f["ik"](psi) - th))))
        self.fun = BatchFunction(compiled(ca.Function("drive_interpolation", [guess, th, dth, ddth, dddth], [out],
                                                      {"cse": True})))

    def __call__(self, guess, theta, dtheta, ddtheta, dddtheta):
        out = self.fun(guess, theta, dtheta, ddtheta, dddtheta)[0]
        return out[:, 0:3], out[:, 3:6], out[:, 6]


_DRIVE: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def interpolation_check(model, traj: Trajectory, limits: Limits, *, rate: float = 1000.0,
                        per_segment: int = 8) -> dict:
    """The worst use of each limit when a drive interpolates the samples exported at ``rate`` Hz.

    The samples are those the trajectory files hold (:meth:`Trajectory.evaluate` at
    :meth:`Trajectory.time_grid`: t = k / rate and the end T). Two interpolations:

    * ``"linear_effort"``: the torque (``effort``) linear between samples: its extremes are
      the samples' and its rate |tau_{k+1} - tau_k| / h_k on each segment (with a speed-torque
      envelope also its ratio at the samples);
    * ``"quintic"``: joint positions, velocities and accelerations interpolated by the quintic
      Hermite polynomial of each segment (:func:`quintic_segments`, as ROS 2's
      joint_trajectory_controller does); the torque is the inverse dynamics the interpolated
      motion needs (psi by Newton FK), and its rate the exact time derivative, evaluated at
      ``per_segment`` + 1 points of each segment (both ends of its own polynomial included).

    Parameters
    ----------
    model : ShoulderModel
    traj : Trajectory
    limits : Limits
        The limits whose use is measured (|value| / limit; 0 where a limit is infinite).
    rate : float
        Export rate, Hz.
    per_segment : int
        Evaluation intervals per segment (quintic).

    Returns
    -------
    dict
        ``rate_hz``, ``n_samples``; per interpolation a dict of ratios per kind (each a list of
        3, max over the segments of |value| / limit): "torque" and "torque_rate" (linear effort),
        plus "speed", "acceleration" and "jerk" (quintic), and "envelope" when there is one; the
        kinds with an infinite limit on every joint are left out; ``worst``: per interpolation
        {"kind", "joint" (1-based), "ratio"}; ``fk_residual_rad``: the Newton FK's largest
        residual on the quintic (quality of the evaluation).
    """
    smp = traj.evaluate(model, rate=rate)
    h = np.diff(smp.t)
    lim = {"torque": limits.max_torque, "torque_rate": limits.max_torque_rate, "speed": limits.max_speed,
           "acceleration": limits.max_acceleration, "jerk": limits.max_jerk}
    limited = {k: np.asarray(v, float) for k, v in lim.items() if np.isfinite(np.asarray(v, float)).any()}

    def ratios(values: dict) -> dict:
        return {k: (np.max(np.abs(v).reshape(-1, 3), axis=0) / limited[k]).tolist()
                for k, v in values.items() if k in limited}

    linear = ratios({"torque": smp.tau_ff, "torque_rate": np.diff(smp.tau_ff, axis=0) / h[:, None]})
    if limits.has_envelope:              # at the samples (the speed between them is the positions')
        linear["envelope"] = np.max(envelope_ratio(limits, smp.tau_ff, smp.dtheta), axis=0).tolist()
    # positions unwrapped (a joint crossing +-pi is continuous for the drive), the FK wraps again
    c = quintic_segments(h, np.unwrap(smp.theta, axis=0), smp.dtheta, smp.ddtheta)
    u = h[:, None] * (np.arange(per_segment + 1) / per_segment)[None, :]
    th, dth, ddth, dddth = (x.reshape(-1, 3) for x in _poly_derivatives(c, u))
    tq = (smp.t[:-1, None] + u).reshape(-1)
    fn = _DRIVE.get(model)
    if fn is None:
        fn = _DRIVE[model] = _JointSpaceTorque(model)
    tau, dtau, resid = fn(traj.sample(tq)[0], th, dth, ddth, dddth)
    quintic = ratios({"torque": tau, "torque_rate": dtau, "speed": dth, "acceleration": ddth, "jerk": dddth})
    if limits.has_envelope:
        quintic["envelope"] = np.max(envelope_ratio(limits, tau, dth), axis=0).tolist()
    out = {"rate_hz": float(rate), "n_samples": int(len(smp.t)), "linear_effort": linear, "quintic": quintic,
           "fk_residual_rad": float(np.max(resid)) if len(resid) else 0.0, "worst": {}}
    for name in INTERPOLATIONS:
        r = out[name]
        kind = max(r, key=lambda k: max(r[k]))
        out["worst"][name] = {"kind": kind, "joint": int(np.argmax(r[kind])) + 1, "ratio": float(max(r[kind]))}
    return out


def envelope_ratio(limits: Limits, tau, dtheta) -> np.ndarray:
    """|tau| over the torque the speed-torque envelope allows at |dtheta|, shape (N, 3).

    T (1 - |dtheta| / no_load_speed) per joint (0 for joints without an envelope; np.inf where
    |dtheta| >= no_load_speed and tau != 0, the envelope allowing no torque there). The ratio is
    relative to the torque available *at that speed*, so 1.001 is a 0.1 % excess of that
    limit, the same rule as for the fixed limits.

    Parameters
    ----------
    tau, dtheta : ndarray, shape (N, 3)
        Joint torques (N*m) and rates (rad/s).
    """
    tau, dth = np.abs(np.atleast_2d(tau)), np.abs(np.atleast_2d(dtheta))
    active = np.isfinite(limits.no_load_speed)
    w0 = np.where(active, limits.no_load_speed, 1.0)
    avail = limits.envelope_torque * (1.0 - dth / w0)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(avail > 0, tau / np.where(avail > 0, avail, 1.0), np.where(tau > 0, np.inf, 0.0))
    return np.where(active, ratio, 0.0)



def tightened_scale(scale, ratio, kind: str, tolerance: float) -> np.ndarray:
    """The factors of one kind of limit after a fine re-check, for the next solve.

    Each joint whose ratio exceeds 1 + ``tolerance`` has its factor divided by that ratio (and
    by a further 1 - tolerance / 4 margin); the other joints keep theirs.

    Parameters
    ----------
    scale : ndarray, shape (3,)
        Current factors on the nominal limit, per joint.
    ratio : ndarray, shape (3,)
        max |value| / limit per joint from :class:`CheckResult.ratios`.
    kind : str
        "torque", "speed", "acceleration" or "envelope"; an envelope ratio (np.inf where
        |dtheta| >= no_load_speed) tightens by half at most.
    tolerance : float
        Relative violation accepted by the re-check.

    Returns
    -------
    ndarray, shape (3,)
    """
    over = ratio > 1 + tolerance
    if kind == "envelope":        # inf where |dtheta| >= no_load_speed: tighten by half at most
        ratio = np.minimum(ratio, 2.0)
    tightened = scale / np.where(over, ratio, 1.0) * (1 - 0.25 * tolerance)
    return np.where(over, tightened, scale)

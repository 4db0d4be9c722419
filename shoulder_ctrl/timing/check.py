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

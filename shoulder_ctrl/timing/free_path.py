"""Free minimum-time point-to-point motion (the path is not fixed): :func:`collocation`,
a multiple-shooting transcription in CasADi solved by IPOPT, warm-started by :func:`topp`."""

from __future__ import annotations

import time
import weakref

import casadi as ca
import numpy as np

from ..errors import InputError, SolverError
from ..paths import Path, point_to_point, problem_path
from .check import check_trajectory, tightened_scale
from .limits import Limits
from .options import DEFAULTS
from .path_dynamics import model_for
from .reachability import topp
from .result import TimingResult


class _CollocationNLP:
    """The free minimum-time point-to-point NLP of one model and interval count, built once.

    Multiple shooting with exact integration of a piecewise-constant ddpsi (so psi(t) is a
    piecewise quadratic, evaluated exactly afterwards): for k = 0..N-1, with h = T / N,
    psi_{k+1} = psi_k + h dpsi_k + h^2/2 ddpsi_k, dpsi_{k+1} = dpsi_k + h ddpsi_k. The torque
    is the inverse dynamics (no mass-matrix inverse) at the start of every interval,
    ID(psi_k, dpsi_k, ddpsi_k), and at the end of the last one, boxed by max_torque; the joint
    rates at the nodes are boxed by max_speed (between nodes the fine re-check decides).
    Objective T, or T + w sum_k h |dtau/dt|^2 (torque-rate regularisation, w > 0; a separate
    NLP, since the term's exact Hessian is costly). Parameters: start, goal, boundary rates,
    w; limits are constraint bounds. Built directly in SX (the model's SX
    Functions are inlined), so IPOPT gets the exact, sparse Hessian of the Lagrangian.
    With ``envelope``, the speed-torque envelope |tau| + c |dtheta| <= T at the nodes (c = T / w0,
    3 more parameters) as the rows tau + c dtheta and tau - c dtheta, each boxed by +-T (the four
    facets of the diamond |tau| + c |dtheta| <= T; +-inf bounds on joints without an envelope).
    """

    def __init__(self, model, n: int, regularised: bool = False, envelope: bool = False):
        self.n = n
        self.envelope = envelope
        f = model.functions
        ID, JR = f["inverse_dynamics"], f["joint_rates"]
        T = ca.SX.sym("T")
        X = ca.SX.sym("X", 6, n + 1)              # [psi; dpsi] at the nodes
        U = ca.SX.sym("U", 3, n)                  # ddpsi on the intervals
        P = ca.SX.sym("P", 12 + 1 + (3 if envelope else 0))   # start, dpsi0, goal, dpsi1, w[, c]
        h = T / n
        psi, dpsi = X[:3, :], X[3:, :]
        defect = ca.vertcat(psi[:, 1:] - (psi[:, :-1] + h * dpsi[:, :-1] + 0.5 * h**2 * U),
                            dpsi[:, 1:] - (dpsi[:, :-1] + h * U))
        tau = ca.horzcat(ID(psi[:, :-1], dpsi[:, :-1], U), ID(psi[:, -1], dpsi[:, -1], U[:, -1]))
        rates = JR(psi, dpsi)
        g = [ca.vec(defect), X[:, 0] - P[0:6], X[:, -1] - P[6:12]]
        g_tau = ca.vec(tau)
        g_rate = ca.vec(rates)
        g_env = []
        if envelope:
            cr = ca.repmat(P[13:16], 1, n + 1) * rates
            g_env = [ca.vec(tau + cr), ca.vec(tau - cr)]
        J = T + P[12] * ca.sumsqr(tau[:, 1:n] - tau[:, :n - 1]) / h if regularised else T
        x = ca.vertcat(T, ca.vec(X), ca.vec(U))
        self.n_eq = 6 * n + 12
        self.n_tau = 3 * (n + 1)
        self.n_rate = 3 * (n + 1)
        nlp = {"x": x, "p": P, "f": J, "g": ca.vertcat(*g, g_tau, g_rate, *g_env)}
        opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
                "ipopt.tol": 1e-8, "ipopt.max_iter": 500}
        self.solver = ca.nlpsol("min_time_p2p", "ipopt", nlp, opts)

    def bounds(self, max_torque, max_speed, envelope_torque=None):
        """Constraint bounds; ``envelope_torque`` (3,) N*m (np.inf: none) for an envelope NLP."""
        m = self.n + 1
        ub = [np.zeros(self.n_eq), np.tile(max_torque, m), np.tile(max_speed, m)]
        if self.envelope:
            ub += [np.tile(envelope_torque, 2 * m)]
        ub = np.concatenate(ub)
        lb = -ub
        lb[:self.n_eq] = 0.0
        return lb, ub


_NLPS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def _collocation_nlp(model, n, regularised, envelope=False):
    per_model = _NLPS.setdefault(model, {})
    key = (n, regularised) if not envelope else (n, regularised, "envelope")
    if key not in per_model:
        per_model[key] = _CollocationNLP(model, n, regularised, envelope)
    return per_model[key]


def _collocation_trajectory(T, X, U):
    from scipy.interpolate import PPoly
    from ..trajectory import PolyTrajectory
    n = U.shape[1]
    h = T / n
    c = np.stack([0.5 * U.T, X[3:, :-1].T, X[:3, :-1].T])        # (3, n, 3)
    return PolyTrajectory(PPoly(c, np.linspace(0.0, T, n + 1)), "collocation")


def collocation(problem, path: Path | None = None, *, collocation_intervals: int = DEFAULTS["collocation_intervals"],
                torque_rate_weight: float = DEFAULTS["torque_rate_weight"], limits: Limits | None = None,
                check_rate: float = DEFAULTS["check_rate"], tolerance: float = DEFAULTS["tolerance"],
                max_retime: int = DEFAULTS["max_retime"], warm_start: TimingResult | None = None,
                **_ignored) -> TimingResult:
    """Free minimum-time point-to-point motion (the path is not fixed), CasADi + IPOPT.

    From the path's start to its goal with its ``start_velocity`` / ``goal_velocity`` (rest by
    default). See :class:`_CollocationNLP` for the transcription. Warm start: the TOPP timing
    of the geodesic between the two postures (or ``warm_start``), sampled on the N + 1 nodes.
    The result is re-checked at the check rate and between nodes; if the check fails the
    limits are tightened and the NLP re-solved (``retime_cost_s`` reports the cost).
    ``torque_rate_weight`` w > 0 adds w * sum h |d(tau/tau_max)/dt|^2 to the duration, which
    removes bang-bang chatter at a small cost in duration (``details["duration_cost_s"]`` is not
    computed here: compare with a w = 0 solve).
    Friction enters through the inverse dynamics; Coulomb friction is the model's tanh smoothing.
    """
    t0 = time.perf_counter()
    model = model_for(problem)
    path = path or problem_path(problem)
    limits = limits or Limits.from_actuators(problem.mechanism.actuators)
    if np.isfinite(limits.max_acceleration).any():
        raise InputError("collocation: joint acceleration limits are not supported by this planner "
                         "(use method='topp' or 'ruckig')")
    start, goal = np.asarray(path.start), np.asarray(path.goal)
    v0, v1 = np.asarray(path.start_velocity, float), np.asarray(path.goal_velocity, float)
    geo = path if path.kind == "point_to_point" else point_to_point(start, goal, v0, v1)
    n = int(collocation_intervals)
    if n < 4:
        raise InputError(f"collocation_intervals = {n}: must be >= 4")
    warm = warm_start or topp(problem, geo, limits=limits, check_rate=check_rate, tolerance=tolerance)
    T0 = warm.duration_s
    tg = np.linspace(0.0, T0, n + 1)
    psi, dpsi, ddpsi = warm.trajectory.sample(tg)
    X0 = np.vstack([psi.T, dpsi.T])
    U0 = ddpsi[:-1].T
    if torque_rate_weight < 0:
        raise InputError(f"torque_rate_weight = {torque_rate_weight:g}: must be >= 0")
    env = limits.has_envelope
    nlp = _collocation_nlp(model, n, torque_rate_weight > 0, env)
    t_build = time.perf_counter() - t0
    scale = np.ones(3), np.ones(3), np.ones(3)
    w0 = limits.no_load_speed
    nominal, history, solve_times = None, [], []
    x0 = np.concatenate([[T0], X0.ravel(order="F"), U0.ravel(order="F")])
    lbx = np.full(len(x0), -np.inf)
    lbx[0] = 1e-3
    for it in range(max_retime + 1):
        p = np.concatenate([start, v0, goal, v1, [torque_rate_weight]])
        env_T = None
        if env:
            Te = limits.envelope_torque * scale[2]
            env_T = np.where(np.isfinite(w0), Te, np.inf)
            p = np.concatenate([p, np.where(np.isfinite(w0), Te / np.where(np.isfinite(w0), w0, 1.0), 0.0)])
        lbg, ubg = nlp.bounds(limits.max_torque * scale[0], limits.max_speed * scale[1], env_T)
        ts = time.perf_counter()
        sol = nlp.solver(x0=x0, p=p, lbx=lbx, lbg=lbg, ubg=ubg)
        solve_times.append(time.perf_counter() - ts)
        stats = nlp.solver.stats()
        if not stats.get("success", False):
            raise SolverError(f"collocation: IPOPT failed ({stats.get('return_status')}) with N = {n} intervals",
                              status=str(stats.get("return_status")))
        xs = np.asarray(sol["x"]).ravel()
        T = float(xs[0])
        X = xs[1:1 + 6 * (n + 1)].reshape((6, n + 1), order="F")
        U = xs[1 + 6 * (n + 1):].reshape((3, n), order="F")
        traj = _collocation_trajectory(T, X, U)
        chk = check_trajectory(model, traj, limits, rate=check_rate, knots=traj.ppoly.x)
        nominal = T if nominal is None else nominal
        history.append({"duration_s": T, "violation": chk.max_violation, "worst": chk.worst,
                        "ipopt_iterations": stats.get("iter_count"), "solve_s": solve_times[-1]})
        if chk.max_violation <= tolerance:
            break
        x0 = xs
        for idx, kind in ((0, "torque"), (1, "speed")) + (((2, "envelope"),) if env else ()):
            scale[idx][:] = tightened_scale(scale[idx], chk.ratios[kind], kind, tolerance)
    ok = chk.max_violation <= tolerance
    msg = (f"free minimum-time point-to-point: {traj.duration:.4f} s with N = {n} intervals "
           f"(TOPP on the geodesic: {T0:.4f} s); IPOPT {solve_times[0]:.3f} s (first solve); fine re-check "
           f"max violation {100 * chk.max_violation:.3g} %")
    if it:
        msg += f"; re-solved {it} time(s), cost {traj.duration - nominal:.4g} s"
    if not ok:
        msg = "FAILED: " + msg
    return TimingResult(ok, msg, "collocation", traj.duration, traj, chk.max_violation, chk.max_abs_torque,
                        chk.max_abs_joint_rate, limits, time.perf_counter() - t0, nominal,
                        traj.duration - nominal, it,
                        {"intervals": n, "ipopt_solve_s": solve_times, "build_s": t_build,
                         "geodesic_topp_duration_s": T0, "torque_rate_weight": torque_rate_weight,
                         "history": history, "worst": chk.worst})


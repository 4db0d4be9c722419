"""Free minimum-time point-to-point motion (the path is not fixed): :func:`collocation`,
a multiple-shooting transcription in CasADi solved by IPOPT, warm-started by :func:`topp`."""

from __future__ import annotations

import time
import weakref

import casadi as ca
import numpy as np

from .. import interrupts
from ..errors import InfeasibleError, InputError, SolverError
from ..paths import Path, point_to_point, problem_path
from .check import check_trajectory, tightened_scale
from .convex import convex_topp
from .limits import Limits
from .node_nlp import Block, NodeNLP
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
    NLP). Parameters: start, goal, boundary rates, w (and 1 / N last); limits are constraint
    bounds. With ``envelope``, the speed-torque envelope |tau| + c |dtheta| <= T at the nodes
    (c = T / w0, 3 more parameters) as the rows tau + c dtheta and tau - c dtheta, each boxed by
    +-T (the four facets of the diamond |tau| + c |dtheta| <= T; +-inf bounds on joints without
    an envelope).

    Variables x = [T, vec(X) (6, N + 1) of [psi; dpsi] at the nodes, vec(U) (3, N) of ddpsi];
    constraints g = [vec(defects) (6, N), X_0 - start state, X_N - goal state, vec(tau)
    (3, N + 1), vec(rates) (3, N + 1)[, vec(tau + c rates), vec(tau - c rates)]]. The NLP is
    assembled by :class:`~.node_nlp.NodeNLP` from compiled per-node blocks (the defects of an
    interval, the torques and rates of a node, the boundary conditions with the objective T, and with w > 0 the torque-rate
    term of two neighbouring intervals), so IPOPT gets the exact, sparse Hessian of the
    Lagrangian without one expanded expression graph of the whole grid.
    """

    def __init__(self, model, n: int, regularised: bool = False, envelope: bool = False):
        self.n = n
        self.envelope = envelope
        f = model.functions
        ID, JR = f["inverse_dynamics"], f["joint_rates"]
        n_p = 12 + 1 + (3 if envelope else 0) + 1       # start, dpsi0, goal, dpsi1, w[, c], 1 / N
        P = ca.SX.sym("P", n_p)
        self.n_eq = 6 * n + 12
        self.n_tau = 3 * (n + 1)
        self.n_rate = 3 * (n + 1)
        m = n + 1
        iu = 1 + 6 * m                                   # first index of U in x
        xi = lambda k: 1 + 6 * k + np.arange(6)          # noqa: E731  indices of X[:, k]
        ui = lambda k: iu + 3 * k + np.arange(3)         # noqa: E731  indices of U[:, k]

        def node_rows(k):                                # g rows of tau, rates[, envelope] at node k
            r = [self.n_eq + 3 * k, self.n_eq + self.n_tau + 3 * k]
            if envelope:
                base = self.n_eq + self.n_tau + self.n_rate
                r += [base + 3 * k, base + 3 * m + 3 * k]
            return np.concatenate([q + np.arange(3) for q in r])

        def node_g(x, u):                                # tau, rates[, tau +- c rates] of one node
            tau, rate = ID(x[:3], x[3:], u), JR(x[:3], x[3:])
            return [tau, rate] + ([tau + P[13:16] * rate, tau - P[13:16] * rate] if envelope else [])

        T = ca.SX.sym("T")
        xk, uk, xk1, uk1 = ca.SX.sym("xk", 6), ca.SX.sym("uk", 3), ca.SX.sym("xk1", 6), ca.SX.sym("uk1", 3)
        h = T * P[-1]
        defect = ca.vertcat(xk1[:3] - (xk[:3] + h * xk[3:] + 0.5 * h**2 * uk), xk1[3:] - (xk[3:] + h * uk))
        zero = ca.SX(0)
        interval = ca.Function("p2p_defect", [ca.vertcat(T, xk, uk, xk1), P], [zero, defect])
        node = ca.Function("p2p_node", [ca.vertcat(xk, uk), P], [zero, ca.vertcat(*node_g(xk, uk))])
        x0, xn = ca.SX.sym("x0", 6), ca.SX.sym("xn", 6)
        ends = ca.Function("p2p_ends", [ca.vertcat(T, x0, xn), P], [T, ca.vertcat(x0 - P[0:6], xn - P[6:12])])
        ks = np.arange(n)
        blocks = [   # node n (the end of the last interval) takes the last interval's ddpsi
            Block(interval, np.array([np.concatenate([[0], xi(k), ui(k), xi(k + 1)]) for k in ks]),
                  np.array([6 * k + np.arange(6) for k in ks])),
            Block(node, np.array([np.concatenate([xi(k), ui(min(k, n - 1))]) for k in range(m)]),
                  np.array([node_rows(k) for k in range(m)])),
            Block(ends, np.concatenate([[0], xi(0), xi(n)])[None, :], (6 * n + np.arange(12))[None, :]),
        ]
        if regularised:
            dtau = ID(xk1[:3], xk1[3:], uk1) - ID(xk[:3], xk[3:], uk)
            pair = ca.Function("p2p_torque_rate", [ca.vertcat(T, xk, uk, xk1, uk1), P],
                               [P[12] * ca.sumsqr(dtau) / h, ca.SX(0, 1)])
            kp = np.arange(n - 1)
            blocks.append(Block(pair, np.array([np.concatenate([[0], xi(k), ui(k), xi(k + 1), ui(k + 1)])
                                                for k in kp]), np.zeros((n - 1, 0), int)))
        n_g = self.n_eq + self.n_tau + self.n_rate + (2 * 3 * m if envelope else 0)
        built = NodeNLP(blocks, 1 + 6 * m + 3 * n, n_g, n_p)
        opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
                "ipopt.tol": 1e-8, "ipopt.max_iter": 500, **built.options}
        self.solver = interrupts.nlpsol("min_time_p2p", "ipopt", built.nlp, opts)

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
    default). Only the two ends of ``path`` count: the motion between them is free, so a
    waypoint path's intermediate waypoints are *not* visited (the message says so; use
    :func:`topp` to time the path itself). See :class:`_CollocationNLP` for the transcription. Warm start: the TOPP timing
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
    if np.abs(goal - start).max() <= 1e-9 * (1.0 + np.abs(start).max()) and not (v0.any() or v1.any()):
        # a closed loop (or a posture held): the free motion from start to goal at rest is no motion
        raise InputError(
            f"collocation times a free motion from the path's start to its goal; this path starts and ends at "
            f"the same posture psi = ({start[0]:.4f}, {start[1]:.4f}, {start[2]:.4f}) rad at rest, so there is "
            "nothing to time that way: use method 'topp' or 'smooth' to time the path itself")
    geo = path if path.kind == "point_to_point" else point_to_point(start, goal, v0, v1)
    n = int(collocation_intervals)
    if n < 4:
        raise InputError(f"collocation_intervals = {n}: must be >= 4")
    warm_note = ""
    if warm_start is None:
        try:
            warm_start = topp(problem, geo, limits=limits, check_rate=check_rate, tolerance=tolerance)
        except InfeasibleError as exc:
            # toppra's seidel LPs can fail on a short, fast geodesic (coefficients a ~ 1e-4 N*m s^2:
            # shoulder_waypoints.toml's start -> goal) although a timing exists: the CasADi
            # transcription of the same geodesic is the warm start then
            warm_start = convex_topp(problem, geo, limits=limits, check_rate=check_rate, tolerance=tolerance)
            if not np.isfinite(warm_start.duration_s):
                raise exc
            warm_note = (f" (warm start: the CasADi transcription of the geodesic, {warm_start.duration_s:.4g} s, "
                         f"which shows a timing exists where toppra found none: {exc})")
    warm = warm_start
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
        p = np.append(p, 1.0 / n)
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
           f"(the geodesic by {warm.method}: {T0:.4f} s); IPOPT {solve_times[0]:.3f} s (first solve); fine re-check "
           f"max violation {100 * chk.max_violation:.3g} %")
    if it:
        msg += f"; re-solved {it} time(s), cost {traj.duration - nominal:.4g} s"
    if path.kind != "point_to_point":
        msg += (f"; the path is free: only the [path]'s start and goal are kept, its "
                f"{path.kind} geometry (e.g. intermediate waypoints) is not followed (use 'topp' to time it)")
    msg += warm_note
    if not ok:
        msg = "FAILED: " + msg
    return TimingResult(ok, msg, "collocation", traj.duration, traj, chk.max_violation, chk.max_abs_torque,
                        chk.max_abs_joint_rate, limits, time.perf_counter() - t0, nominal,
                        traj.duration - nominal, it,
                        {"intervals": n, "ipopt_solve_s": solve_times, "build_s": t_build,
                         "geodesic_topp_duration_s": T0, "torque_rate_weight": torque_rate_weight,
                         "history": history, "worst": chk.worst})


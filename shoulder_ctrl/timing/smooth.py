"""Time-optimal timing along the path under torque headroom, torque-rate and jerk limits:
:func:`smooth_topp` (``method = "smooth"``).

Why this method
---------------
The torque-only optimum (:func:`~shoulder_ctrl.timing.topp`) is bang-bang: sddot is piecewise
constant, so the feed-forward torque steps at grid points. A drive needs a bounded torque rate,
and the loop needs headroom. Third-order limits break TOPP's two-pass reachability (Pham & Pham
2017 need heuristics). The Verscheure transcription over s (b = sdot^2, piecewise-linear
sddot(s)) was tried first and rejected: from rest with zero acceleration s grows like t^3, so
sdot ~ s^(2/3) and sddot ~ s^(1/3) are not representable on an s grid, the trapezoid times are
wrong there, and the timed spline overshot the torque rate by 8 % near the ends, which no
re-timing removed. Here instead the transcription is over *time*, which has no such singularity:

    N uniform intervals of h = T / N (T a variable, the objective), states s, sdot, sddot at the
    nodes, constant path jerk u per interval (s(t) piecewise cubic: C2 in time; theta C2; the
    feed-forward torque continuous, its rate bounded), exact triple-integrator steps;
    at every node: |tau_j| <= headroom * max_torque_j, |k_j sdot| <= max_speed_j (also at
    the interval midpoints),
    |k_j sddot + j_j sdot^2| <= max_acceleration_j, and with the jerk on either side of the node
    |dtau_j/dt| = |a' sdot sddot + a u + b' sdot^3 + 2 b sdot sddot + c' sdot (+ friction)|
    <= max_torque_rate_j and |dddtheta_j| = |k' sdot sddot + k u + j' sdot^3 + 2 j sdot sddot|
    <= max_jerk_j; s, sdot (and sddot with zero end acceleration) fixed at both ends.

tau = a(s) sddot + b(s) sdot^2 + c(s) with the same compiled coefficients as TOPP (friction as
in :func:`~.convex.convex_topp`), entering as NLP *parameters*: their second-order Taylor
expansion about each node's position, re-expanded about the solution until the nodes move by
less than 1e-3 in s (the expansion error is O(ds^3), ~1e-8 relative there; each re-solve
warm-started). So the NLP is pure SX, built once per interval count and cached (1.5 s), and
solved by IPOPT with exact derivatives, started from the TOPP optimum under the headroom (a
feasible upper bound on speed) stretched by 10 %. On the reference cycle the step with no
torque-rate or jerk limit is ill-posed (the path jerk is free) and the re-check may fail:
give a limit.

Feasible means feasible between samples: the fine re-check (:func:`~.check.check_trajectory`)
also differences the torque and the joint accelerations on the fine grid; a violated limit is
tightened by :func:`~.check.tightened_scale` and the NLP re-solved (warm-started), at most
``max_retime`` times; otherwise the result says it failed.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np
from scipy.interpolate import PPoly

from ..errors import InfeasibleError, InputError
from ..paths import Path
from ..trajectory import Trajectory
from .check import check_trajectory, tightened_scale
from .feasibility import _check_rest_ends, _diagnose, fixed_path_inputs
from .limits import Limits
from .options import DEFAULTS
from .path_dynamics import coefficients
from .reachability import topp
from .result import TimingResult


class SplinePathTrajectory(Trajectory):
    """A path timed by a piecewise polynomial s(t) (here cubic: constant path jerk per interval).

    Parameters
    ----------
    path : shoulder_ctrl.paths.Path
    spline : scipy.interpolate.PPoly
        s(t) from t = 0 to the duration (s in [0, 1]); its breakpoints are ``t_knots``, s.
    """

    kind = "path_spline"

    def __init__(self, path, spline: PPoly):
        self.path = path
        self.spline = spline
        self._d1, self._d2 = spline.derivative(1), spline.derivative(2)
        self.t_knots = np.asarray(spline.x, float)
        self.duration = float(self.t_knots[-1])

    def path_state(self, t):
        """s, sdot, sddot at times ``t`` (each shape (N,))."""
        t = np.clip(np.atleast_1d(np.asarray(t, float)), 0.0, self.duration)
        return np.clip(self.spline(t), 0.0, 1.0), self._d1(t), self._d2(t)

    def sample(self, t):
        """psi, dpsi, ddpsi at times ``t`` (shape (N,)), each shape (N, 3)."""
        s, sd, u = self.path_state(t)
        psi, p1, p2 = self.path.evaluate(s)
        return psi, p1 * sd[:, None], p1 * u[:, None] + p2 * (sd**2)[:, None]

    def to_dict(self) -> dict:
        """kind, duration_s, path_kind, t_knots and the polynomial coefficients of s(t) (highest first)."""
        return {"kind": self.kind, "duration_s": self.duration, "path_kind": self.path.kind,
                "t_knots": self.t_knots, "coefficients": self.spline.c}


def _per_joint(value, name) -> np.ndarray:
    v = np.broadcast_to(np.asarray(np.inf if value is None else value, float), (3,)).copy()
    if np.any(~(v > 0)):
        raise InputError(f"{name} = {value!r}: must be > 0 (N*m/s or rad/s^3), a number or 3 numbers")
    return v


_NLPS: dict = {}


class _Transcription:
    """The NLP of the module docstring with ``n`` intervals, built once, solved for scaled limits.

    The path coefficients q(s) = (a, b, c, k, j) enter as parameters: their second-order Taylor
    expansion about expansion points S0 (one per node), q(S0) + q'(S0) (s - S0) + q''(S0)
    (s - S0)^2 / 2, from the compiled coefficients (derivatives by central differences).
    :meth:`solve` re-expands about the solution until the nodes move by less than 1e-3.
    """

    def __init__(self, act, n, limits: Limits):
        S, SD, SDD = ca.SX.sym("s", n + 1), ca.SX.sym("sd", n + 1), ca.SX.sym("sdd", n + 1)
        U, T = ca.SX.sym("u", n), ca.SX.sym("T")
        S0 = ca.SX.sym("s0", n + 1)
        Q = [ca.SX.sym(f"q{d}", n + 1, 15) for d in range(3)]
        self.n = n
        d = S - S0
        cols = {}
        for i, name in enumerate(("a", "b", "c", "k", "j")):
            for jj in range(3):
                c = 3 * i + jj
                cols[name, jj] = (Q[0][:, c] + Q[1][:, c] * d + Q[2][:, c] * d**2 / 2, Q[1][:, c] + Q[2][:, c] * d)
        h = T / n
        UL = ca.vertcat(U[0], U)                        # jerk before node k (u_0 at the start)
        UR = ca.vertcat(U, U[-1])                       # jerk after node k
        eps = act.coulomb_smoothing
        sd_mid = SD[:-1] + SDD[:-1] * h / 2 + U * h**2 / 8
        rows = {"dynamics": [S[1:] - (S[:-1] + SD[:-1] * h + SDD[:-1] * h**2 / 2 + U * h**3 / 6),
                             SD[1:] - (SD[:-1] + SDD[:-1] * h + U * h**2 / 2),
                             SDD[1:] - (SDD[:-1] + U * h)]}
        for jj in range(3):
            (A, dA), (B, dB), (C, dC) = cols["a", jj], cols["b", jj], cols["c", jj]
            (K, dK), (J, dJ) = cols["k", jj], cols["j", jj]
            th_d, th_dd = K * SD, K * SDD + J * SD**2
            tau = A * SDD + B * SD**2 + C
            fric_rate = 0
            if act.has_friction:
                fv, fc = float(act.viscous_friction[jj]), float(act.coulomb_friction[jj])
                tau = tau + fv * th_d + fc * ca.tanh(th_d / eps)
                fric_rate = fv * th_dd + fc * (1 - ca.tanh(th_d / eps) ** 2) * th_dd / eps
            rows.setdefault("torque", []).append(tau)
            # speed also mid-interval (sdot there from the cubic; k of either neighbour node), where
            # an unbounded path jerk would otherwise let sdot bulge between the nodes
            rows.setdefault("speed", []).append(ca.vertcat(th_d, K[:-1] * sd_mid, K[1:] * sd_mid))
            if np.isfinite(limits.max_acceleration).any():
                rows.setdefault("acceleration", []).append(th_dd)
            for u in (UL, UR):
                if np.isfinite(limits.max_torque_rate).any():
                    rate = dA * SD * SDD + A * u + dB * SD**3 + 2 * B * SD * SDD + dC * SD + fric_rate
                    rows.setdefault("torque_rate", []).append(rate)
                if np.isfinite(limits.max_jerk).any():
                    jerk = dK * SD * SDD + K * u + dJ * SD**3 + 2 * J * SD * SDD
                    rows.setdefault("jerk", []).append(jerk)
        self.rows = {k: ca.vertcat(*v) for k, v in rows.items()}
        self.sizes = {k: v.shape[0] for k, v in self.rows.items()}
        X = ca.vertcat(S, SD, SDD, U, T)
        P = ca.vertcat(S0, *(ca.vec(q) for q in Q))
        self.nlp = {"x": X, "p": P, "f": T, "g": ca.vertcat(*self.rows.values())}
        self.solver = None

    @classmethod
    def cached(cls, model, path, act, n, limits: Limits, zero_end_acceleration, sd_start, sd_end, ipopt_options):
        """The transcription for this structure (built once per interval count, friction and kinds
        of limit; the path enters through the parameters), set up for ``model`` and ``path``."""
        kinds = tuple(bool(np.isfinite(getattr(limits, k)).any())
                      for k in ("max_acceleration", "max_torque_rate", "max_jerk"))
        key = (n, act.has_friction, tuple(np.ravel(act.viscous_friction)), tuple(np.ravel(act.coulomb_friction)),
               float(act.coulomb_smoothing), kinds, repr(sorted((ipopt_options or {}).items())))
        self = _NLPS.get(key)
        if self is None:
            self = _NLPS[key] = cls(act, n, limits)
        self.model, self.path = model, path
        self.cg = coefficients(model, path, np.linspace(0.0, 1.0, n + 1))
        self.zero_acc, self.sd = zero_end_acceleration, (sd_start, sd_end)
        return self

    def _parameters(self, s0):
        h = 1e-4
        sc = np.clip(s0, h, 1 - h)
        q = [np.column_stack([self._coeffs(x)[name] for name in ("a", "b", "c", "k", "j")])
             for x in (sc - h, sc, sc + h)]
        q0 = q[1] + (q[2] - q[0]) / (2 * h) * (s0 - sc)[:, None]
        q1 = (q[2] - q[0]) / (2 * h)
        q2 = (q[2] - 2 * q[1] + q[0]) / h**2
        return np.concatenate([s0, q0.ravel(order="F"), q1.ravel(order="F"), q2.ravel(order="F")])

    def _coeffs(self, s):
        return coefficients(self.model, self.path, s)

    def solve(self, limits: Limits, x0, ipopt_options):
        """Solve for ``limits``; returns the variables (s, sdot, sddot, jerk, T) and IPOPT's stats."""
        n = self.n
        if self.solver is None:
            opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-7, "ipopt.max_iter": 3000,
                    "ipopt.mu_strategy": "adaptive", "ipopt.sb": "yes"}
            opts.update(ipopt_options or {})
            self.solver = ca.nlpsol("smooth_topp", "ipopt", self.nlp, opts)
            opts.update({"ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-6,
                         "ipopt.warm_start_bound_push": 1e-9, "ipopt.warm_start_mult_bound_push": 1e-9,
                         "ipopt.mu_strategy": "monotone"})
            self.warm_solver = ca.nlpsol("smooth_topp_warm", "ipopt", self.nlp, opts)
        big = 1e8
        per_node = {"torque": limits.max_torque, "speed": limits.max_speed, "acceleration": limits.max_acceleration,
                    "torque_rate": limits.max_torque_rate, "jerk": limits.max_jerk}
        lbg, ubg = [np.zeros(3 * n)], [np.zeros(3 * n)]
        for kind in list(self.rows)[1:]:
            reps = self.sizes[kind] // 3
            hi = np.repeat(np.minimum(per_node[kind], big), reps)     # rows are in blocks per joint
            lbg.append(-hi)
            ubg.append(hi)
        lbx = np.concatenate([np.zeros(n + 1), np.zeros(n + 1), np.full(n + 1, -big), np.full(n, -big), [1e-3]])
        ubx = np.concatenate([np.ones(n + 1), np.full(n + 1, big), np.full(n + 1, big), np.full(n, big), [1e3]])
        for i, (sv, sdv) in ((0, (0.0, self.sd[0])), (n, (1.0, self.sd[1]))):
            lbx[i] = ubx[i] = sv
            lbx[n + 1 + i] = ubx[n + 1 + i] = sdv
            if self.zero_acc:
                lbx[2 * n + 2 + i] = ubx[2 * n + 2 + i] = 0.0
        x = np.clip(x0, lbx, ubx)
        warm = {}
        for _ in range(6):                      # re-expand the coefficients about the solution
            s0 = x[:n + 1].copy()
            solver = self.warm_solver if warm else self.solver
            sol = solver(x0=x, p=self._parameters(s0), lbx=lbx, ubx=ubx, lbg=np.concatenate(lbg),
                         ubg=np.concatenate(ubg), **warm)
            x = np.asarray(sol["x"]).ravel()
            warm = {"lam_x0": sol["lam_x"], "lam_g0": sol["lam_g"]}
            self.last_stats = solver.stats()
            if not self.last_stats.get("success", False) or np.abs(x[:n + 1] - s0).max() < 1e-3:
                break
        return x, self.last_stats


def smooth_topp(problem, path: Path | None = None, *, grid_points: int = DEFAULTS["grid_points"],
                limits: Limits | None = None, torque_headroom: float = 1.0, max_torque_rate=None,
                max_jerk=None, zero_end_acceleration: bool = False, sd_start: float = 0.0,
                sd_end: float = 0.0, check_rate: float = DEFAULTS["check_rate"],
                tolerance: float = DEFAULTS["tolerance"], max_retime: int = DEFAULTS["max_retime"],
                ipopt_options: dict | None = None, **_ignored) -> TimingResult:
    """Time-optimal timing along the path with torque headroom, torque-rate and jerk limits.

    Parameters
    ----------
    problem : Problem
    path : Path, optional
        Default: the problem's ``[path]``.
    grid_points : int
        Points of the s grid (chosen by curvature).
    limits : Limits, optional
        Default: the actuators'; ``torque_headroom`` scales its torque.
    torque_headroom : float
        Fraction of max_torque the feed-forward may use, (0, 1].
    max_torque_rate : float or array_like of shape (3,), optional
        |dtau_i/dt| limit, N*m/s (None: none).
    max_jerk : float or array_like of shape (3,), optional
        |dddtheta_i| limit, rad/s^3 (None: none).
    zero_end_acceleration : bool
        Zero path acceleration at both ends.
    sd_start, sd_end : float
        Path velocity at the ends, 1/s.
    check_rate, tolerance, max_retime
        The fine re-check and the re-timing rule (:mod:`.check`).

    Returns
    -------
    TimingResult
        ``method = "smooth"``; ``details`` holds the torque-only duration (the warm start), the
        peak torque rate and jerk found by the fine re-check and IPOPT's statistics.

    Raises
    ------
    InfeasibleError
        When the headroom leaves less torque than gravity needs somewhere on the path, or IPOPT
        proves the limits inconsistent (names the joint, s and the limit).
    InputError
        For a headroom outside (0, 1] or a rate / jerk limit that is not > 0.
    """
    t0 = time.perf_counter()
    model, path, act, base = fixed_path_inputs(problem, path, limits)
    if not 0 < torque_headroom <= 1:
        raise InputError(f"torque_headroom = {torque_headroom!r}: must be in (0, 1] (a fraction of max_torque)")
    nominal = Limits(base.max_torque * torque_headroom, base.max_speed, base.max_acceleration,
                     base.no_load_speed, base.peak_torque, _per_joint(max_torque_rate, "max_torque_rate"),
                     _per_joint(max_jerk, "max_jerk"))
    n = int(grid_points) - 1
    nlp = _Transcription.cached(model, path, act, n, nominal, bool(zero_end_acceleration), sd_start, sd_end,
                                ipopt_options)
    s = np.linspace(0.0, 1.0, len(nlp.cg["c"]))
    try:
        _check_rest_ends(nlp.cg, s, nominal, sd_start, sd_end)
        if (np.abs(nlp.cg["c"]) > nominal.max_torque).any():
            raise _diagnose(nlp.cg, s, nominal, None)
    except InfeasibleError as exc:
        raise InfeasibleError(f"{exc} (torque_headroom = {torque_headroom:g} of max_torque)", joint=exc.joint,
                              s=exc.s, psi=exc.psi, needed=exc.needed, limit=exc.limit) from exc
    # warm start: the torque-only optimum under the headroom (an upper bound on the speed)
    ref = topp(problem, path, limits=Limits(nominal.max_torque, nominal.max_speed, nominal.max_acceleration,
                                              nominal.no_load_speed, nominal.peak_torque),
               grid_points=grid_points, sd_start=sd_start, sd_end=sd_end, check_rate=check_rate,
               tolerance=tolerance, max_retime=max_retime)
    T0 = 1.1 * ref.duration_s
    s0, sd0, sdd0 = ref.trajectory.path_state(np.linspace(0.0, ref.duration_s, n + 1))
    x0 = np.concatenate([s0, sd0 / 1.1, sdd0 / 1.21, np.diff(sdd0 / 1.21) / (T0 / n), [T0]])
    kinds = ("torque", "torque_rate", "jerk", "speed", "acceleration", "envelope")
    scale = {k: np.ones(3) for k in kinds}
    first = None
    it = 0
    while True:
        lim = nominal.tightened(scale)
        x, stats = nlp.solve(lim, x0, ipopt_options)
        status = stats.get("return_status", "")
        if status == "Infeasible_Problem_Detected":
            err = _diagnose(nlp.cg, s, lim, None)
            raise InfeasibleError(f"IPOPT: {status} under torque_headroom {torque_headroom:g}, max_torque_rate "
                                  f"{nominal.max_torque_rate}, max_jerk {nominal.max_jerk}; {err}",
                                  joint=err.joint, s=err.s, psi=err.psi, needed=err.needed, limit=err.limit)
        if not stats.get("success", False):
            return TimingResult(False, f"IPOPT failed: {status}", "smooth", float("nan"), None, float("nan"),
                                limits=nominal, solve_time_s=time.perf_counter() - t0,
                                details={"ipopt_status": status, "torque_only_duration_s": ref.duration_s})
        traj = SplinePathTrajectory(path, _cubic_spline(x, n))
        chk = check_trajectory(model, traj, nominal, rate=check_rate)
        first = traj.duration if first is None else first
        if chk.max_violation <= tolerance or it >= max_retime:
            break
        for kind, ratio in chk.ratios.items():
            if kind in scale:
                scale[kind] = tightened_scale(scale[kind], ratio, kind, tolerance)
        x0, it = x, it + 1
    ok = chk.max_violation <= tolerance
    msg = (f"smooth (torque headroom {torque_headroom:g}, torque rate {_fmt(nominal.max_torque_rate)} N*m/s, "
           f"jerk {_fmt(nominal.max_jerk)} rad/s^3{', zero end acceleration' if zero_end_acceleration else ''}): "
           f"{traj.duration:.4f} s on {n + 1} grid points (torque-only {ref.duration_s:.4f} s); fine re-check "
           f"max violation {100 * chk.max_violation:.3g} % after {it} re-timing pass(es)")
    if not ok:
        msg = f"FAILED the fine re-check: {msg} > tolerance {100 * tolerance:.3g} % (worst: {chk.worst})"
    details = {"grid_points": n + 1, "ipopt_status": status, "ipopt_iterations": stats.get("iter_count"),
               "torque_only_duration_s": ref.duration_s, "torque_headroom": float(torque_headroom),
               "peak_torque_rate": chk.max_abs_torque_rate, "peak_jerk": chk.max_abs_jerk, "worst": chk.worst,
               "zero_end_acceleration": bool(zero_end_acceleration),
               "solver": "CasADi + IPOPT, time transcription, piecewise-constant path jerk"}
    return TimingResult(ok, msg, "smooth", traj.duration, traj, chk.max_violation, chk.max_abs_torque,
                        chk.max_abs_joint_rate, nominal, time.perf_counter() - t0, first, traj.duration - first,
                        it, details)


def _cubic_spline(x, n: int) -> PPoly:
    """s(t) of the NLP's variables x = (s, sdot, sddot at n + 1 nodes, jerk on n intervals, T)."""
    s, sd, sdd, u, T = x[:n + 1], x[n + 1:2 * n + 2], x[2 * n + 2:3 * n + 3], x[3 * n + 3:4 * n + 3], x[-1]
    return PPoly(np.vstack([u / 6, sdd[:-1] / 2, sd[:-1], s[:-1]]), np.linspace(0.0, T, n + 1))


def _fmt(v) -> str:
    v = np.asarray(v, float)
    return "none" if not np.isfinite(v).any() else (f"{v[0]:g}" if np.all(v == v[0]) else str(v.tolist()))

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
    the interval midpoints; these speed rows are left out where the speed cannot bind, see
    :func:`smooth_topp`: half the inequality rows, ~45 % of an IPOPT iteration),
    |k_j sddot + j_j sdot^2| <= max_acceleration_j, and with the jerk on either side of the node
    |dtau_j/dt| = |a' sdot sddot + a u + b' sdot^3 + 2 b sdot sddot + c' sdot (+ friction)|
    <= max_torque_rate_j and |dddtheta_j| = |k' sdot sddot + k u + j' sdot^3 + 2 j sdot sddot|
    <= max_jerk_j; s, sdot (and sddot with zero end acceleration) fixed at both ends.

tau = a(s) sddot + b(s) sdot^2 + c(s) with the same compiled coefficients as TOPP (friction as
in :func:`~.convex.convex_topp`), entering as NLP *parameters*: their second-order Taylor
expansion about each node's position, re-expanded about the solution until the nodes move by
less than 1e-3 in s (the expansion error is O(ds^3), ~1e-8 relative there; each re-solve
warm-started). The NLP is the same few expressions per interval and per node, so it is
assembled from per-node blocks (:func:`_assemble`): each differentiated once in its own
variables, compiled once per cache, mapped over the grid; built once per interval count and
cached, and solved by IPOPT with exact derivatives (MUMPS with the QAMD ordering: the KKT
matrix is banded but for T's dense column; METIS, MUMPS's automatic choice, factorised it
about 10x slower and, with a jerk limit, ran IPOPT into its iteration limit). Scaling: the
variables are the derivatives in normalised time t / T (T sdot, T^2 sddot, T^3 u), so the
integrator steps are linear and T-free. A jerk
regularisation of ~1e-4 of the duration keeps the problem well posed when no rate or jerk
limit binds (the path jerk is otherwise free). Starts, tried in turn when IPOPT fails: the last
solution on the same path geometry and end conditions (a continuation: with its multipliers for the
same model, along a trade-off sweep or a repeated plan; for another model, i.e. another candidate
drive of the selection loop, its profile in normalised time stretched by the ratio of the two
torque-only durations: 23-62 IPOPT iterations per candidate on the paper's problem where the TOPP
start took 139-208), the TOPP optimum under the headroom slowed by
10 % with its sddot averaged over the time the torque rate needs to sweep the torque range, and
the same slowed by 50 % and twice as smooth; IPOPT runs the monotone barrier rule from mu = 1e-3
(the adaptive rule drove mu to 1e7 from such starts and took hundreds of iterations; from 1e-2 the
same optima took 1.2-3.5x longer, from 1e-1 4x).

Feasible means feasible between samples: the fine re-check (:func:`~.check.check_trajectory`)
also differences the torque and the joint accelerations on the fine grid; a violated limit is
tightened by :func:`~.check.tightened_scale` and the NLP re-solved (warm-started), at most
``max_retime`` times; otherwise the result says it failed.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np
from scipy.interpolate import PPoly

from .. import interrupts
from ..errors import InfeasibleError, InputError
from ..paths import Path
from ..trajectory import Trajectory
from .check import check_trajectory, tightened_scale
from .feasibility import _check_rest_ends, _diagnose, fixed_path_inputs
from .limits import Limits
from .node_nlp import Block, NodeNLP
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

    def __init__(self, act, n, limits: Limits, speed_rows: bool = True):
        # normalised time tau = t / T: the variables are s and its tau-derivatives V = T sdot,
        # W = T^2 sddot and Z = T^3 u (all O(1)-O(100)), so the triple-integrator steps are
        # *linear* (T-free) and only the limit rows carry T. x = (S, V, W at the n + 1 nodes, Z on
        # the n intervals, T); p = (NPAR expansion parameters per node, reg, sdot at both ends,
        # T / w0 of the envelope per joint).
        self.n, nv = n, 4 * n + 4
        dt = 1.0 / n
        kinds = [k for k, on in (("acceleration", np.isfinite(limits.max_acceleration).any()),
                                 ("envelope", limits.has_envelope),
                                 ("torque_rate", np.isfinite(limits.max_torque_rate).any()),
                                 ("jerk", np.isfinite(limits.max_jerk).any())) if on]
        n_p = NPAR * (n + 1) + 6
        iS, iV, iW, iZ, iT = (lambda k: k), (lambda k: n + 1 + k), (lambda k: 2 * n + 2 + k), \
            (lambda k: 3 * n + 3 + k), nv - 1
        ipar = lambda k: NPAR * k + np.arange(NPAR)     # noqa: E731
        shared = NPAR * (n + 1) + np.arange(6)          # reg, ends (2), env (3)
        kcols = np.concatenate([[0], 1 + 9 + np.arange(3), 16 + 9 + np.arange(3), 31 + 9 + np.arange(3)])
        row_kind, row_joint, blocks = [], [], []

        def rows(labels):                        # allocate g rows, with their kind and joint
            start = len(row_kind)
            for kind, joint in labels:
                row_kind.append(kind)
                row_joint.append(joint)
            return np.arange(start, len(row_kind))

        sh = ca.SX.sym("shared", 6)
        reg, ends, env = sh[0], sh[1:3], sh[3:6]
        # intervals: the triple-integrator steps; the jerk regularisation (weight reg, ~1e-4 of the
        # duration: without a rate or jerk limit the path jerk is otherwise free, the problem ill-posed);
        # the speed also mid-interval (sdot there from the cubic, k of either neighbour node), where an
        # unbounded path jerk would otherwise let sdot bulge between the nodes
        s0, v0, w0, z, s1, v1, w1, T = (ca.SX.sym(nm) for nm in ("s0", "v0", "w0", "z", "s1", "v1", "w1", "T"))
        pk0, pk1 = ca.SX.sym("pk0", 10), ca.SX.sym("pk1", 10)     # S0 and the k columns of both nodes
        sd_mid = (v0 + w0 * dt / 2 + z * dt**2 / 8) / T

        def k_of(s_, pk, jj):
            d = s_ - pk[0]
            return pk[1 + jj] + pk[4 + jj] * d + pk[7 + jj] * d**2 / 2

        g = [s1 - (s0 + v0 * dt + w0 * dt**2 / 2 + z * dt**3 / 6), v1 - (v0 + w0 * dt + z * dt**2 / 2),
             w1 - (w0 + z * dt)]
        if speed_rows:
            g += [k_of(s0, pk0, jj) * sd_mid for jj in range(3)] + [k_of(s1, pk1, jj) * sd_mid for jj in range(3)]
        fun = ca.Function("smooth_interval", [ca.vertcat(s0, v0, w0, z, s1, v1, w1, T), ca.vertcat(pk0, pk1, sh)],
                          [reg * z**2 * dt, ca.vertcat(*g)])
        labels = [("dynamics", -1)] * 3 + ([("speed", jj) for jj in range(3)] * 2 if speed_rows else [])
        blocks.append(Block(fun, np.array([[iS(k), iV(k), iW(k), iZ(k), iS(k + 1), iV(k + 1), iW(k + 1), iT]
                                           for k in range(n)]),
                            rows=np.array([rows(labels) for _ in range(n)]),
                            par=np.array([np.concatenate([ipar(k)[kcols], ipar(k + 1)[kcols], shared])
                                          for k in range(n)])))
        # nodes: torque, speed, acceleration, envelope, torque rate and jerk (with the jerk on either
        # side; one interval's at the ends)
        s_, v_, w_, ul, ur = (ca.SX.sym(nm) for nm in ("s", "v", "w", "ul", "ur"))
        par = ca.SX.sym("par", NPAR)
        if speed_rows:
            kinds = ["speed", *kinds]
        node_g, labels = _node_rows(act, kinds, s_, v_, w_, [ul, ur], T, par, env)
        end_g, _ = _node_rows(act, kinds, s_, v_, w_, [ul, ul], T, par, env)
        mid = ca.Function("smooth_node", [ca.vertcat(s_, v_, w_, ul, ur, T), ca.vertcat(par, sh)], [ca.SX(0), node_g])
        end = ca.Function("smooth_end_node", [ca.vertcat(s_, v_, w_, ul, T), ca.vertcat(par, sh)], [ca.SX(0), end_g])
        ks = np.arange(1, n)
        blocks.append(Block(mid, np.array([[iS(k), iV(k), iW(k), iZ(k - 1), iZ(k), iT] for k in ks]),
                            rows=np.array([rows(labels) for _ in ks]),
                            par=np.array([np.concatenate([ipar(k), shared]) for k in ks])))
        blocks.append(Block(end, np.array([[iS(k), iV(k), iW(k), iZ(min(k, n - 1)), iT] for k in (0, n)]),
                            rows=np.array([rows(labels) for _ in (0, n)]),
                            par=np.array([np.concatenate([ipar(k), shared]) for k in (0, n)])))
        # objective T; sdot at both ends
        va, vb = ca.SX.sym("va"), ca.SX.sym("vb")
        fun = ca.Function("smooth_ends", [ca.vertcat(va, vb, T), sh], [T, ca.vertcat(va, vb) - T * ends])
        blocks.append(Block(fun, np.array([[iV(0), iV(n), iT]]), rows=rows([("dynamics", -1)] * 2)[None, :],
                            par=shared[None, :]))
        self.row_kind, self.row_joint = np.array(row_kind), np.array(row_joint)
        self.nlp, self.derivatives = _assemble(blocks, nv, n_p, len(row_kind))
        self.solver = None

    @classmethod
    def cached(cls, model, path, act, n, limits: Limits, zero_end_acceleration, sd_start, sd_end, ipopt_options,
               cg=None, speed_rows: bool = True):
        """The transcription for this structure (built once per interval count, friction, kinds of
        limit and whether it has speed rows; the path enters through the parameters), set up for
        ``model`` and ``path`` (``cg``: the path coefficients at the nodes, when computed already)."""
        kinds = tuple(bool(np.isfinite(getattr(limits, k)).any())
                      for k in ("max_acceleration", "max_torque_rate", "max_jerk", "no_load_speed"))
        key = (n, act.has_friction, tuple(np.ravel(act.viscous_friction)), tuple(np.ravel(act.coulomb_friction)),
               float(act.coulomb_smoothing), kinds, bool(speed_rows), repr(sorted((ipopt_options or {}).items())))
        self = _NLPS.get(key)
        if self is None:
            self = _NLPS[key] = cls(act, n, limits, speed_rows)
        self.speed_rows = bool(speed_rows)
        self.model, self.path = model, path
        self.cg = cg if cg is not None else coefficients(model, path, np.linspace(0.0, 1.0, n + 1))
        self.zero_acc, self.sd = zero_end_acceleration, np.array([sd_start, sd_end], float)
        return self

    def _parameters(self, s0):
        h = 1e-4
        sc = np.clip(s0, h, 1 - h)
        q = [np.column_stack([self._coeffs(x)[name] for name in ("a", "b", "c", "k", "j")])
             for x in (sc - h, sc, sc + h)]
        q0 = q[1] + (q[2] - q[0]) / (2 * h) * (s0 - sc)[:, None]
        q1 = (q[2] - q[0]) / (2 * h)
        q2 = (q[2] - 2 * q[1] + q[0]) / h**2
        return np.column_stack([s0, q0, q1, q2]).ravel()         # NPAR per node

    def _coeffs(self, s):
        return coefficients(self.model, self.path, s)

    def solve(self, limits: Limits, x0, ipopt_options, lam=None):
        """Solve for ``limits`` from ``x0`` = (s, sdot, sddot at the nodes, jerk per interval, T) in
        physical units; returns the solution in the same layout and IPOPT's stats. ``lam``: the
        multipliers (lam_x, lam_g) of a previous solve to start from too (IPOPT's warm start)."""
        n = self.n
        if self.solver is None:
            opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-7, "ipopt.max_iter": 600,
                    # monotone from a moderate barrier: the start violates the rate rows, and the
                    # adaptive rule then drives mu to 1e7 and crawls back over hundreds of steps
                    "ipopt.mu_strategy": "monotone", "ipopt.mu_init": 1e-3, "ipopt.sb": "yes",
                    # QAMD (see the module docstring)
                    "ipopt.mumps_pivot_order": 6, **self.derivatives}
            opts.update(ipopt_options or {})
            self.solver = interrupts.nlpsol("smooth_topp", "ipopt", self.nlp, opts)
            opts.update({"ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-6,
                         "ipopt.warm_start_bound_push": 1e-9, "ipopt.warm_start_mult_bound_push": 1e-9,
                         "ipopt.mu_strategy": "monotone"})
            self.warm_solver = interrupts.nlpsol("smooth_topp_warm", "ipopt", self.nlp, opts)
        big = 1e8
        per_kind = {"torque": limits.max_torque, "speed": limits.max_speed, "acceleration": limits.max_acceleration,
                    "torque_rate": limits.max_torque_rate, "jerk": limits.max_jerk,
                    "envelope": np.where(np.isfinite(limits.no_load_speed), limits.envelope_torque, np.inf)}
        env = np.where(np.isfinite(limits.no_load_speed), limits.envelope_torque / limits.no_load_speed, 0.0)
        ubg = np.zeros(len(self.row_kind))
        for kind, lim in per_kind.items():
            sel = self.row_kind == kind
            ubg[sel] = np.minimum(np.asarray(lim, float), big)[self.row_joint[sel]]
        lbg = -ubg
        lbx = np.concatenate([np.zeros(n + 1), np.zeros(n + 1), np.full(n + 1, -big), np.full(n, -big), [1e-3]])
        ubx = np.concatenate([np.ones(n + 1), np.full(n + 1, big), np.full(n + 1, big), np.full(n, big), [1e3]])
        for i, sv in ((0, 0.0), (n, 1.0)):
            lbx[i] = ubx[i] = sv
            if self.zero_acc:
                lbx[2 * n + 2 + i] = ubx[2 * n + 2 + i] = 0.0
        x = np.clip(_to_scaled(x0, n), lbx, ubx)
        # jerk regularisation ~1e-4 of the duration at the start (see the NLP's objective)
        reg = 1e-4 * x[-1] / max(float(np.sum(x[3 * n + 3:4 * n + 3] ** 2)) / n, 1.0)
        shared = np.concatenate([[reg], self.sd, env])
        mult = {"lam_x0": lam[0], "lam_g0": lam[1]} if lam is not None else {}
        for _ in range(6):                      # re-expand the coefficients about the solution
            s0 = x[:n + 1].copy()
            solver = self.warm_solver if mult else self.solver
            sol = solver(x0=x, p=np.concatenate([self._parameters(s0), shared]), lbx=lbx, ubx=ubx,
                         lbg=lbg, ubg=ubg, **mult)
            x = np.asarray(sol["x"]).ravel()
            self.last_stats = solver.stats()
            if not self.last_stats.get("success", False):
                self.lam = None
                break
            mult = {"lam_x0": sol["lam_x"], "lam_g0": sol["lam_g"]}
            self.lam = (sol["lam_x"], sol["lam_g"])
            if np.abs(x[:n + 1] - s0).max() < 1e-3:
                break
        return _from_scaled(x, n), self.last_stats


def _assemble(blocks, nx: int, n_p: int, ng: int):
    """The NLP {x, p, f, g} of ``blocks`` (MX) and nlpsol's derivative options.

    :class:`~.node_nlp.NodeNLP` differentiates each block once in SX, in its own few variables
    (its per-repetition parameters zp, the path's values, are not differentiated), compiles the
    derivatives once per cache and maps them over the repetitions: exact derivatives of the
    expanded NLP, built in ~0.1 s instead of the seconds CasADi spends differentiating the whole
    SX graph (4 s of a 12 s first plan at 400 grid points).

    Parameters
    ----------
    blocks : list of Block
        With ``par`` set (the path enters through ``p``, so the blocks are path-independent).
    nx, n_p, ng : int
        Sizes of x, p and g (every g row belongs to exactly one block repetition).

    Returns
    -------
    nlp : dict
        ``{"x", "p", "f", "g"}`` for ``nlpsol``.
    options : dict
        ``grad_f``, ``jac_g``, ``hess_lag`` (upper triangle) Functions for ``nlpsol``; the bound
        multipliers are computed (the warm start of the next solve reuses them).
    """
    built = NodeNLP(blocks, nx, ng, n_p)
    return built.nlp, {k: v for k, v in built.options.items() if k != "calc_lam_x"}


#: expansion parameters per node: S0, then q(S0), q'(S0), q''(S0) of the 15 coefficient columns
#: (a, b, c, k, j of joints 1-3)
NPAR = 46


def _node_rows(act, kinds, S, V, W, jerks, T, par, env):
    """The limit rows of one node (SX) and their (kind, joint) labels.

    ``S``, ``V``, ``W``: the node's s and normalised derivatives; ``jerks``: the normalised path
    jerk Z before and after the node; ``par``: its NPAR expansion parameters; ``env``: T / w0 per
    joint. Rows: per joint torque, then the ``kinds`` present (speed, acceleration, envelope
    (two rows), torque rate and jerk (one per side)).
    """
    SD, SDD = V / T, W / T**2
    d = S - par[0]

    def col(name, jj):
        c = 1 + 3 * ("abckj".index(name)) + jj
        q0, q1, q2 = par[c], par[15 + c], par[30 + c]
        return q0 + q1 * d + q2 * d**2 / 2, q1 + q2 * d

    eps = act.coulomb_smoothing
    out, labels = [], []
    for jj in range(3):
        (A, dA), (B, dB), (C, dC) = col("a", jj), col("b", jj), col("c", jj)
        (K, dK), (J, dJ) = col("k", jj), col("j", jj)
        th_d, th_dd = K * SD, K * SDD + J * SD**2
        tau = A * SDD + B * SD**2 + C
        fric_rate = 0
        if act.has_friction:
            fv, fc = float(act.viscous_friction[jj]), float(act.coulomb_friction[jj])
            tau = tau + fv * th_d + fc * ca.tanh(th_d / eps)
            fric_rate = fv * th_dd + fc * (1 - ca.tanh(th_d / eps) ** 2) * th_dd / eps
        rows = [("torque", tau)] + ([("speed", th_d)] if "speed" in kinds else [])
        if "acceleration" in kinds:
            rows.append(("acceleration", th_dd))
        if "envelope" in kinds:     # |tau| + (T / w0) |dtheta| <= T, exactly, as two rows in [-T, T]
            rows += [("envelope", tau + env[jj] * th_d), ("envelope", tau - env[jj] * th_d)]
        for z in jerks:
            u = z / T**3
            if "torque_rate" in kinds:
                rows.append(("torque_rate", dA * SD * SDD + A * u + dB * SD**3 + 2 * B * SD * SDD + dC * SD
                             + fric_rate))
            if "jerk" in kinds:
                rows.append(("jerk", dK * SD * SDD + K * u + dJ * SD**3 + 2 * J * SD * SDD))
        out += [r for _, r in rows]
        labels += [(kind, jj) for kind, _ in rows]
    return ca.vertcat(*out), labels


def _to_scaled(x, n: int) -> np.ndarray:
    """(s, sdot, sddot, u, T) -> the NLP's variables (s, T sdot, T^2 sddot, T^3 u, T)."""
    T = x[-1]
    return np.concatenate([x[:n + 1], T * x[n + 1:2 * n + 2], T**2 * x[2 * n + 2:3 * n + 3],
                           T**3 * x[3 * n + 3:4 * n + 3], [T]])


def _from_scaled(x, n: int) -> np.ndarray:
    """The inverse of :func:`_to_scaled`."""
    T = x[-1]
    return np.concatenate([x[:n + 1], x[n + 1:2 * n + 2] / T, x[2 * n + 2:3 * n + 3] / T**2,
                           x[3 * n + 3:4 * n + 3] / T**3, [T]])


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
        peak torque rate and jerk found by the fine re-check, IPOPT's statistics and ``restarts``
        (the fallback starts used). ``success`` is False (with the reason) when IPOPT fails from
        every start or the fine re-check still fails after ``max_retime`` passes.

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
    s = np.linspace(0.0, 1.0, n + 1)
    cg = coefficients(model, path, s)
    try:
        _check_rest_ends(cg, s, nominal, sd_start, sd_end)
        if (np.abs(cg["c"]) > nominal.max_torque).any():
            raise _diagnose(cg, s, nominal, None)
    except InfeasibleError as exc:
        raise InfeasibleError(f"{exc} (torque_headroom = {torque_headroom:g} of max_torque)", joint=exc.joint,
                              s=exc.s, psi=exc.psi, needed=exc.needed, limit=exc.limit) from exc
    # warm start: the torque-only optimum under the headroom (an upper bound on the speed)
    ref = topp(problem, path, limits=Limits(nominal.max_torque, nominal.max_speed, nominal.max_acceleration,
                                              nominal.no_load_speed, nominal.peak_torque),
               grid_points=grid_points, sd_start=sd_start, sd_end=sd_end, check_rate=check_rate,
               tolerance=tolerance, max_retime=max_retime)
    window = _ramp_time(nominal, ref.duration_s)
    kinds = ("torque", "torque_rate", "jerk", "speed", "acceleration", "envelope")
    scale = {k: np.ones(3) for k in kinds}
    first = None
    # starts, in order: the last solution on this path (any limits: a continuation, e.g. along a
    # trade-off curve), the smoothed torque-only optimum slowed by 10 %, then by 50 % and smoother;
    # each a function of the transcription (a remembered one's multipliers fit its own rows only)
    memory_key = (n, _geometry_key(path, n), bool(zero_end_acceleration), float(sd_start), float(sd_end))
    starts = [_remembered(_MEMORY[memory_key], model, ref.duration_s, n)] if memory_key in _MEMORY else []
    starts += [lambda nlp: (_initial_guess(ref, n, 1.1, window), None),
               lambda nlp: (_initial_guess(ref, n, 1.5, 2 * window), None)]
    # the speed rows (half the NLP's inequality rows: ~45 % of an IPOPT iteration) only where the speed
    # can bind. Dropped when (a) the torque-only optimum's joint speeds stay below SPEED_ROWS_ABOVE of
    # the limit (its velocity profile is the pointwise largest under these torque and speed limits: no
    # smoother timing is faster at any s), or (b) the remembered solution the plan starts from, as the
    # start gives it for this model, does (a guess: the previous drive's timing, stretched); either way
    # the fine re-check checks the speed, and a violation puts the rows back and re-solves from there
    limit = SPEED_ROWS_ABOVE * np.asarray(nominal.max_speed, float)
    speed_free = bool(ref.success and np.all(np.asarray(ref.max_abs_joint_rate, float) < limit))
    if not speed_free and memory_key in _MEMORY:
        speed_free = bool(np.all(_peak_joint_speed(model, path, starts[0](None)[0], n) < limit))
    nlp = _Transcription.cached(model, path, act, n, nominal, bool(zero_end_acceleration), sd_start, sd_end,
                                ipopt_options, cg=cg, speed_rows=not speed_free)
    it, restarts, (x0, lam) = 0, 0, starts[0](nlp)
    while True:
        lim = nominal.tightened(scale)
        x, stats = nlp.solve(lim, x0, ipopt_options, lam)
        status = stats.get("return_status", "")
        if not stats.get("success", False) and restarts + 1 < len(starts):
            restarts += 1             # fallback: the next start, the multipliers dropped
            it, (x0, lam), scale = 0, starts[restarts](nlp), {k: np.ones(3) for k in kinds}
            continue
        if stats.get("success", False):
            _remember(memory_key, _Memory(x, nlp.lam, model, nlp, float(ref.duration_s)))
        if status == "Infeasible_Problem_Detected":
            err = _diagnose(nlp.cg, s, lim, None)
            raise InfeasibleError(f"IPOPT: {status} under torque_headroom {torque_headroom:g}, max_torque_rate "
                                  f"{nominal.max_torque_rate}, max_jerk {nominal.max_jerk}; {err}",
                                  joint=err.joint, s=err.s, psi=err.psi, needed=err.needed, limit=err.limit)
        if not stats.get("success", False):
            return TimingResult(False, f"IPOPT failed: {status} (also from the fallback start)", "smooth",
                                float("nan"), None, float("nan"), limits=nominal,
                                solve_time_s=time.perf_counter() - t0,
                                details={"ipopt_status": status, "torque_only_duration_s": ref.duration_s,
                                         "torque_headroom": float(torque_headroom), "restarts": restarts,
                                         "peak_torque_rate": np.full(3, np.nan), "peak_jerk": np.full(3, np.nan),
                                         "worst": None, "zero_end_acceleration": bool(zero_end_acceleration)})
        traj = SplinePathTrajectory(path, _cubic_spline(x, n))
        chk = check_trajectory(model, traj, nominal, rate=check_rate)
        first = traj.duration if first is None else first
        if not nlp.speed_rows and np.any(np.asarray(chk.ratios.get("speed", 0.0), float) > 1 + tolerance):
            # the speed the rows were dropped for was exceeded after all: the full NLP, from here
            nlp = _Transcription.cached(model, path, act, n, nominal, bool(zero_end_acceleration), sd_start,
                                        sd_end, ipopt_options, cg=cg, speed_rows=True)
            x0, lam = x, None
            continue
        if chk.max_violation <= tolerance or it >= max_retime:
            break
        for kind, ratio in chk.ratios.items():
            if kind in scale:
                scale[kind] = tightened_scale(scale[kind], ratio, kind, tolerance)
        x0, lam, it = x, nlp.lam, it + 1      # re-time from this solution and its multipliers
    ok = chk.max_violation <= tolerance
    msg = (f"smooth (torque budget {torque_headroom:g} x max_torque, torque rate "
           f"{_fmt(nominal.max_torque_rate)} N*m/s, jerk {_fmt(nominal.max_jerk)} rad/s^3"
           f"{', zero end acceleration' if zero_end_acceleration else ''}): {traj.duration:.4f} s on {n + 1} grid "
           f"points (topp, torque-only, under the same budget: {ref.duration_s:.4f} s); fine re-check "
           f"max violation {100 * chk.max_violation:.3g} % after {it} re-timing pass(es)")
    if not ok:
        msg = f"FAILED the fine re-check: {msg} > tolerance {100 * tolerance:.3g} % (worst: {chk.worst})"
    details = {"grid_points": n + 1, "ipopt_status": status, "ipopt_iterations": stats.get("iter_count"),
               "torque_only_duration_s": ref.duration_s, "torque_headroom": float(torque_headroom),
               "peak_torque_rate": chk.max_abs_torque_rate, "peak_jerk": chk.max_abs_jerk, "worst": chk.worst,
               "zero_end_acceleration": bool(zero_end_acceleration), "restarts": restarts,
               "solver": "CasADi + IPOPT, time transcription, piecewise-constant path jerk"}
    return TimingResult(ok, msg, "smooth", traj.duration, traj, chk.max_violation, chk.max_abs_torque,
                        chk.max_abs_joint_rate, nominal, time.perf_counter() - t0, first, traj.duration - first,
                        it, details)


#: the fraction of the speed limit below which the torque-only optimum's peak joint speed lets the
#: smooth NLP drop its speed rows (see :func:`smooth_topp`); the margin covers the two grids' differences
SPEED_ROWS_ABOVE = 0.9

#: the last solution per (intervals, path geometry, end conditions): the continuation starts
_MEMORY: dict = {}


@dataclass(frozen=True, eq=False)
class _Memory:
    """The last solution on one path geometry: ``x`` (physical layout), IPOPT's multipliers ``lam``
    (for the rows of transcription ``nlp``), the ``model`` it was solved with and that model's
    torque-only duration ``ref_s`` (s)."""

    x: np.ndarray
    lam: tuple | None
    model: object
    nlp: object
    ref_s: float


def _remember(key, memory: _Memory) -> None:
    if key not in _MEMORY and len(_MEMORY) >= 32:          # a long session's many paths: the oldest go
        _MEMORY.pop(next(iter(_MEMORY)))
    _MEMORY[key] = memory


def _geometry_key(path, n: int) -> bytes:
    """The path's positions at the NLP's nodes, as bytes: equal for every Path object of one
    geometry (a candidate drive's problem parses its own), different for any other."""
    psi, _, _ = path.evaluate(np.linspace(0.0, 1.0, n + 1))
    return np.ascontiguousarray(psi, float).tobytes()


def _peak_joint_speed(model, path, x, n: int) -> np.ndarray:
    """max over the nodes of |k_j(s) sdot| per joint (rad/s) of ``x`` (physical layout) on ``model``."""
    s, sd = np.clip(x[:n + 1], 0.0, 1.0), x[n + 1:2 * n + 2]
    k = coefficients(model, path, s)["k"]
    return np.abs(k * sd[:, None]).max(axis=0)


def _remembered(memory: _Memory, model, ref_s: float, n: int):
    """The start a remembered solution gives: itself with its multipliers for the same model (a
    repeated plan, a trade-off sweep; the multipliers only for the same rows, ``nlp``); for another
    model (another drive on the same path, as the selection loop plans each candidate) its profile in
    normalised time t / T, stretched by the ratio of the two torque-only durations, without
    multipliers (they belong to other limits)."""
    def start(nlp):
        if memory.model is model:
            return memory.x, (memory.lam if memory.nlp is nlp else None)
        z = _to_scaled(memory.x, n)
        z[-1] *= ref_s / memory.ref_s
        return _from_scaled(z, n), None
    return start


def _ramp_time(limits: Limits, duration: float) -> float:
    """Time over which the warm start's path acceleration is smoothed, s: the time the torque rate
    takes to sweep the torque range (else the jerk limit the acceleration range; else 1 % of the
    duration), within [1 %, 10 %] of ``duration``."""
    rate = np.min(2 * limits.max_torque / limits.max_torque_rate)
    jerk = np.min(2 * np.minimum(limits.max_acceleration, 1e3) / limits.max_jerk)
    t = min(rate, jerk)
    return float(np.clip(t if np.isfinite(t) and t > 0 else 0.0, 0.01 * duration, 0.1 * duration))


def _initial_guess(ref: TimingResult, n: int, stretch: float, window: float) -> np.ndarray:
    """The NLP's start (s, sdot, sddot at n + 1 nodes, jerk on n intervals, T) from the torque-only
    optimum ``ref`` slowed by ``stretch`` (sdot / stretch, sddot / stretch^2), its sddot averaged
    over ``window`` seconds (so the start's jerk, and torque rate, are of the order of the limits)."""
    T = stretch * ref.duration_s
    s, sd, sdd = ref.trajectory.path_state(np.linspace(0.0, ref.duration_s, n + 1))
    w = max(int(round(window / (T / n))) | 1, 1)
    sdd = np.convolve(np.pad(sdd, w // 2), np.ones(w) / w, mode="valid")
    sdd = sdd / stretch**2
    return np.concatenate([s, sd / stretch, sdd, np.diff(sdd) / (T / n), [T]])


def _cubic_spline(x, n: int) -> PPoly:
    """s(t) of the NLP's variables x = (s, sdot, sddot at n + 1 nodes, jerk on n intervals, T)."""
    s, sd, sdd, u, T = x[:n + 1], x[n + 1:2 * n + 2], x[2 * n + 2:3 * n + 3], x[3 * n + 3:4 * n + 3], x[-1]
    return PPoly(np.vstack([u / 6, sdd[:-1] / 2, sd[:-1], s[:-1]]), np.linspace(0.0, T, n + 1))


def _fmt(v) -> str:
    v = np.asarray(v, float)
    return "none" if not np.isfinite(v).any() else (f"{v[0]:g}" if np.all(v == v[0]) else str(v.tolist()))

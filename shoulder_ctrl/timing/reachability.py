"""Time-optimal timing of a fixed path with toppra (reachability analysis): :func:`topp`.

The path coefficients of :mod:`.path_dynamics` are computed for the whole grid in one batched
call and handed to toppra as one linear constraint (:class:`_CoefficientConstraint`).

Friction is not of the affine form tau = a sddot + b sdot^2 + c: viscous friction F_v k sdot is linear in sdot = sqrt(x), and the
(tanh-smoothed) Coulomb friction F_c tanh(k sdot / eps) is nearly constant in sdot > 0.
toppra needs constraints linear in (u, x) = (sddot, sdot^2), so friction is handled by a
fixed-point iteration: solve without friction, then linearise about the previous profile
sdot0(s): sqrt(x) ~ (x + x0) / (2 sqrt(x0)) (the tangent, exact at x0 and an over-estimate
elsewhere) moves F_v k / (2 sdot0) into b and F_v k sdot0 / 2 into c, and the Coulomb term at
sdot0 goes into c; re-solve (3 passes). The fine re-check then evaluates the exact model
(friction included) and the re-timing loop removes what is left. toppra's own ``custom_term``
hook only adds a function of s to c, which cannot represent a speed-dependent friction.

The speed-torque envelope |tau| + (T / w0) |k| sqrt(x) <= T is linearised the same way, with the
tangent of sqrt(x) about the previous pass's profile (conservative, since sqrt is concave); see
:func:`_envelope_terms`. Passes repeat until the profile changes by less than 1e-6, and with an
envelope the grid gets grid_points // 4 extra points graded into each end (:func:`_refine_ends`).
"""

from __future__ import annotations

import logging
import time

import numpy as np

from .. import interrupts
from ..errors import SolverError
from ..paths import Path
from ..trajectory import PathTrajectory
from .check import check_trajectory, tightened_scale
from .feasibility import _check_rest_ends, _diagnose, fixed_path_inputs
from .limits import Limits
from .options import DEFAULTS
from .path_dynamics import _xbound, coefficients, curvature_grid
from .result import TimingResult

logging.getLogger("toppra").setLevel(logging.ERROR)


def _toppra():
    """``import toppra`` without the ``matplotlib.pyplot`` toppra imports for its plots (about 1 s;
    :func:`shoulder_ctrl.imports.import_deferring`: the real module loads at toppra's first plot)."""
    import sys
    if "toppra" in sys.modules or "matplotlib.pyplot" in sys.modules:
        import toppra
        return toppra
    from ..imports import OnUse, import_deferring
    return import_deferring("toppra", {"matplotlib": OnUse, "matplotlib.pyplot": OnUse})


class _CoefficientConstraint:
    """A toppra LinearConstraint whose coefficients were computed in one batched call.

    v = a u + b x + c with v = (tau, ddtheta), F v <= g boxes |tau| <= max_torque and
    |ddtheta| <= max_acceleration; x bounds from the joint speeds. toppra's interpolation
    discretisation (constraints also at x_i + 2 delta_i u_i of the next point) is used.
    """

    def __new__(cls, *args, **kwargs):
        _toppra()
        from toppra.constraint import DiscretizationType, LinearConstraint
        from toppra.constraint.linear_constraint import canlinear_colloc_to_interpolate

        class Impl(LinearConstraint):
            def __init__(self, a, b, c, F, g, xbound):
                super().__init__()
                self.set_discretization_type(DiscretizationType.Interpolation)
                self.identical = True
                self._p = (a, b, c, F, g, xbound)

            def compute_constraint_params(self, path, gridpoints, *args, **kwargs):
                a, b, c, F, g, xbound = self._p
                # toppra's order is (a, b, c, F, g, ubound, xbound)
                return canlinear_colloc_to_interpolate(a, b, c, F, g, None, xbound, gridpoints, identical=True)

        return Impl(*args, **kwargs)


class _ToppraPath:
    """Adapter of a :class:`Path` to toppra's AbstractGeometricPath interface."""

    def __new__(cls, path: Path):
        _toppra()
        from toppra.interpolator import AbstractGeometricPath

        class Impl(AbstractGeometricPath):
            def __call__(self, s, order=0):
                return path(s, order)

            @property
            def dof(self):
                return 3

            @property
            def path_interval(self):
                return np.array([0.0, 1.0])

        return Impl()


def _friction_terms(act, co, sd0):
    """Linearised friction (see the module docstring): additions to b and c, each (N, 3)."""
    k = co["k"]
    sd0 = np.maximum(sd0, 0.05 * max(float(np.max(sd0)), 1e-9))[:, None]
    fv = np.asarray(act.viscous_friction, float)
    fc = np.asarray(act.coulomb_friction, float)
    db = fv * k / (2 * sd0)
    dc = fv * k * sd0 / 2 + fc * np.tanh(k * sd0 / act.coulomb_smoothing)
    return db, dc



def _envelope_terms(limits: Limits, co, b, c, sd0, floor=1e-3):
    """Rows of the linearised speed-torque envelope for toppra, v = a u + b x + c <= g.

    For each joint with a finite no-load speed w0: +tau + (T / w0) |k| sdot <= T and
    -tau + (T / w0) |k| sdot <= T, with sdot = sqrt(x) replaced by its tangent about the previous
    profile sd0, (x + sd0^2) / (2 sd0) >= sqrt(x) (sqrt is concave): the rows over-estimate the
    speed term, so they are conservative for the envelope (exact where x = sd0^2). sd0 is
    floored at ``floor`` times its maximum (the ends at rest); any tangent still over-estimates.

    Parameters
    ----------
    b, c : ndarray, shape (N, 3)
        The torque coefficients in use (friction terms included).
    sd0 : ndarray, shape (N,)
        Previous profile, 1/s.

    Returns
    -------
    a_e, b_e, c_e : ndarray, shape (N, 2 m)
    g_e : ndarray, shape (2 m,)
        For the m joints with an envelope.
    """
    J = np.nonzero(np.isfinite(limits.no_load_speed))[0]
    T = limits.envelope_torque[J]
    slope = T / limits.no_load_speed[J] * np.abs(co["k"][:, J])          # N*m per (1/s)
    sdf = np.maximum(sd0, floor * max(float(np.max(sd0)), 1e-9))[:, None]
    eb, ec = slope / (2 * sdf), slope * sdf / 2
    a = co["a"][:, J]
    return (np.hstack([a, -a]), np.hstack([b[:, J] + eb, -b[:, J] + eb]), np.hstack([c[:, J] + ec, -c[:, J] + ec]),
            np.concatenate([T, T]))


def _toppra_solve(co, s, limits: Limits, act, sd_start=0.0, sd_end=0.0, friction_passes=3,
                  envelope_passes=12, envelope_rtol=1e-6):
    """One toppra solve on grid ``s`` with precomputed coefficients; returns sdot (K+1,) or raises.

    Friction and the speed-torque envelope are linearised about the previous pass's profile
    (the first pass has neither); with friction only, ``friction_passes`` passes; with an
    envelope, passes continue until the profile changes by less than ``envelope_rtol``
    (relative, max over the grid) or ``envelope_passes`` passes.
    """
    toppra = _toppra()
    from toppra.algorithm import TOPPRA
    nj = 3
    acc = np.isfinite(limits.max_acceleration).any()
    env = limits.has_envelope
    eye = np.eye(nj)
    if acc:
        F = np.zeros((4 * nj, 2 * nj))
        F[:nj, :nj], F[nj:2 * nj, :nj] = eye, -eye
        F[2 * nj:3 * nj, nj:], F[3 * nj:, nj:] = eye, -eye
        amax = np.where(np.isfinite(limits.max_acceleration), limits.max_acceleration, 1e12)
        g = np.concatenate([limits.max_torque, limits.max_torque, amax, amax])
    else:
        F = np.vstack([eye, -eye])
        g = np.concatenate([limits.max_torque, limits.max_torque])
    xbound, _ = _xbound(co, limits)
    fric = act is not None and act.has_friction
    sd = None
    passes = max(friction_passes if fric else 1, envelope_passes if env else 1)
    for p in range(passes):
        b, c = co["b"], co["c"]
        if fric and sd is not None:
            db, dc = _friction_terms(act, co, sd)
            b, c = b + db, c + dc
        if acc:
            a_all = np.hstack([co["a"], co["k"]])
            b_all = np.hstack([b, co["j"]])
            c_all = np.hstack([c, np.zeros_like(c)])
        else:
            a_all, b_all, c_all = co["a"], b, c
        F_all, g_all = F, g
        if env and sd is not None:
            a_e, b_e, c_e, g_e = _envelope_terms(limits, co, b, c, sd)
            a_all, b_all, c_all = np.hstack([a_all, a_e]), np.hstack([b_all, b_e]), np.hstack([c_all, c_e])
            m = a_e.shape[1]
            F_all = np.zeros((F.shape[0] + m, F.shape[1] + m))
            F_all[:F.shape[0], :F.shape[1]] = F
            F_all[F.shape[0]:, F.shape[1]:] = np.eye(m)
            g_all = np.concatenate([g, g_e])
        con = _CoefficientConstraint(a_all, b_all, c_all, F_all, g_all, xbound)
        inst = TOPPRA([con], _ToppraPath(_DummyPath()), gridpoints=s, solver_wrapper="seidel")
        interrupts.point("toppra")       # its seidel LPs are solved one grid point at a time from Python
        sdd, sd_new, _, K = inst.compute_parameterization(sd_start, sd_end, return_data=True)
        if sd_new is None or np.any(~np.isfinite(sd_new)):
            return None, K
        sd_prev, sd = sd, np.sqrt(np.maximum(np.asarray(sd_new, float) ** 2, 0.0))
        if env and p >= 1 and p + 1 >= (friction_passes if fric else 1) and \
                np.max(np.abs(sd - sd_prev)) <= envelope_rtol * np.max(sd):
            break
    return sd, None


class _DummyPath(Path):
    """toppra only asks the path for its interval here (coefficients are precomputed)."""

    def evaluate(self, s):
        z = np.zeros((len(np.atleast_1d(s)), 3))
        return z, z, z



def _refine_ends(s, extra: int, width: float = 0.05) -> np.ndarray:
    """``s`` plus ``extra`` points graded geometrically into each end of [0, 1] (within ``width``).

    Used with a speed-torque envelope: from rest sdot rises like sqrt(s), and the envelope's
    sqrt(x) term makes the optimal sddot change fast there; toppra's interpolation
    discretisation is conservative by O(interval) on such a constraint, so the ends get a finer
    grid (measured on the reference cycle with no_load_speed = 8 rad/s: 0.58 % above the
    converged duration on 400 curvature points, 0.29 % with the 2 x 100 extra points).
    """
    if extra < 1:
        return s
    g = width * np.geomspace(1e-4, 1.0, extra)
    return np.unique(np.concatenate([s, g, 1.0 - g]))


def topp(problem, path: Path | None = None, *, grid_points: int = DEFAULTS["grid_points"],
         check_rate: float = DEFAULTS["check_rate"], tolerance: float = DEFAULTS["tolerance"],
         max_retime: int = DEFAULTS["max_retime"], sd_start: float = 0.0, sd_end: float = 0.0,
         limits: Limits | None = None, **_ignored) -> TimingResult:
    """Time-optimal timing of ``path`` (default: the problem's ``[path]``) with toppra.

    Parameters
    ----------
    problem : Problem
    path : Path, optional
    grid_points : int
        Number of toppra grid points (chosen by :func:`curvature_grid`).
    check_rate : float
        Rate of the fine re-check, Hz (at least 10 samples per grid interval are added).
    tolerance : float
        Largest relative limit violation accepted by the re-check.
    max_retime : int
        Re-timing passes allowed.
    sd_start, sd_end : float
        Path velocity at the ends, 1/s (0: at rest).
    limits : Limits, optional
        Default: from the problem's actuators.

    Raises
    ------
    InfeasibleError
        Zero-length path, singular posture on the path, or no feasible timing (names the
        joint, s, posture, need and limit).
    """
    t0 = time.perf_counter()
    model, path, act, limits = fixed_path_inputs(problem, path, limits)
    s = curvature_grid(path, int(grid_points))
    if limits.has_envelope:
        s = _refine_ends(s, int(grid_points) // 4)
    co = coefficients(model, path, s)
    _check_rest_ends(co, s, limits, sd_start, sd_end)
    scale = {"torque": np.ones(3), "speed": np.ones(3), "acceleration": np.ones(3), "envelope": np.ones(3)}
    nominal = None
    history = []
    for it in range(max_retime + 1):
        lim = limits.scaled(scale["torque"], scale["speed"], scale["acceleration"], scale["envelope"])
        sd, K = _toppra_solve(co, s, lim, act, sd_start, sd_end)
        if sd is None:
            if it == 0:
                raise _diagnose(co, s, lim, K)
            raise SolverError(f"toppra failed after tightening the limits by {_tightening(scale)}", status="retime")
        traj = PathTrajectory(path, s, sd)
        chk = check_trajectory(model, traj, limits, rate=check_rate)
        if nominal is None:
            nominal = traj.duration
        history.append({"duration_s": traj.duration, "violation": chk.max_violation, "worst": chk.worst})
        if chk.max_violation <= tolerance:
            break
        for kind, ratio in chk.ratios.items():
            scale[kind] = tightened_scale(scale[kind], ratio, kind, tolerance)
    ok = chk.max_violation <= tolerance
    msg = (f"time-optimal timing: {traj.duration:.4f} s on {len(s)} grid points; fine re-check "
           f"({chk.n_samples} samples) max violation {100 * chk.max_violation:.3g} % "
           f"(tolerance {100 * tolerance:.3g} %)")
    if it:
        msg += f"; re-timed {it} time(s), limits tightened by {_tightening(scale)}, cost " \
               f"{traj.duration - nominal:.4g} s ({100 * (traj.duration / nominal - 1):.3g} %)"
    if not ok:
        msg = "FAILED: " + msg + f"; worst: {chk.worst}"
    return TimingResult(ok, msg, "topp", traj.duration, traj, chk.max_violation, chk.max_abs_torque,
                        chk.max_abs_joint_rate, limits, time.perf_counter() - t0, nominal,
                        traj.duration - nominal, it,
                        {"grid_points": len(s), "check_samples": chk.n_samples, "history": history,
                         "worst": chk.worst, "solver": "toppra seidel, interpolation discretisation"})


def _tightening(scale) -> str:
    parts = []
    for kind, sc in scale.items():
        for j, v in enumerate(sc):
            if v < 1:
                parts.append(f"{kind}[{j}] {100 * (1 - v):.3g} %")
    return ", ".join(parts) or "nothing"


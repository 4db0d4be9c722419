"""LQR on the linearised coupled plant at home, and its comparison with the diagonal PD.

:func:`design_lqr` runs ``control.dlqr`` on the joint-space error dynamics at rest sampled at the
control rate, with the actuator lag and the ticks of delay as extra states
(:func:`delay_augmented`), weights :func:`lqr_weights` matched to a bandwidth;
:func:`lqr_comparison` compares its PD part and its full-state law with the designed diagonal
PD over the surveyed postures (poles, bandwidths, margins, predicted offset recovery).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..trajectory import HoldReference
from ..imports import python_control
from .plant import _continuous_plant, _zoh
from .predict import LoopSettings, predict_response, step_metrics
from .survey import InertiaSurvey, coupled_closed_loop, dominant_pole_stats
from .target import DEFAULT_DAMPING, DesignTarget


def delay_augmented(Ad, Bu, delay: int, n: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """The sampled plant with ``delay`` ticks of input delay as extra states, batched over leading axes.

    State ``z_k = (x_k, u_(k-1), ..., u_(k-d))`` (x_k the plant state, e.g. (e, de) or (e, de, tau_a)),
    ``z_(k+1) = A z_k + B u_k``: the torque acting over tick k is u_(k-d), as in :func:`_assemble`
    (the same state ordering). Returns (A (..., nz, nz), B (..., nz, n)).
    """
    Ad, Bu = np.asarray(Ad, float), np.asarray(Bu, float)
    npl = Ad.shape[-1]
    nz = npl + delay * n
    batch = Ad.shape[:-2]
    A = np.zeros(batch + (nz, nz))
    B = np.zeros(batch + (nz, n))
    A[..., :npl, :npl] = Ad
    if delay > 0:
        A[..., :npl, npl + (delay - 1) * n:] = Bu
        B[..., npl:npl + n, :] = np.eye(n)
        for k in range(1, delay):
            A[..., npl + k * n:npl + (k + 1) * n, npl + (k - 1) * n:npl + k * n] = np.eye(n)
    else:
        B[..., :npl, :] = Bu
    return A, B


def _augmented_plant(M_theta, G_theta, friction, target: DesignTarget) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of :func:`delay_augmented` for the joint-space plant at rest postures (batched or one)."""
    M = np.asarray(M_theta, float)
    B = np.broadcast_to(np.diag(np.asarray(friction, float)), M.shape)
    Ac, Bc = _continuous_plant(M, B, np.asarray(G_theta, float), target.actuator_lag)
    Ad, Bd = _zoh(Ac, Bc, target.sample_time)
    return delay_augmented(Ad, Bd[..., :3], target.delay_ticks)


def lqr_weights(M_theta, wn: float, zeta: float, nz: int) -> tuple[np.ndarray, np.ndarray, float]:
    """LQR weights for a bandwidth target: Q = diag(w^4 M, c w^2 M, 0), R = M^-1, c = max(4 zeta^2 - 2, 0).

    In the coordinates xi = M^(1/2) e of the rigid double integrator M e'' = tau the cost
    ``e'Q e + u'R u`` is ``w^4 |xi|^2 + c w^2 |xi'|^2 + |M^(-1/2) tau|^2``: three unit double
    integrators whose continuous LQR closed loop is ``s^2 + w sqrt(2 + c) s + w^2`` each, so w is
    the natural frequency of the dominant poles and ``sqrt(2 + c) / 2`` their damping (at least
    1/sqrt(2): LQR cannot give a double integrator less). The lag and delay states get no weight.

    Parameters
    ----------
    M_theta : ndarray, shape (3, 3)
        Joint-space inertia, kg*m^2.
    wn : float
        rad/s.
    zeta : float
        Requested damping (LQR gives max(zeta, 1/sqrt(2))).
    nz : int
        States of the design model (>= 6).

    Returns
    -------
    Q : ndarray, shape (nz, nz)
    R : ndarray, shape (3, 3)
    c : float
        The weight on the velocity.
    """
    M = np.asarray(M_theta, float)
    c = max(4 * zeta * zeta - 2, 0.0)
    Q = np.zeros((nz, nz))
    Q[:3, :3] = wn ** 4 * M
    Q[3:6, 3:6] = c * wn ** 2 * M
    return Q, np.linalg.inv(M), c


@dataclass(frozen=True)
class LQRDesign:
    """A discrete LQR (``control.dlqr``) on the linearised coupled plant at the home posture.

    The design model is the joint-space error dynamics at rest, ``M_theta e'' + B e' + G_theta e =
    tau``, sampled (zero-order hold) at the control rate, with the actuator lag and the ticks of
    delay of the target as extra states (:func:`delay_augmented`): ``z = (e, de[, tau_a], u_(k-1),
    ..., u_(k-d))``, ``u = -K z`` the torque deviation from the feedforward.

    Attributes
    ----------
    success : bool
    message : str
    K : ndarray, shape (3, nz)
        The dlqr gain on the full design state.
    kp, kd : ndarray, shape (3, 3)
        Its PD part ``K[:, :3]``, ``K[:, 3:6]``: the coupled PD + feedforward law
        ``tau = tau_ff + Kp (theta_ref - theta) + Kd (dtheta_ref - dtheta)``, N*m/rad, N*m*s/rad.
    k_rest : ndarray, shape (3, nz - 6)
        The gains on the lag and delay states, which a PD + feedforward law cannot apply (it keeps
        no memory of its past commands); the "LQR as PD" law drops them.
    Q, R : ndarray
        The weights (:func:`lqr_weights`).
    wn : float
        The weight's natural frequency w, rad/s, chosen so the PD law's smallest per-joint
        closed-loop bandwidth at home equals ``bandwidth_hz``.
    zeta : float
        Damping the weights ask for (``sqrt(2 + c) / 2``).
    bandwidth_hz : float
        The bandwidth w was matched to, Hz.
    riccati : ndarray, shape (nz, nz)
        S of ``control.dlqr``.
    poles : ndarray, complex, shape (nz,)
        Closed-loop poles ``eig(A - B K)`` as ``control.dlqr`` returns them.
    A, B : ndarray
        The design model (nz, nz), (nz, 3).
    """

    success: bool
    message: str
    K: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    k_rest: np.ndarray
    Q: np.ndarray = field(repr=False)
    R: np.ndarray = field(repr=False)
    wn: float = float("nan")
    zeta: float = float("nan")
    bandwidth_hz: float = float("nan")
    riccati: np.ndarray = field(default=None, repr=False)
    poles: np.ndarray = field(default=None, repr=False)
    A: np.ndarray = field(default=None, repr=False)
    B: np.ndarray = field(default=None, repr=False)


def _dlqr(A, B, Q, R):
    control = python_control()
    K, S, E = control.dlqr(A, B, Q, R)
    return np.asarray(K, float), np.asarray(S, float), np.asarray(E, complex)


def _diagonal_bandwidths(cl: dict, ts: float) -> np.ndarray:
    """-3 dB bandwidth (rad/s) of each theta_j / theta_ref_j of a closed loop from :func:`_assemble`, (n,).

    nan where the gain never drops 3 dB below its DC value before Nyquist (or at once).
    """
    from scipy.optimize import brentq
    A, Br, C = cl["A"], cl["Br"], cl["Cth"]
    nx = A.shape[-1]

    def G(w):
        z = np.exp(1j * np.atleast_1d(np.asarray(w, float)) * ts)
        x = np.linalg.solve(z[:, None, None] * np.eye(nx) - A, np.broadcast_to(Br.astype(complex), (len(z),) + Br.shape))
        return np.abs(np.diagonal(C @ x, axis1=1, axis2=2))          # (len(w), n)

    nyq = math.pi / ts
    w = np.geomspace(nyq * 1e-5, nyq, 500)          # a bracket; brentq polishes it
    g0 = G(0.0)[0]
    mag = G(w)
    out = np.full(len(g0), np.nan)
    for j in range(len(g0)):
        below = np.nonzero(mag[:, j] < g0[j] / math.sqrt(2))[0]
        if not below.size or below[0] == 0:
            continue
        k = below[0]
        out[j] = brentq(lambda x: G(x)[0, j] - g0[j] / math.sqrt(2), w[k - 1], w[k], xtol=1e-10 * w[k])
    return out


def _lqr_pd_home(M, G, friction, K, target):
    """Closed loop at home of the PD part of K run as the sampled PD + feedforward law."""
    return coupled_closed_loop(M[None], G[None], friction, K[:, :3], K[:, 3:6], target, gain_matrices=True)


def design_lqr(M_theta, G_theta, friction, target: DesignTarget, bandwidth_hz: float) -> LQRDesign:
    """LQR gains on the linearised coupled plant at one posture (home), matched to a bandwidth.

    The weights are :func:`lqr_weights` at ``M_theta`` with the target's damping (0.7 when the
    target gives a phase margin instead); their w is found by root finding so that the smallest
    per-joint -3 dB bandwidth of theta / theta_ref, with the PD part of K run as the sampled PD +
    feedforward law (the target's delay and velocity estimator, D on the measurement, the same
    loop the diagonal PD is designed on), equals ``bandwidth_hz``.

    Parameters
    ----------
    M_theta, G_theta : ndarray, shape (3, 3)
        Inertia (kg*m^2) and gravity stiffness (N*m/rad) at the design posture.
    friction : ndarray, shape (3,)
        Viscous friction, N*m*s/rad.
    target : DesignTarget
    bandwidth_hz : float
        Hz (> 0).

    Returns
    -------
    LQRDesign
        ``success`` False (with the reason) when no w meets the bandwidth with a stable PD law.
    """
    from scipy.optimize import brentq
    if not (math.isfinite(bandwidth_hz) and bandwidth_hz > 0):
        raise InputError(f"bandwidth_hz = {bandwidth_hz}: must be a finite number > 0")
    M, G = np.asarray(M_theta, float), np.asarray(G_theta, float)
    friction = np.asarray(friction, float)
    A, B = _augmented_plant(M, G, friction, target)
    nz = A.shape[0]
    zeta = target.damping if target.damping is not None else DEFAULT_DAMPING
    ts = target.sample_time

    def solve(w):
        Q, R, c = lqr_weights(M, w, zeta, nz)
        K, S, E = _dlqr(A, B, Q, R)
        return K, S, E, Q, R, c

    def excess(w):
        K = solve(w)[0]
        cl = _lqr_pd_home(M, G, friction, K, target)
        if np.abs(np.linalg.eigvals(cl["A"][0])).max() >= 1:
            return float("nan")
        bw = _diagonal_bandwidths({"A": cl["A"][0], "Br": cl["Br"][0], "Cth": cl["Cth"]}, ts)
        return float(np.min(bw)) / (2 * math.pi) - bandwidth_hz

    w0 = 2 * math.pi * bandwidth_hz
    grid = w0 * np.geomspace(0.25, 4.0, 9)
    grid = grid[grid < 0.5 * math.pi / ts]
    vals = np.array([excess(w) for w in grid])
    idx = np.nonzero(np.isfinite(vals[:-1]) & np.isfinite(vals[1:]) & (vals[:-1] <= 0) & (vals[1:] >= 0))[0]
    if not idx.size:
        K, S, E, Q, R, c = solve(w0)
        return LQRDesign(False, f"LQR: no weight w in {grid[0]:.4g}..{grid[-1]:.4g} rad/s gives a stable PD law with "
                         f"the bandwidth {bandwidth_hz:g} Hz at home", K, K[:, :3], K[:, 3:6], K[:, 6:], Q, R,
                         float(w0), math.sqrt(2 + c) / 2, float(bandwidth_hz), S, E, A, B)
    k = int(idx[0])
    w = float(brentq(excess, grid[k], grid[k + 1], xtol=1e-10 * grid[k + 1]))
    K, S, E, Q, R, c = solve(w)
    msg = (f"dlqr on the coupled plant at home ({nz} states: e, de"
           + (", tau_a" if target.actuator_lag > 0 else "")
           + (f", {target.delay_ticks} tick(s) of delayed commands" if target.delay_ticks else "")
           + f"), Q = diag(w^4 M, {c:.3g} w^2 M, 0), R = M^-1, w = {w:.5g} rad/s for a {bandwidth_hz:g} Hz bandwidth")
    return LQRDesign(True, msg, K, K[:, :3].copy(), K[:, 3:6].copy(), K[:, 6:].copy(), Q, R, w,
                     math.sqrt(2 + c) / 2, float(bandwidth_hz), S, E, A, B)


def _input_margins(A, B, K, ts) -> tuple[np.ndarray, np.ndarray]:
    """Gain (dB) and phase (deg) margin of each loop broken at the plant input, the others closed.

    The loop ``z+ = A z + B u``, ``u = -K z`` is opened at input j: ``L_j(z) = K_j (zI - A_j)^-1 B_j``
    with ``A_j = A - B_o K_o`` (o: the other inputs, closed). The margins are read from the
    frequency response itself (a dense grid on the unit circle, crossovers polished by root
    finding), with the definitions of :func:`_margins`: PM the smallest over the gain crossovers,
    GM the upper gain margin (smallest 1/|L| at a phase crossover with L < 0 above the lowest gain
    crossover, Nyquist included); inf when a crossover does not exist. (``ss2tf`` of these
    12-state loops, which :func:`_margins` works on, has near-cancelling pole-zero pairs from the
    other two loops and loses the crossovers to round-off.)
    Returns (gm_db (n,), pm_deg (n,)).
    """
    from scipy.optimize import brentq
    n = B.shape[1]
    nx = A.shape[0]
    nyq = math.pi / ts
    w = np.concatenate([np.geomspace(nyq * 1e-5, nyq * (1 - 1e-9), 4000), [nyq]])
    z = np.exp(1j * w * ts)
    gm, pm = np.full(n, np.inf), np.full(n, np.inf)
    for j in range(n):
        o = [i for i in range(n) if i != j]
        Aj = A - B[:, o] @ K[o, :]

        def L(x):
            zz = np.exp(1j * np.atleast_1d(x) * ts)
            return (np.linalg.solve(zz[:, None, None] * np.eye(nx) - Aj, np.broadcast_to(
                B[:, j].astype(complex), (len(zz), nx))[..., None])[..., 0] @ K[j])

        Lw = (np.linalg.solve(z[:, None, None] * np.eye(nx) - Aj,
                              np.broadcast_to(B[:, j].astype(complex), (len(z), nx))[..., None])[..., 0] @ K[j])
        mag = np.abs(Lw)
        gc = np.nonzero(np.diff(np.sign(mag - 1.0)) != 0)[0]
        wgc = [brentq(lambda x: abs(L(x)[0]) - 1.0, w[k], w[k + 1], xtol=1e-12 * w[k + 1]) for k in gc]
        if wgc:
            pm[j] = min((math.degrees(np.angle(L(x)[0])) + 360) % 360 - 180 for x in wgc)
        w_low = min(wgc) if wgc else 0.0
        pc = np.nonzero((np.diff(np.sign(Lw.imag)) != 0) & (w[1:] > w_low))[0]
        cand = []
        for k in pc:
            x = brentq(lambda x: L(x)[0].imag, w[k], w[k + 1], xtol=1e-12 * w[k + 1]) if w[k + 1] < nyq else nyq
            val = L(x)[0]
            if val.real < 0:
                cand.append(1.0 / abs(val))
        if Lw[-1].real < 0 and nyq > w_low:
            cand.append(1.0 / abs(Lw[-1]))
        if cand:
            gm[j] = 20 * math.log10(min(cand))
    return gm, pm


def _law_figures(poles_all, home_cl, open_A, open_B, open_K, survey, ts) -> dict:
    """Pole, bandwidth and margin figures of one law (see :func:`lqr_comparison`)."""
    rho = np.abs(poles_all).max(axis=1)
    dom = dominant_pole_stats(poles_all, ts)
    bw = _diagonal_bandwidths(home_cl, ts) / (2 * math.pi)
    gm, pm = _input_margins(open_A, open_B, open_K, ts)
    worst = int(np.argmax(rho))
    return {"n_postures": int(len(rho)), "max_pole_modulus": float(rho.max()), "worst_posture": survey.psi[worst],
            "home_pole_modulus": float(rho[0]), "median_pole_modulus": float(np.median(rho)),
            "stable_all_postures": bool(rho.max() < 1), "dominant_poles": dom,
            "bandwidth_home_hz": bw, "gain_margin_db": gm, "phase_margin_deg": pm,
            "gain_margin_db_min": float(gm.min()), "phase_margin_deg_min": float(pm.min())}


@dataclass(frozen=True)
class LQRComparison:
    """The LQR design against the designed diagonal PD + feedforward.

    Attributes
    ----------
    design : LQRDesign
    figures : dict
        For each law, "pd" (the designed diagonal PD), "lqr_pd" (the PD part of K, a coupled
        PD + feedforward law, run in the same sampled loop as "pd": the target's delay and velocity
        estimator) and "lqr_state" (u = -K z on the exact design state including the delayed
        commands: the LQR optimum, which a PD + feedforward drive cannot run): the coupled
        closed-loop poles over every surveyed posture (``max_pole_modulus``, ``worst_posture``,
        ``dominant_poles`` as :func:`dominant_pole_stats`, six slowest poles), the per-joint
        bandwidth of theta_j / theta_ref_j at home (Hz), and the gain / phase margins at home
        of each loop broken at the plant input with the other two closed (dB, deg).
    prediction : dict or None
        Recovery from an offset (1 deg on every joint at home) of "pd" and "lqr_pd" by the
        linearised tick-by-tick predictor (:func:`predict_response`): ``overshoot_pct`` and
        ``settling_time`` (s) per joint. Predicted, not simulated: the simulator's PDFeedforward
        takes gain vectors (a diagonal law) only.
    seconds : float
        Wall time of the comparison, s.
    """

    design: LQRDesign
    figures: dict
    prediction: dict | None = None
    seconds: float = float("nan")

    def summary(self) -> dict:
        """The JSON summary's "lqr" entry: gains (3x3 kp, kd; the full K), weights, figures, prediction."""
        d = self.design
        return {"success": d.success, "message": d.message,
                "kp": d.kp, "kd": d.kd, "k_rest": d.K[:, 6:], "K": d.K,
                "weights": {"Q": "diag(w^4 M_theta(home), c w^2 M_theta(home), 0 on lag/delay states)",
                            "R": "M_theta(home)^-1", "wn_rad_s": d.wn, "zeta": d.zeta,
                            "matched_bandwidth_hz": d.bandwidth_hz,
                            "rule": "w chosen so the smallest per-joint bandwidth at home of the LQR's PD part, "
                                    "run as the sampled PD + feedforward law, equals the PD's"},
                "dlqr_poles_re_im": np.column_stack([d.poles.real, d.poles.imag]), "figures": self.figures, "prediction": self.prediction,
                "seconds": self.seconds}


def lqr_comparison(survey: InertiaSurvey, friction, kp, kd, target: DesignTarget, bandwidth_hz: float,
                   model=None, pd_poles=None) -> LQRComparison:
    """Design the LQR at home (:func:`design_lqr`) and compare it with the diagonal PD gains kp, kd.

    Parameters
    ----------
    survey : InertiaSurvey
        Postures (row 0: home) with their M_theta and G_theta.
    friction, kp, kd : ndarray, shape (3,)
        Viscous friction and the designed diagonal PD gains.
    target : DesignTarget
    bandwidth_hz : float
        The bandwidth the LQR is matched to (the PD's), Hz.
    model : ShoulderModel, optional
        When given, the offset recovery of both PD laws is predicted (:func:`predict_response`).
    pd_poles : ndarray, shape (N, nx), optional
        The diagonal PD's coupled poles over the survey if already computed (:func:`coupled_poles`).
    """
    import time
    t0 = time.perf_counter()
    friction, kp, kd = (np.asarray(a, float) for a in (friction, kp, kd))
    ts = target.sample_time
    M0, G0 = survey.M_theta[0], survey.G_theta[0]
    design = design_lqr(M0, G0, friction, target, bandwidth_hz)
    figs = {}
    for name, Kp, Kd, mat in (("pd", kp, kd, False), ("lqr_pd", design.kp, design.kd, True)):
        if name == "pd" and pd_poles is not None:
            poles = np.asarray(pd_poles)
            cl = coupled_closed_loop(M0[None], G0[None], friction, Kp, Kd, target, gain_matrices=mat)
        else:
            cl = coupled_closed_loop(survey.M_theta, survey.G_theta, friction, Kp, Kd, target, gain_matrices=mat)
            poles = np.linalg.eigvals(cl["A"])
        ol = coupled_closed_loop(M0[None], G0[None], friction, Kp, Kd, target, open_loop=True, gain_matrices=mat)
        home = {"A": cl["A"][0], "Br": cl["Br"][0], "Cth": cl["Cth"]}
        Ky = ol["C"] if ol["C"].ndim == 2 else ol["C"][0]        # u = -Ky X (unbatched with fixed gains)
        figs[name] = _law_figures(poles, home, ol["A"][0], ol["B"][0], Ky, survey, ts)
    A_all, B_all = _augmented_plant(survey.M_theta, survey.G_theta, friction, target)
    K = design.K
    Acl = A_all - B_all @ K
    nz = K.shape[1]
    Cth = np.zeros((3, nz))
    Cth[:, :3] = np.eye(3)
    home = {"A": Acl[0], "Br": B_all[0] @ K[:, :3], "Cth": Cth}
    figs["lqr_state"] = _law_figures(np.linalg.eigvals(Acl), home, design.A, design.B, K, survey, ts)
    prediction = None
    if model is not None:
        prediction = _predict_offsets(model, target, {"pd": (kp, kd), "lqr_pd": (design.kp, design.kd)})
    return LQRComparison(design, figs, prediction, time.perf_counter() - t0)


def _predict_offsets(model, target: DesignTarget, laws: dict, offset_deg: float = 1.0,
                     horizon: float = 0.4) -> dict:
    """Offset recovery at home (``offset_deg`` on every joint) of each law by :func:`predict_response`."""
    exact = target.velocity == "exact" and target.delay_ticks == 0
    loop = LoopSettings(target.rate_hz, target.delay_ticks, exact, (0.0, 0.0, 0.0), target.velocity_filter_hz,
                        target.actuator_lag)
    off = np.linalg.solve(model.np.velocity_map(np.zeros(3)), np.full(3, math.radians(offset_deg)))
    ref = HoldReference((0.0, 0.0, 0.0), horizon)
    out = {"case": f"offset of {offset_deg:g} deg on every joint at home", "horizon_s": horizon}
    for name, (Kp, Kd) in laws.items():
        pred = predict_response(model, model, ref, Kp, Kd, loop, horizon, off)
        m = [step_metrics(pred["t"], pred["e"][:, j], pred["e"][0, j]) for j in range(3)]
        out[name] = {"overshoot_pct": [x["overshoot_pct"] for x in m], "settling_time": [x["settling_time"] for x in m]}
    return out

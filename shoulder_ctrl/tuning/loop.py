"""The sampled PD loop of one joint: assembly, frequency response, margins, poles.

The sampled loop (:class:`SampledLoop`) is the law a servo drive runs at every tick k::

    v_k = a v_(k-1) + (1 - a) (theta_k - theta_(k-1)) / T_s     velocity from differences
    u_k = Kp (theta_ref - theta_k) - Kd v_k                      (the PD of PD + feedforward)
    tau(t) = u_(k - d)   on  [k T_s, (k+1) T_s)                  d ticks of delay, zero-order hold

(``a = exp(-2 pi f_v T_s)`` for a velocity filter of cutoff f_v, ``a = 0`` without one; with
``velocity = "exact"`` v_k is the true joint rate). Feedforward cancels the nominal dynamics
along the reference, so the loop above is the error dynamics: its step response is the response
to a set-point step with the derivative acting on the measurement (equivalently the recovery
from an initial offset), and the loop transfer function broken at the plant input,
``L(z) = z^-d (Kp + Kd D(z)) P(z)``, gives the margins (:func:`_margins`, the figures in
:class:`LoopFigures`). :func:`_assemble` builds the matrices of this loop, batched, for one
joint or for the coupled 3-DOF loop (:mod:`.survey`).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..imports import python_control
from .plant import JointPlant, _discrete_matrices


def _assemble(Ad, Bd, Bw, n, ts, delay, kp, kd, velocity, alpha, open_loop=False, gain_matrices=False):
    """Matrices of the sampled loop (see the module docstring), batched over Ad's leading axes.

    Gains are per-joint vectors (n,) (or (..., n) per batch element) of a diagonal law; with
    ``gain_matrices=True`` they are full (n, n) (or (..., n, n)) matrices of a coupled law.

    Closed loop (``open_loop=False``): X_(k+1) = A X_k + Br r_k + Bw w_k, theta_k = Cth X_k,
    u_k = Kp r_k + Ku X_k. Open loop (broken at the input of the delay line): X_(k+1) = A X_k +
    B u_in, y = Cy X_k, with L = y / u_in (negative feedback closes it).
    Returns a dict of arrays.
    """
    npl = Ad.shape[-1]
    batch = Ad.shape[:-2]
    eye = np.eye(n)
    diff = velocity == "difference"
    off = npl + delay * n
    i_prev = (off, off + n) if diff else None
    off += n if diff else 0
    i_vf = (off, off + n) if (diff and alpha > 0) else None
    off += n if i_vf else 0
    nx = off
    Cth = np.zeros((n, nx))
    Cth[:, :n] = eye
    if diff:
        Ep = np.zeros((n, nx))
        Ep[:, i_prev[0]:i_prev[1]] = eye
        Cv = (1 - alpha) / ts * (Cth - Ep)
        if i_vf:
            Cv[:, i_vf[0]:i_vf[1]] += alpha * eye
    else:
        Cv = np.zeros((n, nx))
        Cv[:, n:2 * n] = eye
    # gains (n,) or, per batch element (gain scheduling), (..., n): diagonal matrices (..., n, n)
    kp, kd = np.asarray(kp, float), np.asarray(kd, float)
    if gain_matrices:
        if kp.shape[-2:] != (n, n) or kd.shape[-2:] != (n, n):
            raise InputError(f"gain matrices of shapes {kp.shape}, {kd.shape}: must end in ({n}, {n})")
        Kp, Kd = kp, kd
    else:
        Kp = (np.broadcast_to(kp, kp.shape[:-1] + (n,)) if kp.ndim else np.full(n, float(kp)))[..., :, None] * eye
        Kd = (np.broadcast_to(kd, kd.shape[:-1] + (n,)) if kd.ndim else np.full(n, float(kd)))[..., :, None] * eye
    Ky = Kp @ Cth + Kd @ Cv                      # u = Kp r - Ky X
    A = np.zeros(batch + (nx, nx))
    Bin = np.zeros(batch + (nx, n))              # where the command enters
    Bwx = np.zeros(batch + (nx, n))
    A[..., :npl, :npl] = Ad
    Bwx[..., :npl, :] = Bw
    if delay > 0:
        A[..., :npl, npl + (delay - 1) * n:npl + delay * n] = Bd
        Bin[..., npl:npl + n, :] = eye
        for k in range(1, delay):
            A[..., npl + k * n:npl + (k + 1) * n, npl + (k - 1) * n:npl + k * n] = eye
    else:
        Bin[..., :npl, :] = Bd
    if diff:
        A[..., i_prev[0]:i_prev[1], :] = Cth
    if i_vf:
        A[..., i_vf[0]:i_vf[1], :] = Cv
    out = {"Cth": Cth, "Cv": Cv, "Ky": Ky, "nx": nx}
    if open_loop:
        out.update(A=A, B=Bin, C=Ky)
        return out
    out.update(A=A - Bin @ Ky, Br=Bin @ Kp, Bw=Bwx)
    return out


def _freq(A, B, C, z):
    """C (zI - A)^-1 B for SISO matrices at the complex points z (any shape)."""
    z = np.asarray(z, complex)
    nx = A.shape[0]
    M = z.reshape(-1, 1, 1) * np.eye(nx) - A
    x = np.linalg.solve(M, np.broadcast_to(B.astype(complex), (M.shape[0],) + B.shape))
    return (C @ x)[:, 0, 0].reshape(z.shape)


@dataclass(frozen=True)
class LoopFigures:
    """Figures of one sampled SISO loop.

    Attributes
    ----------
    inertia : float
        kg*m^2 (1 for computed torque).
    kp, kd : float
    gain_margin_db, phase_margin_deg : float
        From ``control.stability_margins`` of L (see :func:`_margins`: the upper gain margin; inf
        when the margin does not exist).
    gain_crossover_hz, phase_crossover_hz : float
    bandwidth_hz : float
        -3 dB bandwidth of the position step response's transfer function, Hz.
    overshoot_pct, settling_time, rise_time, peak_time : float
        ``control.step_info`` of the step response (2 % settling), %, s.
    spectral_radius : float
        Largest closed-loop pole modulus (< 1: stable).
    dominant_damping, dominant_wn_hz : float
        Damping ratio and natural frequency of the slowest closed-loop pole(s), via s = ln(z)/T_s.
    poles : ndarray, complex
    """

    inertia: float
    kp: float
    kd: float
    gain_margin_db: float
    phase_margin_deg: float
    gain_crossover_hz: float
    phase_crossover_hz: float
    bandwidth_hz: float
    overshoot_pct: float
    settling_time: float
    rise_time: float
    peak_time: float
    spectral_radius: float
    dominant_damping: float
    dominant_wn_hz: float
    poles: np.ndarray = field(repr=False)

    @property
    def stable(self) -> bool:
        return bool(self.spectral_radius < 1.0)

    def as_dict(self) -> dict:
        d = {k: getattr(self, k) for k in ("inertia", "kp", "kd", "gain_margin_db", "phase_margin_deg",
                                           "gain_crossover_hz", "phase_crossover_hz", "bandwidth_hz",
                                           "overshoot_pct", "settling_time", "rise_time", "peak_time",
                                           "spectral_radius", "dominant_damping", "dominant_wn_hz")}
        d["stable"] = self.stable
        return d


def _clean_tf(sys):
    """A SISO ``control.TransferFunction`` of ``sys`` without round-off leading coefficients.

    ``ss2tf`` leaves leading numerator coefficients of order 1e-16 where the true ones are
    zero; they raise the polynomial degree that ``stability_margins`` works on and move its
    crossovers (by 0.06 deg of phase margin on the default design). They are dropped here.
    """
    control = python_control()
    tf = control.ss2tf(sys) if not isinstance(sys, control.TransferFunction) else sys
    num = np.atleast_1d(np.asarray(tf.num[0][0], float))
    den = np.atleast_1d(np.asarray(tf.den[0][0], float))
    scale = den[0]
    num, den = num / scale, den / scale
    tol = 1e-10 * max(np.abs(num).max(), 1e-300)
    k = 0
    while k < len(num) - 1 and abs(num[k]) < tol:
        k += 1
    return control.tf(num[k:], den, tf.dt)


def _margins(sys):
    """(gm, pm, wpc, wgc) of a discrete SISO loop from ``control.stability_margins``.

    ``sys`` is converted to a cleaned transfer function (:func:`_clean_tf`). pm is the smallest
    phase margin over the gain crossovers (deg) and wgc its frequency (rad/s). gm is the *upper*
    gain margin, the factor by which the loop gain can grow: the smallest 1/|L| over the phase
    crossovers above the lowest gain crossover. Crossovers at w -> 0 (a double integrator's
    phase starts at -180 deg) are left out, and the Nyquist frequency, where L(-1) is real and
    which ``stability_margins`` does not list, is added when L(-1) < 0. gm = inf when no
    crossover exists.
    """
    import warnings

    control = python_control()
    from scipy.optimize import newton
    tf = _clean_tf(sys)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        warnings.simplefilter("ignore", UserWarning)
        gms, pms, _, wpcs, wgcs, _ = control.stability_margins(tf, returnall=True, method="poly")
    gms, pms, wpcs, wgcs = (np.atleast_1d(np.asarray(a, float)) for a in (gms, pms, wpcs, wgcs))
    # polish the crossovers on the frequency response itself (the polynomial roots carry round-off)
    num, den, ts = np.asarray(tf.num[0][0], float), np.asarray(tf.den[0][0], float), tf.dt
    L = lambda w: np.polyval(num, np.exp(1j * w * ts)) / np.polyval(den, np.exp(1j * w * ts))

    def polish(f, w0):
        try:
            w = float(newton(f, w0, tol=1e-13 * max(w0, 1.0), maxiter=50))
        except (RuntimeError, OverflowError):
            return w0
        return w if abs(w - w0) < 1e-3 * max(w0, 1.0) else w0

    wgcs = np.array([polish(lambda w: abs(L(w)) - 1.0, w) for w in wgcs])
    pms = np.array([(math.degrees(np.angle(L(w))) + 360) % 360 - 180 for w in wgcs])
    wpcs = np.array([polish(lambda w: L(w).imag, w) if 0 < w < math.pi / ts * (1 - 1e-9) else w for w in wpcs])
    gms = np.array([1.0 / abs(L(w)) if w > 0 else g for w, g in zip(wpcs, gms)])
    if wgcs.size:
        k = int(np.argmin(pms))
        pm, wgc = float(pms[k]), float(wgcs[k])
        w_low = float(wgcs.min())
    else:
        pm, wgc, w_low = math.inf, math.nan, 0.0
    keep = wpcs > w_low
    cand = list(zip(gms[keep], wpcs[keep]))
    l_nyq = complex(tf(-1.0 + 0j, warn_infinite=False))
    if l_nyq.real < 0 and abs(l_nyq.imag) <= 1e-9 * abs(l_nyq):
        cand.append((1.0 / abs(l_nyq), math.pi / tf.dt))
    if cand:
        gm, wpc = min(cand)
    else:
        gm, wpc = math.inf, math.nan
    return float(gm), pm, float(wpc), wgc


def pole_frequency(z, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Natural frequency (rad/s) and damping ratio of discrete poles z via s = ln(z) / T_s.

    Poles at z = 0 (pure delays) get w_n = inf, zeta = 1.
    """
    z = np.asarray(z, complex)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.log(z) / ts
        wn = np.abs(s)
        zeta = np.where(np.isfinite(wn) & (wn > 0), -s.real / wn, 1.0)
    wn = np.where(np.abs(z) == 0, np.inf, wn)
    return wn, zeta


class SampledLoop:
    """The sampled PD loop of one joint (see the module docstring) with given gains.

    Parameters
    ----------
    plant : JointPlant
    kp, kd : float
        N*m/rad, N*m*s/rad (or 1/s^2, 1/s on a unit-inertia plant).
    velocity : {"difference", "exact"}
    filter_pole : float
        a of the velocity filter, 0 <= a < 1.
    """

    def __init__(self, plant: JointPlant, kp: float, kd: float, velocity: str = "difference",
                 filter_pole: float = 0.0):
        self.plant, self.kp, self.kd = plant, float(kp), float(kd)
        self.velocity, self.filter_pole = velocity, float(filter_pole)
        self.ts = plant.sample_time
        self._Ad, Bd = _discrete_matrices(plant)   # control.c2d(..., "zoh")
        self._Bu, self._Bw = Bd[:, :1], Bd[:, 1:]

    @functools.cached_property
    def _cl(self) -> dict:
        return _assemble(self._Ad, self._Bu, self._Bw, 1, self.ts, self.plant.delay_ticks, self.kp, self.kd,
                         self.velocity, self.filter_pole)

    @functools.cached_property
    def _ol(self) -> dict:
        return _assemble(self._Ad, self._Bu, self._Bw, 1, self.ts, self.plant.delay_ticks, self.kp, self.kd,
                         self.velocity, self.filter_pole, open_loop=True)

    # --- numpy views -------------------------------------------------------------
    def poles(self) -> np.ndarray:
        """Closed-loop poles (complex), from the closed-loop state matrix."""
        return np.linalg.eigvals(self._cl["A"])

    def spectral_radius(self) -> float:
        return float(np.abs(self.poles()).max())

    def loop_response(self, omega) -> np.ndarray:
        """L(e^(j omega T_s)) at the angular frequencies ``omega`` (rad/s)."""
        ol = self._ol
        return _freq(ol["A"], ol["B"], ol["C"], np.exp(1j * np.asarray(omega) * self.ts))

    def step_response_gain(self, omega) -> np.ndarray:
        """theta / theta_ref at the angular frequencies ``omega`` (rad/s)."""
        cl = self._cl
        return _freq(cl["A"], cl["Br"], cl["Cth"], np.exp(1j * np.asarray(omega) * self.ts))

    def bandwidth(self) -> float:
        """-3 dB bandwidth of theta / theta_ref, rad/s (nan if it never drops 3 dB below Nyquist)."""
        from scipy.optimize import brentq
        nyq = math.pi / self.ts
        w = np.geomspace(nyq * 1e-6, nyq, 1500)
        g0 = abs(self.step_response_gain(np.array([0.0]))[0])
        mag = np.abs(self.step_response_gain(w))
        below = np.nonzero(mag < g0 / math.sqrt(2))[0]
        if not below.size or below[0] == 0:
            return float("nan")
        k = below[0]
        f = lambda x: abs(self.step_response_gain(np.array([x]))[0]) - g0 / math.sqrt(2)
        return float(brentq(f, w[k - 1], w[k], xtol=1e-10 * w[k]))

    # --- python-control views -------------------------------------------------------
    def loop_system(self):
        """L(z) as a discrete ``control.StateSpace`` (loop broken at the plant input)."""
        control = python_control()
        ol = self._ol
        return control.ss(ol["A"], ol["B"], ol["C"], np.zeros((1, 1)), self.ts)

    def step_system(self):
        """theta / theta_ref of the closed loop as a discrete ``control.StateSpace``."""
        control = python_control()
        cl = self._cl
        return control.ss(cl["A"], cl["Br"], cl["Cth"], np.zeros((1, 1)), self.ts)

    def disturbance_system(self):
        """theta / w (torque disturbance at the joint) of the closed loop, rad/(N*m)."""
        control = python_control()
        cl = self._cl
        return control.ss(cl["A"], cl["Bw"], cl["Cth"], np.zeros((1, 1)), self.ts)

    def figures(self) -> LoopFigures:
        """Margins (``control.stability_margins``), step figures (``control.step_info``), bandwidth, poles."""
        control = python_control()
        poles = self.poles()
        rho = float(np.abs(poles).max())
        gm, pm, wpc, wgc = _margins(self.loop_system())
        gm_db = 20 * math.log10(gm) if np.isfinite(gm) and gm > 0 else float("inf")
        if rho < 1:
            T = max(20 * self._slowest_time_constant(poles), 40 * self.ts)
            T = min(T, 2e5 * self.ts)
            info = control.step_info(self.step_system(), T=np.arange(0, T, self.ts))
            os_, st, rt, pt = info["Overshoot"], info["SettlingTime"], info["RiseTime"], info["PeakTime"]
        else:
            os_ = st = rt = pt = float("nan")
        wn, zeta = pole_frequency(poles, self.ts)
        slow = np.abs(poles) >= np.abs(poles).max() - 1e-9
        return LoopFigures(
            inertia=self.plant.inertia, kp=self.kp, kd=self.kd,
            gain_margin_db=float(gm_db), phase_margin_deg=float(pm) if np.isfinite(pm) else float("inf"),
            gain_crossover_hz=float(wgc) / (2 * math.pi), phase_crossover_hz=float(wpc) / (2 * math.pi),
            bandwidth_hz=self.bandwidth() / (2 * math.pi),
            overshoot_pct=float(os_), settling_time=float(st), rise_time=float(rt), peak_time=float(pt),
            spectral_radius=rho, dominant_damping=float(np.min(zeta[slow])),
            dominant_wn_hz=float(np.min(wn[slow])) / (2 * math.pi), poles=poles)

    def _slowest_time_constant(self, poles) -> float:
        r = np.abs(poles)
        r = r[(r > 0) & (r < 1)]
        if not r.size:
            return self.ts
        return float(self.ts / -np.log(r.max()))

    def characteristic_terms(self, z) -> tuple[complex, complex]:
        """(Lp(z), Ld(z)) with L = Kp Lp + Kd Ld: the loop's Kp and Kd parts at a point z."""
        ol = self._ol
        x = np.linalg.solve(z * np.eye(ol["A"].shape[0]) - ol["A"], ol["B"].astype(complex))
        return complex((ol["Cth"] @ x)[0, 0]), complex((ol["Cv"] @ x)[0, 0])


def joint_loop(target, inertia: float, friction: float, kp: float, kd: float) -> SampledLoop:
    """The sampled loop of one joint with the target's sampling, delay, lag and velocity estimator.

    Parameters
    ----------
    target : DesignTarget
    inertia : float
        Effective inertia at the joint, kg*m^2 (1 for computed torque).
    friction : float
        Viscous friction, N*m*s/rad (0 for computed torque).
    kp, kd : float
        N*m/rad, N*m*s/rad (1/s^2, 1/s on the unit-inertia plant).

    Returns
    -------
    SampledLoop
    """
    plant = JointPlant(float(inertia), float(friction), target.actuator_lag, target.sample_time, target.delay_ticks)
    return SampledLoop(plant, kp, kd, target.velocity, target.filter_pole)

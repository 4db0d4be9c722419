"""From measured joint angles and torques to base parameters, their standard deviations and a validation.

Per file (:func:`prepare`):

1. **Filter**: a Butterworth low-pass of order ``order`` run forwards and backwards
   (``scipy.signal.filtfilt``: zero phase, so angles and torques keep their timing) on the unwrapped
   joint angles and, identically, on the torques (and on the drive's velocities when given). The
   cut-off, unless given: twice the highest frequency at which the angles' power spectrum exceeds
   ``1000 x`` its noise floor (the median power over the upper half of the band), within
   [0.2 Hz, 0.4 x Nyquist].
2. **Derivatives**: central differences (``numpy.gradient``) of the filtered angles (or velocities).
   The regressor's Coulomb columns tanh(dtheta_j / eps) are filtered by the same filter (the torque is
   linear in the parameters, so the filtered torque is the filtered regressor times them): the measured
   torque's step at a speed reversal is smoothed by the filter, and so is the column's.
3. **Samples**: ``edge`` cut-off periods dropped at both ends (the filter's transients), then one
   sample every fs / (``decimation`` x cut-off) (the filtered signals are band-limited, so the kept
   residuals are nearly uncorrelated and the standard deviations below honest); postures whose
   smallest singularity measure is below ``singularity_margin`` dropped; with ``min_speed`` a joint's
   equation dropped where its |dtheta| is below it (a speed reversal, where Coulomb friction is
   ill-defined).
4. **Task coordinates**: psi by the forward kinematics (Newton from the previous sample, the first
   from ``psi_guess``), dpsi = K^-1 dtheta, ddpsi = K^-1 (ddtheta - dK/dt dpsi).

Then (:func:`identify`) tau = Y_b(psi, dpsi, ddpsi) beta over every kept equation of every file:

* ordinary least squares, each joint's residual standard deviation sigma_j, then weighted least squares
  with weights 1 / sigma_j (Gautier & Khalil); the covariance s^2 (Y_w^T Y_w)^-1 with s^2 the weighted
  residual variance per degree of freedom, the standard deviations its diagonal's roots;
* identifiability: the singular values of Y_w with its columns scaled by their RMS over random regular
  states (what a generic motion excites; unit-norm columns would make a column the data barely excite
  look as good as any); a direction with s_k < s_max / ``max_condition`` is not identified by the data: the base parameters that make up such
  directions (|component| > 0.3) are reported as unidentifiable (standard deviation inf), the estimate
  is the minimum-norm one in the scaled coordinates and the physically consistent set takes the nominal
  values along those directions (:mod:`.consistent`); a base parameter whose standard deviation times
  that column RMS (the torque its uncertainty could make on a generic motion) exceeds
  ``max_torque_uncertainty`` x the largest max_torque is reported unidentifiable as well;
* the physically consistent set (:func:`shoulder_ctrl.identification.consistent.consistent_parameters`).

:func:`validate` predicts a second file's torques with the nominal and the identified model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import ConvergenceError, InputError
from ..parametric import N_INERTIAL
from .data import Measurements

#: index of joint 1's Coulomb friction in pi (then joints 2, 3)
COULOMB = N_INERTIAL - 3


@dataclass(frozen=True)
class IdentifySettings:
    """Processing and estimation settings (see the module docstring). Units: Hz, rad, rad/s.

    Parameters
    ----------
    cutoff : float or None
        Low-pass cut-off, Hz (None: from the data).
    order : int
        Butterworth order (run twice: the amplitude response is squared).
    decimation : float
        Kept samples per cut-off period... as a rate: kept rate = decimation x cut-off.
    edge : float
        Cut-off periods dropped at each end.
    singularity_margin : float
        Least singularity measure of a kept posture.
    min_speed : float
        rad/s: a joint's equation is dropped where |dtheta_j| is below (0: keep every one).
    max_condition : float
        Directions of the column-scaled weighted regressor with s_k < s_max / max_condition are unidentified.
    max_torque_uncertainty : float
        A base parameter whose standard deviation times its column's RMS over random regular states (the
        torque its uncertainty could make on a generic motion) exceeds this fraction of the largest
        max_torque is unidentified too.
    psi_guess : tuple of 3 float
        The forward kinematics' first guess (the data's start posture), rad.
    consistent : bool
        Compute the physically consistent set (an SDP).
    """

    cutoff: float | None = None
    order: int = 4
    decimation: float = 2.5
    edge: float = 2.0
    singularity_margin: float = 0.05
    min_speed: float = 0.0
    max_condition: float = 1e4
    max_torque_uncertainty: float = 0.03
    psi_guess: tuple = (0.0, 0.0, 0.0)
    consistent: bool = True

    def __post_init__(self):
        def rule(name, ok, text):
            if not ok:
                raise InputError(f"{name} = {getattr(self, name)!r}: {text}")
        rule("cutoff", self.cutoff is None or (_num(self.cutoff) and self.cutoff > 0), "must be > 0 Hz")
        rule("order", isinstance(self.order, int) and 1 <= self.order <= 8, "must be an integer in [1, 8]")
        rule("decimation", _num(self.decimation) and 2 <= self.decimation <= 1e4, "must be in [2, 1e4]")
        rule("edge", _num(self.edge) and 0 <= self.edge <= 100, "must be in [0, 100] cut-off periods")
        rule("singularity_margin", _num(self.singularity_margin) and 0 <= self.singularity_margin < 1,
             "must be in [0, 1)")
        rule("min_speed", _num(self.min_speed) and self.min_speed >= 0, "must be >= 0 rad/s")
        rule("max_condition", _num(self.max_condition) and self.max_condition > 1, "must be > 1")
        rule("max_torque_uncertainty", _num(self.max_torque_uncertainty) and self.max_torque_uncertainty > 0,
             "must be > 0 (a fraction of max_torque)")
        g = np.asarray(self.psi_guess, float)
        rule("psi_guess", g.shape == (3,) and np.all(np.isfinite(g)), "must be 3 finite angles, rad")


def _num(x) -> bool:
    return isinstance(x, (int, float, np.floating, np.integer)) and not isinstance(x, bool) and math.isfinite(x)


@dataclass(frozen=True)
class Prepared:
    """One file, filtered, differentiated and selected (every array has n rows).

    Attributes
    ----------
    path : str
    cutoff : float
        Hz.
    t : (n,) s
    psi, dpsi, ddpsi : (n, 3)
        rad, rad/s, rad/s^2.
    dtheta : (n, 3)
        rad/s.
    tau : (n, 3)
        Filtered measured torques, N*m.
    use : (n, 3) bool
        Which joint equations are kept.
    rows_read, rows_kept : int
    coulomb : (n, 3)
        tanh(dtheta / eps) filtered like the torques (the Coulomb columns of the regressor).
    """

    path: str
    cutoff: float
    t: np.ndarray
    psi: np.ndarray
    dpsi: np.ndarray
    ddpsi: np.ndarray
    dtheta: np.ndarray
    tau: np.ndarray
    use: np.ndarray
    rows_read: int
    rows_kept: int
    coulomb: np.ndarray | None = None


def choose_cutoff(theta: np.ndarray, rate: float) -> float:
    """The cut-off from the angles' spectrum (module docstring), Hz. ``theta`` (N, 3) rad, ``rate`` Hz."""
    n = len(theta)
    x = theta - np.linspace(theta[0], theta[-1], n)         # no ramp: the spectrum of a periodic-like signal
    P = (np.abs(np.fft.rfft(x * np.hanning(n)[:, None], axis=0)) ** 2).sum(axis=1)
    f = np.fft.rfftfreq(n, 1.0 / rate)
    floor = np.median(P[len(P) // 2:]) if len(P) > 4 else 0.0
    above = np.flatnonzero(P[1:] > 1000 * max(floor, 1e-300)) + 1
    f_sig = f[above[-1]] if above.size else f[1]
    return float(np.clip(2 * f_sig, 0.2, 0.4 * rate / 2))


#: a measured torque beyond this many times the problem's largest max_torque is refused (a corrupt sample)
MAX_TORQUE_FACTOR = 10.0
#: a joint angle moving more in one sample than this many times the problem's largest max_speed allows is
#: refused (a corrupt sample: the filter would spread it over the neighbouring equations)
MAX_SPEED_FACTOR = 10.0
#: a joint angle reading beyond this, rad (160 turns), is refused: no reading of these joints, wrapped or
#: multi-turn; and unwrapping (np.unwrap) a cell like 1e300 cancels it to an ordinary-looking angle
MAX_ANGLE = 1000.0


def prepare(model, meas: Measurements, settings: IdentifySettings) -> Prepared:
    """Filter, differentiate and select one file's samples (module docstring, steps 1-4)."""
    from scipy.signal import butter, filtfilt
    rate = meas.rate
    cutoff = settings.cutoff if settings.cutoff is not None else choose_cutoff(np.unwrap(meas.theta, axis=0), rate)
    if not cutoff < rate / 2:
        raise InputError(f"{meas.path}: cutoff = {cutoff:g} Hz: must be below the Nyquist frequency "
                         f"{rate / 2:g} Hz of the file's {rate:g} Hz")
    limit = MAX_TORQUE_FACTOR * float(np.max(model.mechanism.actuators.max_torque))
    big = np.argwhere(~(np.abs(meas.tau) <= limit))
    if big.size:         # (a 1e300 spike overflowed the SDP into a native solver's panic)
        k, j = (int(v) for v in big[0])
        raise InputError(f"{meas.path}: data row {k + 1}, column 'tau{j + 1}': {meas.tau[k, j]:.6g} N*m is beyond "
                         f"{MAX_TORQUE_FACTOR:g} x max_torque = {limit:g} N*m: not a torque these drives make")
    far = np.argwhere(~(np.abs(meas.theta) <= MAX_ANGLE))
    if far.size:
        k, j = (int(v) for v in far[0])
        raise InputError(f"{meas.path}: data row {k + 1}, column 'theta{j + 1}': {meas.theta[k, j]:.6g} rad is beyond "
                         f"{MAX_ANGLE:g} rad: not a reading of these joints")
    # the angles unwrapped (readings may wrap at +-pi): a step of one sample is then at most pi
    step_limit = MAX_SPEED_FACTOR * float(np.max(model.mechanism.actuators.max_speed)) * meas.dt
    jump = np.argwhere(~(np.abs(np.diff(np.unwrap(meas.theta, axis=0), axis=0)) <= step_limit))
    if jump.size:
        k, j = (int(v) for v in jump[0])
        raise InputError(f"{meas.path}: data row {k + 2}, column 'theta{j + 1}': {meas.theta[k + 1, j]:.6g} rad one "
                         f"sample after {meas.theta[k, j]:.6g} rad: a step beyond {MAX_SPEED_FACTOR:g} x max_speed x "
                         f"{meas.dt:g} s = {step_limit:.3g} rad (angles wrapped at +-pi): not a motion these drives make")
    if not 2 * settings.edge * rate / cutoff < len(meas.t):     # before the filter: a tiny cut-off breaks it
        named = f"cutoff = {cutoff:g} Hz" if settings.cutoff is not None else f"cut-off {cutoff:g} Hz (from the data)"
        raise InputError(f"{meas.path}: {named}: dropping {settings.edge:g} cut-off periods at each end "
                         f"leaves none of the {len(meas.t)} rows at {rate:g} Hz (raise the cut-off or record longer)")
    b, a = butter(settings.order, cutoff / (rate / 2))
    pad = 3 * max(len(a), len(b))
    if len(meas.t) <= pad:
        raise InputError(f"{meas.path}: {len(meas.t)} rows: too short for the filter (more than {pad} needed)")
    dt = meas.dt
    theta = filtfilt(b, a, np.unwrap(meas.theta, axis=0), axis=0)
    tau = filtfilt(b, a, meas.tau, axis=0)
    if meas.dtheta is not None:
        dtheta = filtfilt(b, a, meas.dtheta, axis=0)
    else:
        dtheta = np.gradient(theta, dt, axis=0)
    ddtheta = np.gradient(dtheta, dt, axis=0)
    # the Coulomb columns filtered like the torques (the model is linear in the parameters, so F[Y] beta =
    # F[tau]): the sign step of tanh(dtheta / eps) smoothed as the measured torque's step is
    eps = float(model.parameters[30])
    coulomb = filtfilt(b, a, np.tanh(dtheta / eps), axis=0)
    n_edge = int(math.ceil(settings.edge * rate / cutoff))
    step = max(1, int(rate / (settings.decimation * cutoff)))
    keep = np.arange(n_edge, len(meas.t) - n_edge, step)
    if len(keep) < 10:
        raise InputError(f"{meas.path}: {len(meas.t)} rows at {rate:g} Hz leave {len(keep)} samples after dropping "
                         f"{n_edge} at each end (cut-off {cutoff:.3g} Hz): too short, record longer")
    theta, dtheta, ddtheta, tau, t = theta[keep], dtheta[keep], ddtheta[keep], tau[keep], meas.t[keep]
    coulomb = coulomb[keep]
    psi = _forward_kinematics(model, theta, np.asarray(settings.psi_guess, float), meas.path, t)
    K = np.reshape(model.np.velocity_map(psi), (-1, 3, 3))
    dpsi = np.linalg.solve(K, dtheta[..., None])[..., 0]
    bias = np.reshape(model.np.joint_accelerations(psi, dpsi, np.zeros_like(psi)), (-1, 3))
    ddpsi = np.linalg.solve(K, (ddtheta - bias)[..., None])[..., 0]
    serial, parallel, euler = model.np.singularity_measures(psi)
    regular = np.minimum(np.minimum(np.nan_to_num(serial, nan=0.0).min(axis=1), parallel), euler)
    use = np.repeat((regular >= settings.singularity_margin)[:, None], 3, axis=1)
    if settings.min_speed > 0:
        use &= np.abs(dtheta) >= settings.min_speed
    return Prepared(meas.path, float(cutoff), t, psi, dpsi, ddpsi, dtheta, tau, use, len(meas.t),
                    int(use.any(axis=1).sum()), coulomb)


def _forward_kinematics(model, theta, guess, path, t) -> np.ndarray:
    """psi of each row of theta (n, 3), Newton warm-started from the row before."""
    psi = np.empty_like(theta)
    g = guess
    fk = model.np.fk
    for k in range(len(theta)):
        g = np.asarray(fk(theta[k], g), float).reshape(3)
        psi[k] = g
    res = np.abs(np.angle(np.exp(1j * (np.reshape(model.np.ik(psi), (-1, 3)) - theta)))).max(axis=1)
    bad = np.flatnonzero(~(res <= 1e-8))
    if bad.size:
        k = int(bad[0])
        raise ConvergenceError(f"{path}: at t = {t[k]:g} s the forward kinematics did not converge (residual "
                               f"{res[k]:.3g} rad): the data leave the working mode or pass a singularity, or "
                               "psi_guess is not the data's start posture")
    return psi


@dataclass(frozen=True)
class IdentificationResult:
    """The estimate (see the module docstring). r base parameters.

    Attributes
    ----------
    success : bool
        Every base parameter identified and (when asked) a consistent set found.
    message : str
    names : list of str (r,)
        The base parameters (their leading standard parameter; beta = pi_b + K_d pi_d).
    beta : ndarray (r,)
        Weighted least-squares estimate.
    std : ndarray (r,)
        Its standard deviations (inf where unidentified).
    beta_nominal : ndarray (r,)
        The nominal model's base parameters.
    beta_consistent : ndarray (r,) or None
        The base parameters of the physically consistent set.
    pi_consistent : ndarray (89,) or None
        The physically consistent standard parameters (:data:`shoulder_ctrl.parametric.INERTIAL`).
    identifiable : ndarray of bool (r,)
    unidentifiable : list of str
    condition_number : float
        Of the weighted regressor with its columns scaled by their RMS over random regular states (the
        identifiability test's).
    normalised_condition_number : float
        Of the weighted regressor with unit-norm columns (the measure ``excite`` optimises).
    max_condition : float
        The identifiability threshold used.
    singular_values : ndarray (r,)
        Of the same, descending, relative to the largest.
    sigma : ndarray (3,)
        Each joint's residual standard deviation (OLS), N*m.
    residual_rms : ndarray (3,)
        Each joint's weighted-least-squares residual RMS, N*m.
    equations : int
        Kept equations (rows).
    files : list of dict
        Per file: path, cut-off (Hz), rows read, samples kept.
    consistency : dict
        The SDP's status and the bodies' smallest eigenvalues (:mod:`.consistent`).
    bp : BaseParameters
    """

    success: bool
    message: str
    names: list
    beta: np.ndarray
    std: np.ndarray
    beta_nominal: np.ndarray
    beta_consistent: np.ndarray | None
    pi_consistent: np.ndarray | None
    identifiable: np.ndarray
    unidentifiable: list
    condition_number: float
    normalised_condition_number: float
    max_condition: float
    singular_values: np.ndarray
    sigma: np.ndarray
    residual_rms: np.ndarray
    equations: int
    files: list
    consistency: dict
    bp: object = field(repr=False)
    prepared: list = field(repr=False, default_factory=list)

    def summary(self) -> dict:
        """JSON-able summary (SI units; inf standard deviations as None)."""
        def num(x):
            return None if not np.isfinite(x) else float(x)
        params = []
        for k, n in enumerate(self.names):
            row = {"name": n, "estimate": float(self.beta[k]), "std": num(self.std[k]),
                   "nominal": float(self.beta_nominal[k]), "identifiable": bool(self.identifiable[k])}
            if self.beta_consistent is not None:
                row["consistent"] = float(self.beta_consistent[k])
            params.append(row)
        return {"success": self.success, "message": self.message, "base_parameters": params,
                "unidentifiable": self.unidentifiable, "condition_number": num(self.condition_number),
                "normalised_condition_number": num(self.normalised_condition_number),
                "max_condition": self.max_condition, "singular_values": self.singular_values, "sigma": self.sigma, "residual_rms": self.residual_rms,
                "equations": self.equations, "files": self.files, "consistency": self.consistency}


def _weighted_rows(model, bp, prepared):
    """Y_b rows, torques and joint indices of every kept equation."""
    from ..regressor import regressor
    Ys, taus, joints = [], [], []
    for p in prepared:
        Y = np.array(np.reshape(regressor(model, p.psi, p.dpsi, p.ddpsi), (-1, 3, N_INERTIAL)))
        if p.coulomb is not None:
            for j in range(3):
                Y[:, j, COULOMB + j] = p.coulomb[:, j]
        Yb = bp.base_regressor(Y)
        Ys.append(Yb[p.use])
        taus.append(p.tau[p.use])
        joints.append(np.nonzero(p.use)[1])
    return np.concatenate(Ys), np.concatenate(taus), np.concatenate(joints)


def identify(model, measurements: list, settings: IdentifySettings | None = None, bp=None) -> IdentificationResult:
    """Estimate the base parameters of ``model``'s geometry from measured files (module docstring).

    Parameters
    ----------
    model : ShoulderModel
        The nominal model (geometry and nominal parameters).
    measurements : list of Measurements
    settings : IdentifySettings
    bp : BaseParameters, optional
        Default :func:`shoulder_ctrl.regressor.base_parameters` of ``model``.
    """
    from ..regressor import base_parameters, inertial_parameters
    settings = settings or IdentifySettings()
    if not measurements:
        raise InputError("identify: no data file given")
    bp = bp if bp is not None else base_parameters(model)
    prepared = [prepare(model, m, settings) for m in measurements]
    Y, tau, joint = _weighted_rows(model, bp, prepared)
    r = bp.rank
    if len(tau) < 2 * r:
        raise InputError(f"{len(tau)} equations kept for {r} base parameters: too few (record longer, or lower "
                         f"singularity_margin = {settings.singularity_margin:g} / min_speed = {settings.min_speed:g})")
    # OLS, each joint's residual spread, then WLS
    norms = np.linalg.norm(Y, axis=0)
    scale = np.where(norms > 0, norms, 1.0)
    beta0 = np.linalg.lstsq(Y / scale, tau, rcond=None)[0] / scale
    res0 = tau - Y @ beta0
    sigma = np.array([np.sqrt(np.mean(res0[joint == j] ** 2)) if np.any(joint == j) else np.nan for j in range(3)])
    sigma = np.where(sigma > 0, sigma, np.nanmax(sigma) if np.any(sigma > 0) else 1.0)
    w = 1.0 / sigma[joint]
    Yw, yw = Y * w[:, None], tau * w
    from .excitation import column_scales, condition_number
    normalised_cond = condition_number(Yw)
    # identifiability against what a generic motion excites: columns scaled by their RMS over random
    # regular states (a column the data barely excite stays small; normalising it would hide that)
    scale = column_scales(model, bp)
    U, s, Vt = np.linalg.svd(Yw / scale, full_matrices=False)
    ok = s > s[0] / settings.max_condition
    cond = float(s[0] / s[-1]) if s[-1] > 0 else math.inf
    coef = (U[:, ok].T @ yw) / s[ok]
    beta = (Vt[ok].T @ coef) / scale
    res = yw - Yw @ beta
    dof = max(len(yw) - int(ok.sum()), 1)
    s2 = float(res @ res / dof)
    cov = (Vt[ok].T / s[ok] ** 2) @ Vt[ok] * s2 / np.outer(scale, scale)
    std = np.sqrt(np.maximum(np.diag(cov), 0.0))
    null = Vt[~ok]
    identifiable = np.ones(r, bool)
    if null.size:
        identifiable = ~(np.abs(null) > 0.3).any(axis=0)
        if identifiable.all():                # every direction spread thinly: name its largest components
            identifiable[np.abs(null).argmax(axis=1)] = False
    std = np.where(identifiable, std, np.inf)
    # ... and a parameter whose uncertainty could move a generic motion's torque by more than the bound
    bound = settings.max_torque_uncertainty * float(np.max(model.mechanism.actuators.max_torque))
    uncertain = std * scale > bound
    identifiable &= ~uncertain
    residual = tau - Y @ beta
    rms = np.array([np.sqrt(np.mean(residual[joint == j] ** 2)) if np.any(joint == j) else np.nan for j in range(3)])
    pi_nom = inertial_parameters(model)
    beta_nom = bp.beta(pi_nom)
    unident = [bp.names[k] for k in np.flatnonzero(~identifiable)]
    consistency, pi_c, beta_c = {"computed": False}, None, None
    if settings.consistent:
        from .consistent import consistent_parameters
        proj = consistent_parameters(model, bp, Yw, yw, max_condition=settings.max_condition)
        pi_c, beta_c, consistency = proj.pi, bp.beta(proj.pi), proj.summary()
    files = [{"path": p.path, "cutoff_hz": p.cutoff, "rows_read": p.rows_read, "samples_kept": p.rows_kept}
             for p in prepared]
    success = not unident and (not settings.consistent or consistency.get("success", False))
    if unident:
        why = (f"condition number {cond:.3g} > {settings.max_condition:g} of the scaled regressor" if null.size else
               f"their uncertainty could move a generic motion's torque by more than {bound:.3g} N*m")
        message = (f"{len(unident)} of {r} base parameters are not identified by the data ({why}): "
                   f"{', '.join(unident)}; the consistent set keeps their nominal values along unexcited "
                   "directions: excite every joint (shoulder-ctrl excite)")
    else:
        message = (f"{r} base parameters from {len(yw)} equations of {len(prepared)} file(s), condition number "
                   f"{cond:.3g}; residual RMS {', '.join(f'{x:.3g}' for x in rms)} N*m")
    if settings.consistent and not consistency.get("success", False):
        message += f"; the physically consistent projection failed: {consistency.get('status')}"
    return IdentificationResult(success, message, list(bp.names), beta, std, beta_nom, beta_c, pi_c, identifiable,
                                unident, cond, normalised_cond, settings.max_condition, s / s[0], sigma, rms,
                                int(len(yw)), files, consistency, bp, prepared)


@dataclass(frozen=True)
class ValidationResult:
    """Torque prediction on a validation file: nominal against identified model.

    Attributes
    ----------
    path : str
    t : (n,) s
    tau : (n, 3)
        Filtered measured torques, N*m.
    tau_nominal, tau_identified : (n, 3)
        Predicted, N*m.
    rms_nominal, rms_identified, max_nominal, max_identified : (3,)
        Per joint, N*m.
    better : bool
        The verdict (:data:`IMPROVEMENT` rule in the module of that name: see :func:`validate`).
    message : str
    """

    path: str
    t: np.ndarray
    tau: np.ndarray
    tau_nominal: np.ndarray
    tau_identified: np.ndarray
    rms_nominal: np.ndarray
    rms_identified: np.ndarray
    max_nominal: np.ndarray
    max_identified: np.ndarray
    better: bool
    message: str

    def summary(self) -> dict:
        """JSON-able summary."""
        return {"path": self.path, "rms_nominal": self.rms_nominal, "rms_identified": self.rms_identified,
                "max_nominal": self.max_nominal, "max_identified": self.max_identified, "better": self.better,
                "criterion": {"total_rms_ratio_at_most": IMPROVEMENT, "joint_rms_ratio_at_most": JOINT_TOLERANCE},
                "message": self.message}


#: the verdict: the identified model's RMS over the three joints at most this fraction of the nominal's ...
IMPROVEMENT = 0.8
#: ... and no joint's RMS above this multiple of the nominal's
JOINT_TOLERANCE = 1.05


def validate(nominal, identified, meas: Measurements, settings: IdentifySettings | None = None) -> ValidationResult:
    """Predict the torques of ``meas`` with both models (inverse dynamics, friction in) after the same processing.

    Each model's Coulomb term uses the filtered sign of :func:`prepare` (the measured torque is filtered).

    The verdict ``better``: sqrt(sum_j RMS_j^2) of the identified model <= :data:`IMPROVEMENT` x the nominal's,
    and every joint's RMS <= :data:`JOINT_TOLERANCE` x its nominal RMS.
    """
    settings = settings or IdentifySettings()
    p = prepare(nominal, meas, settings)
    keep = p.use.all(axis=1)
    tau = p.tau[keep]
    # each model's Coulomb term with the filtered sign (as the measured torque's, see prepare)
    from ..parametric import N_GEOMETRY
    sharp = np.tanh(p.dtheta[keep] / float(nominal.parameters[30]))
    preds = [np.reshape(m.np.inverse_dynamics(p.psi[keep], p.dpsi[keep], p.ddpsi[keep]), (-1, 3))
             + np.asarray(m.parameters, float)[N_GEOMETRY + COULOMB:] * (p.coulomb[keep] - sharp)
             for m in (nominal, identified)]
    rms = [np.sqrt(np.mean((tau - q) ** 2, axis=0)) for q in preds]
    mx = [np.abs(tau - q).max(axis=0) for q in preds]
    total = [float(np.sqrt(np.sum(r ** 2))) for r in rms]
    better = bool(total[1] <= IMPROVEMENT * total[0] and np.all(rms[1] <= JOINT_TOLERANCE * rms[0]))
    message = (f"torque prediction RMS over the joints: nominal {total[0]:.4g} N*m, identified {total[1]:.4g} N*m "
               f"({total[1] / total[0] if total[0] > 0 else math.inf:.2%}): " + ("the identified model is better" if better else
                                                   f"the identified model is not better by the criterion "
                                                   f"(<= {IMPROVEMENT:g} x overall, no joint above "
                                                   f"{JOINT_TOLERANCE:g} x)"))
    return ValidationResult(meas.path, p.t[keep], tau, preds[0], preds[1], rms[0], rms[1], mx[0], mx[1], better,
                            message)

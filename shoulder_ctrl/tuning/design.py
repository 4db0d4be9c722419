"""Gain design for one loop: discrete PD pole placement, computed torque, stability limit.

* **PD + feedforward** (:func:`design_pd`): discrete-time pole placement. For a natural
  frequency w_n and damping zeta the requested pair ``z = exp(T_s s)``,
  ``s = w_n (-zeta +- j sqrt(1 - zeta^2))``, is made a root of ``1 + L(z)`` exactly (the
  characteristic equation is linear in Kp and Kd, so this is a 2x2 solve, :func:`place_pd`),
  with the lag, the delay and the velocity estimator inside L. w_n is then chosen so the closed
  loop meets the bandwidth (-3 dB, Hz) or 2 % settling-time target at the design inertia; with a
  phase-margin target zeta is chosen for it. A target is refused when no valid design reaches
  it: the design is valid while every other closed-loop pole decays at least as fast as the
  placed pair.
* **Computed torque** (:func:`design_computed_torque`): ``Kp = w_n^2``, ``Kd = 2 zeta w_n``
  on the task-space double integrator the law leaves (unit inertia, friction compensated),
  w_n chosen for the target on the sampled loop; the largest stable w_n at the control rate
  for a number of ticks of delay is found numerically (:func:`stability_limit`).

Gains in N*m/rad and N*m*s/rad at the joints (1/s^2 and 1/s in task space); w_n in rad/s.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..imports import python_control
from .loop import LoopFigures, SampledLoop, _margins
from .plant import JointPlant
from .target import DesignTarget


def _requested_poles(wn: float, zeta: float, ts: float) -> np.ndarray:
    """The continuous pair s = w_n(-zeta +- j sqrt(1-zeta^2)) mapped to z = exp(s T_s)."""
    if zeta < 1:
        s = wn * complex(-zeta, math.sqrt(1 - zeta * zeta))
        return np.exp(np.array([s, s.conjugate()]) * ts)
    r = math.sqrt(zeta * zeta - 1)
    return np.exp(np.array([wn * (-zeta + r), wn * (-zeta - r)]) * ts).astype(complex)


def place_pd(plant: JointPlant, wn: float, zeta: float, velocity: str = "difference",
             filter_pole: float = 0.0) -> tuple[float, float]:
    """Kp, Kd that make the requested discrete pair a root of 1 + L(z) exactly.

    Parameters
    ----------
    plant : JointPlant
    wn : float
        Natural frequency of the requested pair, rad/s.
    zeta : float
        Its damping ratio (> 0); the pair is z = exp(T_s s).

    Returns
    -------
    kp, kd : float
        May be negative when the request cannot be met with a PD (the caller checks).
    """
    probe = SampledLoop(plant, 1.0, 1.0, velocity, filter_pole)
    zs = _requested_poles(wn, zeta, plant.sample_time)
    if abs(zeta - 1) < 1e-9:
        z = zs[0].real
        h = 1e-6 * max(abs(1 - z), 1e-3)
        a, b = probe.characteristic_terms(z)
        ap, bp = (np.array(probe.characteristic_terms(z + h)) - np.array(probe.characteristic_terms(z - h))) / (2 * h)
        rows = np.array([[a.real, b.real], [ap.real, bp.real]])
        rhs = np.array([-1.0, 0.0])
    elif zeta < 1:
        a, b = probe.characteristic_terms(zs[0])
        rows = np.array([[a.real, b.real], [a.imag, b.imag]])
        rhs = np.array([-1.0, 0.0])
    else:
        (a1, b1), (a2, b2) = probe.characteristic_terms(zs[0]), probe.characteristic_terms(zs[1])
        rows = np.array([[a1.real, b1.real], [a2.real, b2.real]])
        rhs = np.array([-1.0, -1.0])
    kp, kd = np.linalg.solve(rows, rhs)
    return float(kp), float(kd)


def formula_gains(inertia: float, wn: float, zeta: float, friction: float = 0.0) -> tuple[float, float]:
    """Continuous-time gains Kp = J w_n^2, Kd = 2 zeta w_n J - b (computed torque: J = 1, b = 0)."""
    return inertia * wn * wn, 2 * zeta * wn * inertia - friction


def _valid(plant, kp, kd, velocity, alpha, zeta_wn=None, law="place") -> bool:
    if not (np.isfinite(kp) and np.isfinite(kd) and kp > 0 and kd >= 0):
        return False
    loop = SampledLoop(plant, kp, kd, velocity, alpha)
    r = np.abs(loop.poles())
    if r.max() >= 1:
        return False
    if law == "place":
        wn, zeta = zeta_wn
        zr = np.abs(_requested_poles(wn, zeta, plant.sample_time)).max()
        return bool(r.max() <= zr * (1 + 1e-7) + 1e-12)
    return True


def _gains(law, plant, wn, zeta, velocity, alpha):
    if law == "place":
        return place_pd(plant, wn, zeta, velocity, alpha)
    return formula_gains(plant.inertia, wn, zeta, plant.viscous_friction)


def _valid_range(law, plant, zeta, velocity, alpha) -> tuple[float, float]:
    """(lowest, highest) w_n, rad/s, of the first contiguous interval where the design is valid."""
    nyq = math.pi / plant.sample_time
    grid = np.geomspace(nyq * 1e-5, nyq * 0.999, 60)
    ok = np.array([_valid(plant, *_gains(law, plant, w, zeta, velocity, alpha), velocity, alpha, (w, zeta), law)
                   for w in grid])
    idx = np.nonzero(ok)[0]
    if not idx.size:
        return float("nan"), float("nan")
    i0 = idx[0]
    bad = np.nonzero(~ok[i0:])[0]
    if not bad.size:
        return float(grid[i0]), float(grid[-1])
    lo, hi = grid[i0 + bad[0] - 1], grid[i0 + bad[0]]
    for _ in range(40):
        mid = math.sqrt(lo * hi)
        if _valid(plant, *_gains(law, plant, mid, zeta, velocity, alpha), velocity, alpha, (mid, zeta), law):
            lo = mid
        else:
            hi = mid
    return float(grid[i0]), float(lo)


def stability_limit(zeta: float, rate_hz: float, delay_ticks: int, actuator_lag: float = 0.0,
                    velocity: str = "difference", filter_pole: float = 0.0) -> float:
    """Largest w_n (rad/s) for which Kp = w_n^2, Kd = 2 zeta w_n on the sampled double integrator is stable.

    The double integrator (unit inertia, no friction: what computed torque leaves) is sampled
    with a zero-order hold at ``rate_hz``, delayed ``delay_ticks`` ticks, with the given actuator
    lag and velocity estimator; the limit is found by bisection on the closed-loop spectral
    radius (all poles inside the unit circle), not assumed.
    """
    plant = JointPlant(1.0, 0.0, actuator_lag, 1.0 / rate_hz, int(delay_ticks))
    return _valid_range("formula", plant, zeta, velocity, filter_pole)[1]


@dataclass(frozen=True)
class JointDesign:
    """The design of one loop at its design inertia.

    Attributes
    ----------
    kp, kd : float
    wn : float
        Natural frequency of the placed (or formula) pair, rad/s.
    zeta : float
        Its damping ratio.
    wn_range : (float, float)
        The valid design interval of w_n, rad/s.
    bandwidth_max_hz : float
        The largest bandwidth a valid design reaches at this rate, delay and damping, Hz.
    figures : LoopFigures
        At the design inertia.
    """

    kp: float
    kd: float
    wn: float
    zeta: float
    wn_range: tuple
    bandwidth_max_hz: float
    figures: LoopFigures

    def requested_poles(self, ts: float) -> np.ndarray:
        """The placed (or formula) pair as discrete poles z = exp(s T_s) at the period ``ts`` (s), (2,) complex."""
        return _requested_poles(self.wn, self.zeta, ts)


def _bandwidth_of(law, plant, wn, zeta, velocity, alpha) -> float:
    kp, kd = _gains(law, plant, wn, zeta, velocity, alpha)
    return SampledLoop(plant, kp, kd, velocity, alpha).bandwidth()


def _settling_of(law, plant, wn, zeta, velocity, alpha, horizon: float) -> float:
    """2 % settling time (s) of the step response, simulated over ``horizon`` s (inf if unstable)."""
    control = python_control()
    kp, kd = _gains(law, plant, wn, zeta, velocity, alpha)
    loop = SampledLoop(plant, kp, kd, velocity, alpha)
    if loop.spectral_radius() >= 1:
        return float("inf")
    T = np.arange(0, max(horizon, 50 * plant.sample_time), plant.sample_time)
    y = np.asarray(control.step_response(loop.step_system(), T=T).outputs, float).reshape(-1)
    y_inf = float(np.real(loop.step_response_gain(np.array([0.0]))[0]))
    out = np.nonzero(np.abs(y - y_inf) > 0.02 * abs(y_inf))[0]
    if not out.size:
        return 0.0
    if out[-1] == len(y) - 1:
        return float("inf")          # not settled within the horizon
    return float(T[out[-1] + 1])     # as control.step_info: the first sample after the last excursion


def _phase_margin_of(law, plant, wn, zeta, velocity, alpha) -> float:
    kp, kd = _gains(law, plant, wn, zeta, velocity, alpha)
    if not _valid(plant, kp, kd, velocity, alpha, (wn, zeta), law):
        return float("nan")
    return _margins(SampledLoop(plant, kp, kd, velocity, alpha).loop_system())[1]


def _zeta_for_margin(law, plant, wn, pm_deg, velocity, alpha, zeta0: float) -> float:
    """Damping ratio near zeta0 whose loop has the phase margin pm_deg at w_n (nan if none)."""
    from scipy.optimize import brentq
    f = lambda z: _phase_margin_of(law, plant, wn, z, velocity, alpha) - pm_deg
    zs = np.unique(np.clip(zeta0 * np.geomspace(0.25, 4.0, 17), 0.02, 5.0))
    vals = np.array([f(z) for z in zs])
    best = None
    for k in range(len(zs) - 1):
        if np.isfinite(vals[k]) and np.isfinite(vals[k + 1]) and vals[k] * vals[k + 1] <= 0:
            z = float(brentq(f, zs[k], zs[k + 1], xtol=1e-10))
            if best is None or abs(z - zeta0) < abs(best - zeta0):
                best = z
    return float("nan") if best is None else best


def _solve_wn(law, plant, target, zeta, where, velocity, alpha):
    """w_n meeting the bandwidth or settling target at a fixed damping; (w_n, (lo, hi), bw_max)."""
    from scipy.optimize import brentq
    lo, hi = _valid_range(law, plant, zeta, velocity, alpha)
    if not np.isfinite(hi):
        raise InputError(f"{target.describe()}: no valid design exists for {where} with damping {zeta:.3g}")

    def bandwidth(wn):
        return _bandwidth_of(law, plant, wn, zeta, velocity, alpha) / (2 * math.pi)

    if target.bandwidth_hz is not None:
        goal = target.bandwidth_hz
        grid = np.geomspace(lo, hi, 24)
        vals = np.array([bandwidth(w) for w in grid])
        finite = np.isfinite(vals)
        # the bandwidth peaks inside the valid interval (past the peak the other poles slow it down)
        from scipy.optimize import minimize_scalar
        i = int(np.nanargmax(vals))
        a, b = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
        peak = minimize_scalar(lambda w: -bandwidth(w), bounds=(a, b), method="bounded",
                               options={"xatol": 1e-6 * b}) if b > a else None
        best = float(max(np.nanmax(vals), -peak.fun if peak is not None and np.isfinite(peak.fun) else -np.inf))
        if peak is not None and np.isfinite(peak.fun):
            order = np.argsort(np.append(grid, peak.x))
            grid, vals = np.append(grid, peak.x)[order], np.append(vals, -peak.fun)[order]
            finite = np.isfinite(vals)
        if goal > best:
            raise InputError(f"bandwidth = {goal:g} Hz: above the largest closed-loop bandwidth a valid design "
                             f"reaches for {where} ({best:.3g} Hz; faster placed poles leave the delay, lag and "
                             "velocity-estimator poles slower than them, or unstable)")
        if goal < np.nanmin(vals):
            raise InputError(f"bandwidth = {goal:g} Hz: below the smallest this PD reaches for {where} "
                             f"({np.nanmin(vals):.3g} Hz; the friction alone damps more than requested)")
        sign = vals - goal
        k = int(np.nonzero(finite[:-1] & finite[1:] & (sign[:-1] <= 0) & (sign[1:] >= 0))[0][0])
        wn = brentq(lambda w: bandwidth(w) - goal, grid[k], grid[k + 1], xtol=1e-10 * grid[k + 1])
        return float(wn), (lo, hi), best
    goal = target.settling_time
    settle = lambda w: _settling_of(law, plant, w, zeta, velocity, alpha, 4 * goal)
    guess = 4.0 / (min(zeta, 1.0) * goal)      # continuous time: 4 / (zeta w_n) = settling time
    g_lo = max(lo, guess / 20)
    grid = np.geomspace(g_lo, max(min(hi, guess * 20), g_lo * 1.01), 30)
    vals = np.array([settle(w) for w in grid])
    ok = np.isfinite(vals) & (vals <= goal)
    if not ok.any():
        raise InputError(f"settling_time = {goal:g} s: below the shortest 2 % settling time a valid design "
                         f"reaches for {where} ({np.nanmin(vals):.3g} s)")
    k = int(np.nonzero(ok)[0][0])
    if k == 0:
        raise InputError(f"settling_time = {goal:g} s: longer than the slowest valid design settles for {where} "
                         f"({vals[0]:.3g} s; the friction alone damps more than requested)")
    a, b = grid[k - 1], grid[k]              # the smallest w_n settling within the goal: bisection
    for _ in range(40):
        mid = math.sqrt(a * b)
        v = settle(mid)
        if np.isfinite(v) and v <= goal:
            b = mid
        else:
            a = mid
    top = [bandwidth(w) for w in np.geomspace(hi / 2, hi, 6)]
    return float(b), (lo, hi), float(np.nanmax(top))


def _design(law: str, plant: JointPlant, target: DesignTarget, what: str) -> JointDesign:
    """Choose w_n (and zeta for a phase-margin target) so the loop meets the target."""
    velocity, alpha = target.velocity, target.filter_pole
    where = f"{what} at {target.rate_hz:g} Hz with {target.delay_ticks} tick(s) of delay"
    if target.phase_margin_deg is None:
        zeta = target.damping
        wn, rng, bw_max = _solve_wn(law, plant, target, zeta, where, velocity, alpha)
    else:
        # along the curve zeta -> w_n(zeta) that meets the bandwidth / settling target, find the
        # smallest zeta whose loop has the phase margin (the margin rises with zeta, peaks, falls)
        from scipy.optimize import brentq
        pm = target.phase_margin_deg

        def margin(z):
            try:
                w = _solve_wn(law, plant, target, z, where, velocity, alpha)[0]
            except InputError:
                return float("nan")
            return _phase_margin_of(law, plant, w, z, velocity, alpha) - pm

        zs = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.2, 1.5, 2.0, 2.5])
        vals = np.array([margin(z) for z in zs])
        fin = np.isfinite(vals)
        if not fin.any():
            raise InputError(f"phase_margin_deg = {pm:g} deg: no damping gives a valid design with "
                             f"{target.describe()} for {where}")
        br = np.nonzero(fin[:-1] & fin[1:] & (vals[:-1] <= 0) & (vals[1:] >= 0))[0]
        if not br.size:
            k = int(np.nanargmax(vals))
            raise InputError(f"phase_margin_deg = {pm:g} deg: above the largest phase margin a PD reaches with "
                             f"{target.describe().split(',')[0]} for {where} ({vals[k] + pm:.3g} deg, near damping "
                             f"{zs[k]:g})")
        k = int(br[0])
        zeta = float(brentq(margin, zs[k], zs[k + 1], xtol=1e-10))
        wn, rng, bw_max = _solve_wn(law, plant, target, zeta, where, velocity, alpha)
    kp, kd = _gains(law, plant, wn, zeta, velocity, alpha)
    figs = SampledLoop(plant, kp, kd, velocity, alpha).figures()
    return JointDesign(kp, kd, float(wn), float(zeta), rng, bw_max, figs)


@functools.lru_cache(maxsize=64)
def design_pd(plant: JointPlant, target: DesignTarget) -> JointDesign:
    """PD gains for one joint by discrete-time pole placement, meeting the target at ``plant.inertia``.

    Raises
    ------
    InputError
        If no valid design reaches the target (bandwidth too high for the rate and delay,
        settling too short, phase margin unreachable).
    """
    return _design("place", plant, target, f"a joint of inertia {plant.inertia:.4g} kg*m^2")


@functools.lru_cache(maxsize=16)
def design_computed_torque(target: DesignTarget) -> JointDesign:
    """Task-space computed-torque gains Kp = w_n^2, Kd = 2 zeta w_n meeting the target.

    The loop is the double integrator computed torque leaves (unit inertia, friction
    compensated) with the target's sampling, delay, lag and velocity estimator.
    """
    plant = JointPlant(1.0, 0.0, target.actuator_lag, target.sample_time, target.delay_ticks)
    return _design("formula", plant, target, "computed torque")

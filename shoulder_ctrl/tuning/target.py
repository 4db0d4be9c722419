"""The design target: what the gains must achieve and the sampled loop they are designed for.

:class:`DesignTarget` holds the control rate, the bandwidth or settling-time goal, the damping
or phase-margin shape, the delay, the actuator lag and the velocity estimator; the defaults are
:data:`DEFAULT_RATE_HZ`, :data:`DEFAULT_BANDWIDTH_HZ` and :data:`DEFAULT_DAMPING`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..config import MAX_CONTROL_RATE_HZ
from ..errors import InputError


#: default design target (see :class:`DesignTarget`)
DEFAULT_RATE_HZ = 1000.0
DEFAULT_BANDWIDTH_HZ = 10.0
DEFAULT_DAMPING = 0.7

#: bounds of a design target: damping ratio of the placed poles; phase margin, deg; settling
#: time in control periods (its step response is simulated over a few of them); actuator lag, s;
#: velocity filter cutoff, Hz (below it the filter's pole sits on the unit circle to rounding)
DAMPING_RANGE = (0.01, 10.0)
MIN_PHASE_MARGIN_DEG = 1.0
MAX_SETTLING_PERIODS = 100_000
MAX_ACTUATOR_LAG_S = 1.0
MIN_VELOCITY_FILTER_HZ = 0.1

_CASES = ("min", "nominal", "max")
_VELOCITY = ("difference", "exact")


@dataclass(frozen=True)
class DesignTarget:
    """What the design must achieve, and the sampled loop it is designed for.

    Parameters
    ----------
    rate_hz : float
        Control rate, Hz (> 0, at most :data:`~shoulder_ctrl.config.MAX_CONTROL_RATE_HZ`).
    bandwidth_hz : float, optional
        Closed-loop -3 dB bandwidth of the position loop at the design inertia, Hz. Exclusive
        with ``settling_time``; when neither is given, :data:`DEFAULT_BANDWIDTH_HZ`.
    settling_time : float, optional
        2 % settling time of the position step response at the design inertia, s.
    damping : float, optional
        Damping ratio of the placed closed-loop pole pair (in :data:`DAMPING_RANGE`). Exclusive with
        ``phase_margin_deg``; when neither is given, :data:`DEFAULT_DAMPING`.
    phase_margin_deg : float, optional
        Phase margin at the design inertia, deg (:data:`MIN_PHASE_MARGIN_DEG` <= PM < 90).
    delay_ticks : int
        Ticks of delay between the measurement and the torque (>= 0).
    actuator_lag : float
        Time constant of the first-order torque loop, s (>= 0; 0 = none).
    velocity : {"difference", "exact"}
        How the controller gets the joint rate: backward differences of the measured angle
        (optionally low-pass filtered) or the exact rate.
    velocity_filter_hz : float, optional
        Cutoff of a first-order filter on the differences, Hz.
    design_inertia : {"nominal", "min", "max"}
        Which effective inertia of each joint the gains are designed at (nominal = home
        posture); the others are checked.

    Raises
    ------
    InputError
        For any value out of its range (one line naming it).
    """

    rate_hz: float = DEFAULT_RATE_HZ
    bandwidth_hz: float | None = None
    settling_time: float | None = None
    damping: float | None = None
    phase_margin_deg: float | None = None
    delay_ticks: int = 1
    actuator_lag: float = 0.0
    velocity: str = "difference"
    velocity_filter_hz: float | None = None
    design_inertia: str = "nominal"

    def __post_init__(self):
        def pos(name, v):
            if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InputError(f"{name} = {v}: must be a finite number > 0")
        pos("rate_hz", self.rate_hz)
        pos("bandwidth_hz", self.bandwidth_hz)
        pos("settling_time", self.settling_time)
        pos("damping", self.damping)
        pos("velocity_filter_hz", self.velocity_filter_hz)
        if self.bandwidth_hz is not None and self.settling_time is not None:
            raise InputError(f"bandwidth_hz = {self.bandwidth_hz:g} and settling_time = {self.settling_time:g}: "
                             "give one target, not both")
        if self.damping is not None and self.phase_margin_deg is not None:
            raise InputError(f"damping = {self.damping:g} and phase_margin_deg = {self.phase_margin_deg:g}: "
                             "give one of them, not both")
        if self.rate_hz > MAX_CONTROL_RATE_HZ:
            raise InputError(f"rate_hz = {self.rate_hz:g} Hz: must be at most {MAX_CONTROL_RATE_HZ:g} Hz")
        if self.phase_margin_deg is not None and not (0 < self.phase_margin_deg < 90):
            raise InputError(f"phase_margin_deg = {self.phase_margin_deg:g} deg: must be in (0, 90)")
        if self.phase_margin_deg is not None and self.phase_margin_deg < MIN_PHASE_MARGIN_DEG:
            raise InputError(f"phase_margin_deg = {self.phase_margin_deg:g} deg: must be at least "
                             f"{MIN_PHASE_MARGIN_DEG:g} deg")
        lo, hi = DAMPING_RANGE
        if self.damping is not None and not (lo <= self.damping <= hi):
            raise InputError(f"damping = {self.damping:g}: must be in [{lo:g}, {hi:g}]")
        if self.settling_time is not None and self.settling_time > MAX_SETTLING_PERIODS / self.rate_hz:
            raise InputError(f"settling_time = {self.settling_time:g} s: must be at most {MAX_SETTLING_PERIODS:,} "
                             f"control periods ({MAX_SETTLING_PERIODS / self.rate_hz:g} s at {self.rate_hz:g} Hz)")
        if self.velocity_filter_hz is not None and self.velocity_filter_hz < MIN_VELOCITY_FILTER_HZ:
            raise InputError(f"velocity_filter_hz = {self.velocity_filter_hz:g} Hz: must be at least "
                             f"{MIN_VELOCITY_FILTER_HZ:g} Hz")
        if not isinstance(self.delay_ticks, (int, np.integer)) or not 0 <= self.delay_ticks <= 20:
            raise InputError(f"delay_ticks = {self.delay_ticks}: must be a whole number of ticks in 0..20")
        if not (math.isfinite(self.actuator_lag) and 0 <= self.actuator_lag <= MAX_ACTUATOR_LAG_S):
            raise InputError(f"actuator_lag = {self.actuator_lag:g} s: must be in [0, {MAX_ACTUATOR_LAG_S:g}] s")
        if self.velocity not in _VELOCITY:
            raise InputError(f"velocity = {self.velocity!r}: must be one of {', '.join(_VELOCITY)}")
        if self.velocity == "exact" and self.velocity_filter_hz is not None:
            raise InputError("velocity_filter_hz: only with velocity = 'difference'")
        if self.design_inertia not in _CASES:
            raise InputError(f"design_inertia = {self.design_inertia!r}: must be one of {', '.join(_CASES)}")
        nyq = self.rate_hz / 2
        if self.bandwidth_hz is not None and self.bandwidth_hz >= nyq:
            raise InputError(f"bandwidth = {self.bandwidth_hz:g} Hz: must be below the Nyquist frequency "
                             f"{nyq:g} Hz of the control rate {self.rate_hz:g} Hz")
        if self.settling_time is not None and self.settling_time < 4 / self.rate_hz:
            raise InputError(f"settling_time = {self.settling_time:g} s: must be at least 4 control periods "
                             f"({4 / self.rate_hz:g} s at {self.rate_hz:g} Hz)")
        if self.velocity_filter_hz is not None and self.velocity_filter_hz >= nyq:
            raise InputError(f"velocity_filter_hz = {self.velocity_filter_hz:g} Hz: must be below the Nyquist "
                             f"frequency {nyq:g} Hz")
        if self.bandwidth_hz is None and self.settling_time is None:
            object.__setattr__(self, "bandwidth_hz", DEFAULT_BANDWIDTH_HZ)
            if DEFAULT_BANDWIDTH_HZ >= nyq:
                raise InputError(f"rate_hz = {self.rate_hz:g} Hz: too slow for the default bandwidth "
                                 f"{DEFAULT_BANDWIDTH_HZ:g} Hz; give a bandwidth below {nyq:g} Hz")
        if self.damping is None and self.phase_margin_deg is None:
            object.__setattr__(self, "damping", DEFAULT_DAMPING)

    @property
    def sample_time(self) -> float:
        """Control period T_s, s."""
        return 1.0 / self.rate_hz

    @property
    def filter_pole(self) -> float:
        """a = exp(-2 pi f_v T_s) of the velocity filter (0 without a filter)."""
        if self.velocity_filter_hz is None:
            return 0.0
        return math.exp(-2 * math.pi * self.velocity_filter_hz * self.sample_time)

    def describe(self) -> str:
        goal = (f"bandwidth {self.bandwidth_hz:g} Hz" if self.bandwidth_hz is not None
                else f"settling time {self.settling_time:g} s")
        shape = (f"damping {self.damping:g}" if self.damping is not None
                 else f"phase margin {self.phase_margin_deg:g} deg")
        vel = ("exact velocity" if self.velocity == "exact" else "velocity from differences"
               + (f" filtered at {self.velocity_filter_hz:g} Hz" if self.velocity_filter_hz else ""))
        return (f"{goal}, {shape}, at {self.rate_hz:g} Hz with {self.delay_ticks} tick(s) of delay, "
                f"actuator lag {self.actuator_lag:g} s, {vel}")

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in ("rate_hz", "bandwidth_hz", "settling_time", "damping",
                                              "phase_margin_deg", "delay_ticks", "actuator_lag", "velocity",
                                              "velocity_filter_hz", "design_inertia")}

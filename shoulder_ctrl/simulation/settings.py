"""Settings of one closed-loop run: sensors, an external torque pulse, the loop itself.

Plain validated frozen dataclasses (:class:`SensorSettings`, :class:`Disturbance`,
:class:`SimulationSettings`); what each field does in a tick is told in
:mod:`shoulder_ctrl.simulation`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..config import MAX_INTEGRATION_STEPS
from ..errors import InputError


@dataclass(frozen=True)
class SensorSettings:
    """Sensors and estimation (see the module docstring).

    Parameters
    ----------
    kind : {"exact", "encoders"}
    counts_per_rev : float or array_like (3,)
        Encoder counts per motor revolution (0: no quantisation).
    noise_std : float or array_like (3,)
        Standard deviation of Gaussian noise on the joint angle, rad (0: none).
    delay_ticks : int
        Measurement delay in whole control ticks.
    velocity_cutoff : float or None
        Cut-off of the first-order low-pass on the differenced angles, Hz (None: raw difference).
    seed : int
        Seed of the noise generator.
    """

    kind: str = "exact"
    counts_per_rev: float | tuple = 0.0
    noise_std: float | tuple = 0.0
    delay_ticks: int = 0
    velocity_cutoff: float | None = None
    seed: int = 0

    def __post_init__(self):
        if self.kind not in ("exact", "encoders"):
            raise InputError(f"sensors.kind = {self.kind!r}: must be 'exact' or 'encoders'")
        for name in ("counts_per_rev", "noise_std"):
            v = np.broadcast_to(np.asarray(getattr(self, name), float), (3,))
            if np.any(~np.isfinite(v)) or np.any(v < 0):
                raise InputError(f"sensors.{name} = {v.tolist()}: must be finite and >= 0")
        if int(self.delay_ticks) != self.delay_ticks or self.delay_ticks < 0:
            raise InputError(f"sensors.delay_ticks = {self.delay_ticks}: must be an integer >= 0")
        if self.velocity_cutoff is not None and not self.velocity_cutoff > 0:
            raise InputError(f"sensors.velocity_cutoff = {self.velocity_cutoff:g} Hz: must be > 0")

    @property
    def is_exact(self) -> bool:
        return self.kind == "exact"


@dataclass(frozen=True)
class Disturbance:
    """An external joint torque pulse: ``torque`` (3,) N*m during [start, start + duration) s.

    It acts over every control tick whose start time lies in that interval.
    """

    torque: tuple = (0.0, 0.0, 0.0)
    start: float = 0.0
    duration: float = 0.0

    def __post_init__(self):
        tq = np.asarray(self.torque, float)
        if tq.shape != (3,) or not np.all(np.isfinite(tq)):
            raise InputError(f"disturbance.torque = {tq.tolist()}: must be 3 finite numbers (N*m)")
        if not self.start >= 0 or not self.duration >= 0:
            raise InputError(f"disturbance start = {self.start:g} s, duration = {self.duration:g} s: must be >= 0")


@dataclass(frozen=True)
class SimulationSettings:
    """How to simulate (see the module docstring).

    Parameters
    ----------
    duration : float or None
        Simulated time, s (None: the reference's duration).
    control_rate : float
        Controller rate, Hz.
    substeps : int
        RK4 steps per control tick.
    sensors : SensorSettings
    actuator_lag : float
        Time constant of the torque loop, s (0: ideal).
    saturate : bool
        Saturate commands at the plant's max_torque (the real motors always do).
    initial_offset : array_like (3,)
        psi(0) - psi_ref(0), rad.
    initial_rate_offset : array_like (3,)
        dpsi(0) - dpsi_ref(0), rad/s.
    disturbance : Disturbance or None
    sampling : {"zoh", "continuous"}
    method : {"auto", "compiled", "python"}
    """

    duration: float | None = None
    control_rate: float = 1000.0
    substeps: int = 1
    sensors: SensorSettings = field(default_factory=SensorSettings)
    actuator_lag: float = 0.0
    saturate: bool = True
    initial_offset: tuple = (0.0, 0.0, 0.0)
    initial_rate_offset: tuple = (0.0, 0.0, 0.0)
    disturbance: Disturbance | None = None
    sampling: str = "zoh"
    method: str = "auto"

    def __post_init__(self):
        if self.duration is not None and not (self.duration > 0 and math.isfinite(self.duration)):
            raise InputError(f"duration = {self.duration:g} s: must be > 0")
        if not (self.control_rate > 0 and math.isfinite(self.control_rate)):
            raise InputError(f"control_rate = {self.control_rate:g} Hz: must be > 0")
        if int(self.substeps) != self.substeps or self.substeps < 1:
            raise InputError(f"substeps = {self.substeps}: must be an integer >= 1")
        if not (self.actuator_lag >= 0 and math.isfinite(self.actuator_lag)):
            raise InputError(f"actuator_lag = {self.actuator_lag:g} s: must be >= 0")
        for name in ("initial_offset", "initial_rate_offset"):
            v = np.asarray(getattr(self, name), float)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise InputError(f"{name} = {v.tolist()}: must be 3 finite numbers")
        if self.sampling not in ("zoh", "continuous"):
            raise InputError(f"sampling = {self.sampling!r}: must be 'zoh' or 'continuous'")
        if self.method not in ("auto", "compiled", "python"):
            raise InputError(f"method = {self.method!r}: must be 'auto', 'compiled' or 'python'")
        if self.sampling == "continuous" and (not self.sensors.is_exact or self.actuator_lag > 0):
            raise InputError("sampling = 'continuous' needs sensors.kind = 'exact' and actuator_lag = 0")

    @property
    def dt(self) -> float:
        return 1.0 / self.control_rate

    def integration_steps(self, duration: float, substeps: int | None = None) -> int:
        """The RK4 steps a run of ``duration`` s implies (control ticks x substeps), checked.

        Parameters
        ----------
        duration : float
            Simulated time, s (known only after planning for a planned reference).
        substeps : int or None
            The substeps the run takes when the plant needs more than ``self.substeps`` (a backlash
            contact, :func:`~shoulder_ctrl.simulation.backlash.contact_substeps`); None: ``self.substeps``.

        Returns
        -------
        int
            ``round(duration * control_rate) * substeps``.

        Raises
        ------
        InputError
            ``duration`` not finite, or more than :data:`~shoulder_ctrl.config.MAX_INTEGRATION_STEPS`
            steps (one line naming control.rate, substeps and duration), before anything is allocated.
        """
        if not math.isfinite(duration):
            raise InputError(f"duration = {duration:g} s: must be finite")
        S = int(self.substeps if substeps is None else max(substeps, self.substeps))
        steps = round(duration * self.control_rate) * S
        why = "" if S == self.substeps else f" (raised from {self.substeps} to resolve the backlash contact)"
        if steps > MAX_INTEGRATION_STEPS:
            raise InputError(f"control.rate = {self.control_rate:g} Hz x substeps = {S}{why} over duration = "
                             f"{duration:g} s is {steps:.3g} integration steps: must be at most "
                             f"{MAX_INTEGRATION_STEPS:.3g} (lower the rate, the substeps or the duration)")
        return steps

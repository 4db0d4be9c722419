"""Settings of the sizing checks (not catalogue data) and the temperature laws of a motor.

``R(T) = R_25 (1 + alpha_Cu (T - 25))`` (copper) and ``k_t(T) = k_t25 (1 + kappa (T - 25))``
(magnets), T the winding temperature in degC.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError

#: copper resistance temperature coefficient, 1/K (R(T) = R_25 (1 + alpha (T - 25)))
COPPER_COEFFICIENT = 0.0039
#: datasheet reference temperature, degC
REFERENCE_TEMPERATURE_C = 25.0
#: the hottest ambient the thermal model is used at, degC (insulation classes end near here)
MAX_AMBIENT_C = 200.0


@dataclass(frozen=True)
class SizingOptions:
    """Settings of the checks (not catalogue data).

    Attributes
    ----------
    ambient_temperature_C : float
        Ambient air temperature, degC (25, the datasheets' reference).
    copper_coefficient : float
        alpha_Cu, 1/K.
    magnet_coefficient : float
        kappa of k_t(T) = k_t25 (1 + kappa (T - 25)), 1/K.
    max_inertia_ratio : float
        Largest permitted (load inertia / N^2) / rotor inertia; ``inf`` turns the check off.
    supply_voltage_V : float or None
        Drive supply voltage; None uses each motor's nominal voltage.
    thermal_bins : int
        Number of equal time bins of one period for the thermal model (losses summed exactly).
    direct_drive : bool
        Also consider every motor without a gearhead.
    objective : str
        ``"mass"``, ``"margin"`` or ``"cost"``.
    chunk_size : int
        Candidates per task (local threads or Dask).
    """

    ambient_temperature_C: float = REFERENCE_TEMPERATURE_C
    copper_coefficient: float = COPPER_COEFFICIENT
    magnet_coefficient: float = -0.0012
    max_inertia_ratio: float = 10.0
    supply_voltage_V: float | None = None
    thermal_bins: int = 100
    direct_drive: bool = True
    objective: str = "mass"
    chunk_size: int = 256

    def __post_init__(self):
        if not -273.15 < self.ambient_temperature_C <= MAX_AMBIENT_C:
            raise InputError(f"ambient_temperature_C = {self.ambient_temperature_C:g}: must be a temperature in "
                             f"(-273.15, {MAX_AMBIENT_C:g}] degC")
        if not 0 <= self.copper_coefficient < 0.1:
            raise InputError(f"copper_coefficient = {self.copper_coefficient:g} 1/K: must be in [0, 0.1)")
        if not -0.01 <= self.magnet_coefficient <= 0:
            raise InputError(f"magnet_coefficient = {self.magnet_coefficient:g} 1/K: must be in [-0.01, 0]")
        if not self.max_inertia_ratio > 0:
            raise InputError(f"max_inertia_ratio = {self.max_inertia_ratio:g}: must be > 0")
        if self.supply_voltage_V is not None and not self.supply_voltage_V > 0:
            raise InputError(f"supply_voltage_V = {self.supply_voltage_V:g} V: must be > 0")
        if not (isinstance(self.thermal_bins, int) and self.thermal_bins >= 4):
            raise InputError(f"thermal_bins = {self.thermal_bins}: must be an integer >= 4")
        if self.objective not in OBJECTIVES:
            raise InputError(f"objective = {self.objective!r}: must be one of {', '.join(OBJECTIVES)}")
        if not (isinstance(self.chunk_size, int) and self.chunk_size >= 1):
            raise InputError(f"chunk_size = {self.chunk_size}: must be an integer >= 1")

    def resistance_factor(self, T):
        """R(T) / R_25 (copper)."""
        return 1.0 + self.copper_coefficient * (np.asarray(T, float) - REFERENCE_TEMPERATURE_C)

    def torque_constant_factor(self, T):
        """k_t(T) / k_t25 (magnets)."""
        return 1.0 + self.magnet_coefficient * (np.asarray(T, float) - REFERENCE_TEMPERATURE_C)

    def loss_factor(self, T):
        """P(T) / P_25 at equal torque: (R(T)/R_25) / (k_t(T)/k_t25)^2."""
        return self.resistance_factor(T) / self.torque_constant_factor(T) ** 2


OBJECTIVES = ("mass", "margin", "cost")

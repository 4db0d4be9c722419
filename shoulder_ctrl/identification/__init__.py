"""Dynamic parameter identification of a built shoulder (issue 24).

* :mod:`.excitation`: a periodic Fourier excitation, within the limits and away from the singularities,
  optimised for the condition number (or log-det) of the stacked base-parameter regressor;
* :mod:`.data`: measured CSV files (t, theta1..3, tau1..3, optional dtheta1..3) read and checked;
* :mod:`.estimate`: zero-phase filtering, derivatives, sample selection, weighted least squares of the
  base parameters with standard deviations, the unidentifiable set, validation;
* :mod:`.consistent`: the physically consistent parameter set closest to the estimate (an SDP);
* :mod:`.problem_file`: the identified parameters as a problem file (TOML text);
* :mod:`.simulated`: measurements simulated by the closed-loop simulator (tests, examples).

Nothing here writes files: :mod:`shoulder_ctrl.report.identification` does.
"""

from .data import Measurements, read_measurements
from .excitation import ExcitationResult, ExcitationSettings, FourierExcitation, design_excitation
from .estimate import IdentificationResult, IdentifySettings, identify, validate

__all__ = ["ExcitationResult", "ExcitationSettings", "FourierExcitation", "design_excitation", "Measurements",
           "read_measurements", "IdentificationResult", "IdentifySettings", "identify", "validate"]

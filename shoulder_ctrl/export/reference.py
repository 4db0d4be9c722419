"""What an exported controller needs to know about its reference psi_ref(t).

:func:`reference_spec` turns a scenario's reference object into a :class:`ReferenceSpec` the C
writer renders: an expression motion becomes a generated ``reference(t)`` Function (sampled as
it is for any t, as the simulator samples analytic references); a planned
:class:`~shoulder_ctrl.trajectory.PathTrajectory` on an expression path becomes its timing
tables (t_k, s_k, sdot_k, sddot_k), evaluated with the same piecewise-quadratic s(t) as
``PathTrajectory.path_state``, plus a generated ``path(s)`` Function; after the end the final
posture is held at rest, as the simulator does.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..errors import InputError
from .functions import expression_function


@dataclass(frozen=True)
class ReferenceSpec:
    """A reference in exportable form.

    Attributes
    ----------
    kind : {"expression", "path"}
    duration : float
        s.
    function : casadi.Function
        ``reference(t) -> (psi, dpsi, ddpsi)`` or ``path(s) -> (psi, dpsi_ds, ddpsi_ds2)``.
    t_knots, s, sdot : ndarray, shape (K + 1,) or (0,)
        Path timing (kind "path"): knot times (s), path positions, path rates (1/s).
    sddot : ndarray, shape (K,) or (0,)
        Path acceleration on each interval, 1/s^2.
    """

    kind: str
    duration: float
    function: ca.Function
    t_knots: np.ndarray
    s: np.ndarray
    sdot: np.ndarray
    sddot: np.ndarray


def reference_spec(reference) -> ReferenceSpec:
    """The exportable form of ``reference`` (a problem's motion or a planned trajectory).

    Raises
    ------
    InputError
        For reference kinds the exporter does not handle (tables, waypoint paths, polynomial
        trajectories), naming the kind.
    """
    from ..trajectory import PathTrajectory
    empty = np.zeros(0)
    kind = getattr(reference, "kind", type(reference).__name__)
    if kind == "expression" and hasattr(reference, "expressions"):
        fun = expression_function("reference", "t", reference.expressions, ["psi", "dpsi", "ddpsi"])
        return ReferenceSpec("expression", float(reference.duration), fun, empty, empty, empty, empty)
    if isinstance(reference, PathTrajectory):
        path = reference.path
        if getattr(path, "kind", "") != "expression":
            raise InputError(f"reference: a planned trajectory on a path of kind {path.kind!r}: the exporter "
                             "handles expression paths only")
        fun = expression_function("path", "s", path.expressions, ["psi", "dpsi_ds", "ddpsi_ds2"])
        return ReferenceSpec("path", float(reference.duration), fun, np.asarray(reference.t_knots, float),
                             np.asarray(reference.s, float), np.asarray(reference.sdot, float),
                             np.asarray(reference.sddot, float))
    raise InputError(f"reference kind = {kind!r}: the exporter handles expression motions and planned "
                     "path trajectories (timing.plan on an expression path)")

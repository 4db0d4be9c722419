"""What an exported controller needs to know about its reference psi_ref(t).

:func:`reference_spec` turns a scenario's reference object into a :class:`ReferenceSpec` the C
writer renders (:mod:`.reference_c`), one kind per planner output, each evaluated in C exactly as
its Python object evaluates it:

==============  =================================  ==========================================
kind            reference                          C evaluation
==============  =================================  ==========================================
``expression``  an expression motion psi(t)        generated ``reference(t)``, any t
``path``        :class:`~shoulder_ctrl.trajectory.  s(t) piecewise quadratic (constant sddot per
                PathTrajectory` (topp, casadi)     interval) from its knot tables, psi(s) by
                                                   ``path_eval``
``path_spline`` ``SplinePathTrajectory`` (smooth)  s(t) a piecewise polynomial (cubic), psi(s)
                                                   by ``path_eval``
``poly``        :class:`~shoulder_ctrl.trajectory.  psi(t) a piecewise polynomial per coordinate
                PolyTrajectory` (collocation,
                ruckig)
==============  =================================  ==========================================

The path geometry ``path_eval(s)`` of the path kinds: an expression path is a generated
``path(s)`` Function; a waypoint (or point-to-point) path is its rotation-vector spline r(s)
(piecewise cubic, evaluated in C) and the generated ``path(r, dr, ddr)`` (psi = zyx(R_ref exp([r]))
and its chain-rule derivatives) plus the path's whole-turn offset. After the end a planned
trajectory holds its final posture at rest, as the simulator does.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..errors import InputError
from .functions import expression_function


@dataclass(frozen=True)
class ReferenceSpec:
    """A reference in exportable form.

    Attributes
    ----------
    kind : {"expression", "path", "path_spline", "poly"}
    duration : float
        s.
    function : casadi.Function or None
        ``reference(t) -> (psi, dpsi, ddpsi)``, or the path geometry ``path(s) -> (psi, dpsi_ds,
        ddpsi_ds2)`` (expression path) or ``path(r, dr, ddr) -> (psi, dpsi_ds, ddpsi_ds2)`` (waypoint
        path); None for kind "poly".
    t_knots, s, sdot : ndarray, shape (K + 1,) or (0,)
        Path timing (kind "path"): knot times (s), path positions, path rates (1/s).
    sddot : ndarray, shape (K,) or (0,)
        Path acceleration on each interval, 1/s^2.
    geometry : {"", "expression", "waypoints"}
        The path's geometry (path kinds).
    law_breaks : ndarray, shape (K + 1,)
        Breakpoints of s(t) (kind "path_spline") or psi(t) (kind "poly"), s, from 0.
    law_coefficients : ndarray, shape (order, K) or (order, K, 3)
        Their coefficients, highest power first, in t - law_breaks[i] (scipy PPoly layout).
    geo_breaks, geo_coefficients, geo_offset : ndarray
        A waypoint path's rotation-vector spline r(s): breaks (M,), coefficients (4, M - 1, 3), and
        the whole-turn offset added to psi (3,), rad.
    """

    kind: str
    duration: float
    function: ca.Function | None
    t_knots: np.ndarray
    s: np.ndarray
    sdot: np.ndarray
    sddot: np.ndarray
    geometry: str = ""
    law_breaks: np.ndarray = field(default_factory=lambda: np.zeros(0))
    law_coefficients: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    geo_breaks: np.ndarray = field(default_factory=lambda: np.zeros(0))
    geo_coefficients: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 3)))
    geo_offset: np.ndarray = field(default_factory=lambda: np.zeros(3))


#: a waypoint path's Euler angles evaluated pointwise (atan2 branches plus the start's whole turns) must
#: equal the unwrapped Python evaluation to this, rad, on :data:`_UNWRAP_SAMPLES` samples of s
_UNWRAP_TOL, _UNWRAP_SAMPLES = 1e-9, 2001


def _geometry(path) -> dict:
    """The exportable geometry of a path (see the module docstring)."""
    kind = getattr(path, "kind", "")
    if kind == "expression":
        return {"geometry": "expression",
                "function": expression_function("path", "s", path.expressions, ["psi", "dpsi_ds", "ddpsi_ds2"])}
    if kind in ("waypoints", "point_to_point"):
        s = np.linspace(0.0, 1.0, _UNWRAP_SAMPLES)
        offset = np.zeros(3) if path._offset is None else np.asarray(path._offset, float)
        raw = path._raw(s)[0] + offset
        gap = float(np.abs(path.evaluate(s)[0] - raw).max())
        if not gap <= _UNWRAP_TOL:
            raise InputError(f"reference: a {kind} path whose Euler angles cross +-pi (the pointwise evaluation differs "
                             f"from the unwrapped one by {gap:.3g} rad): the exporter evaluates psi(s) pointwise")
        fun = path._fun
        sp = path._spline
        return {"geometry": "waypoints",
                "function": ca.Function("path", fun.sx_in(), fun(*fun.sx_in()), ["r", "dr", "ddr"],
                                        ["psi", "dpsi_ds", "ddpsi_ds2"]),
                "geo_breaks": np.asarray(sp.x, float), "geo_coefficients": np.asarray(sp.c, float),
                "geo_offset": offset}
    raise InputError(f"reference: a planned trajectory on a path of kind {kind!r}: the exporter handles "
                     "expression, waypoints and point_to_point paths")


def reference_spec(reference) -> ReferenceSpec:
    """The exportable form of ``reference`` (a problem's motion or a planned trajectory).

    Raises
    ------
    InputError
        For reference kinds the exporter does not handle (tables, quintic moves), naming the kind;
        a waypoint path whose Euler angles cross +-pi.
    """
    from ..timing.smooth import SplinePathTrajectory
    from ..trajectory import PathTrajectory, PolyTrajectory
    empty = np.zeros(0)
    kind = getattr(reference, "kind", type(reference).__name__)
    if kind == "expression" and hasattr(reference, "expressions"):
        fun = expression_function("reference", "t", reference.expressions, ["psi", "dpsi", "ddpsi"])
        return ReferenceSpec("expression", float(reference.duration), fun, empty, empty, empty, empty)
    if isinstance(reference, PathTrajectory):
        return ReferenceSpec("path", float(reference.duration), t_knots=np.asarray(reference.t_knots, float),
                             s=np.asarray(reference.s, float), sdot=np.asarray(reference.sdot, float),
                             sddot=np.asarray(reference.sddot, float), **_geometry(reference.path))
    if isinstance(reference, SplinePathTrajectory):
        sp = reference.spline
        return ReferenceSpec("path_spline", float(reference.duration), t_knots=empty, s=empty, sdot=empty, sddot=empty,
                             law_breaks=np.asarray(sp.x, float), law_coefficients=np.asarray(sp.c, float),
                             **_geometry(reference.path))
    if isinstance(reference, PolyTrajectory):
        pp = reference.ppoly
        return ReferenceSpec("poly", float(reference.duration), None, empty, empty, empty, empty,
                             law_breaks=np.asarray(pp.x, float) - float(pp.x[0]), law_coefficients=np.asarray(pp.c, float))
    raise InputError(f"reference kind = {kind!r}: the exporter handles expression motions and planned "
                     "trajectories (topp, casadi, smooth, collocation, ruckig)")

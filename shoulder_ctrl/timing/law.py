"""The exact timing law of a planned trajectory as data: :func:`timing_law` and :func:`trajectory_from_law`.

A planner's trajectory is a piecewise polynomial, evaluated exactly (see :mod:`shoulder_ctrl.trajectory`):

* on a fixed path (``topp``, ``casadi``: :class:`~shoulder_ctrl.trajectory.PathTrajectory`; ``smooth``:
  :class:`~.smooth.SplinePathTrajectory`) the path position s(t) is a piecewise polynomial in t
  (quadratic: constant sddot per interval; cubic: constant path jerk) and psi = psi(s(t)) with the
  path's own geometry (expressions of s, or the waypoint spline on SO(3));
* off a path (``collocation``, ``ruckig``: :class:`~shoulder_ctrl.trajectory.PolyTrajectory`) psi(t)
  itself is a piecewise polynomial per coordinate.

:func:`timing_law` writes either as one JSON-able dict: breakpoints and coefficients in the layout of
``scipy.interpolate.PPoly`` (``coefficients[m][i]`` multiplies ``(t - breaks[i])**(order - 1 - m)``
on interval i, ``breaks[i] <= t < breaks[i + 1]``, the last interval closed), plus the path. Anyone can
resample it at any time with any PPoly evaluator; :func:`trajectory_from_law` rebuilds a trajectory
whose samples are the planner's to rounding (tested). The layout is documented field by field in
docs/export.md ("timing_law.json").
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import PPoly

from ..errors import InputError

#: the ``format`` key of every timing law written here
FORMAT = "shoulder_ctrl.timing_law/1"

_EVALUATION = {
    "path": ("t in [0, duration_s] (clipped); s = s(t) from time_law (clipped to [0, 1]), sdot = s'(t), "
             "sddot = s''(t); psi = path(s), dpsi = path'(s) sdot, ddpsi = path'(s) sddot + path''(s) sdot^2; "
             "after duration_s: psi(duration_s), dpsi = ddpsi = 0"),
    "poly": ("t in [0, duration_s] (clipped); psi = psi(t) from psi_law (each coordinate's piecewise polynomial), "
             "dpsi and ddpsi its first and second derivatives; after duration_s: psi(duration_s), dpsi = ddpsi = 0"),
}


def _ppoly_dict(breaks, coefficients, value: str, unit: str) -> dict:
    c = np.asarray(coefficients, float)
    return {"variable": "t", "variable_unit": "s", "value": value, "value_unit": unit,
            "order": int(c.shape[0]), "breaks": np.asarray(breaks, float), "coefficients": c}


def _path_dict(path) -> dict:
    kind = getattr(path, "kind", "")
    if kind == "expression":
        return {"kind": "expression", "variable": "s", "expressions": list(path.expressions),
                "axes": ["alpha", "beta", "gamma"], "unit": "rad"}
    if kind in ("waypoints", "point_to_point"):
        sp = path._spline
        return {"kind": kind, "points": np.asarray(path.points, float), "unit": "rad",
                "rotation_vector_spline": {"variable": "s", "breaks": np.asarray(sp.x, float),
                                           "coefficients": np.asarray(sp.c, float),
                                           "value": "r(s), rotation vector of R_ref^T R(psi), rad"},
                "offset_rad": np.asarray(path._offset if path._offset is not None else np.zeros(3), float),
                "evaluation": "R(s) = R_ZYX(points[0]) exp([r(s)]); psi(s) = zyx(R(s)) + offset_rad (atan2 branches, "
                              "then the whole turns that make psi(0) = points[0]); s clipped to [0, 1]"}
    raise InputError(f"timing law: a path of kind {kind!r}: must be 'expression', 'waypoints' or 'point_to_point'")


def timing_law(trajectory) -> dict:
    """The exact timing law of a planned trajectory as a JSON-able dict (see the module docstring).

    Parameters
    ----------
    trajectory : PathTrajectory, SplinePathTrajectory or PolyTrajectory
        A planner's trajectory (:attr:`shoulder_ctrl.timing.TimingResult.trajectory`).

    Returns
    -------
    dict
        ``format``, ``kind`` ("path" or "poly"), ``planner_kind`` (the trajectory's own kind),
        ``duration_s``, ``evaluation`` (the rule in words), and ``time_law`` (s(t)) with ``path``, or
        ``psi_law`` (psi(t), coefficients of shape (order, K, 3)).

    Raises
    ------
    InputError
        Any other kind of reference (a table, an expression motion), naming it.
    """
    from ..trajectory import PathTrajectory, PolyTrajectory
    from .smooth import SplinePathTrajectory
    T = float(trajectory.duration)
    if isinstance(trajectory, PathTrajectory):
        # s(t) = s_i + sdot_i tau + sddot_i tau^2 / 2 on [t_i, t_i+1]
        c = np.vstack([0.5 * trajectory.sddot, trajectory.sdot[:-1], trajectory.s[:-1]])
        law = _ppoly_dict(trajectory.t_knots, c, "s (path position, 0..1)", "1")
    elif isinstance(trajectory, SplinePathTrajectory):
        law = _ppoly_dict(trajectory.spline.x, trajectory.spline.c, "s (path position, 0..1)", "1")
    elif isinstance(trajectory, PolyTrajectory):
        pp = trajectory.ppoly
        if float(pp.x[0]) != 0.0:
            pp = PPoly(pp.c, pp.x - pp.x[0])
        return {"format": FORMAT, "kind": "poly", "planner_kind": trajectory.kind, "duration_s": T,
                "evaluation": _EVALUATION["poly"],
                "psi_law": dict(_ppoly_dict(pp.x, pp.c, "psi = (alpha, beta, gamma), ZYX Euler angles", "rad"),
                                axes=["alpha", "beta", "gamma"])}
    else:
        raise InputError(f"timing law: reference kind {getattr(trajectory, 'kind', type(trajectory).__name__)!r}: "
                         "must be a planned trajectory (path, path_spline, collocation, ruckig)")
    return {"format": FORMAT, "kind": "path", "planner_kind": trajectory.kind, "duration_s": T,
            "evaluation": _EVALUATION["path"], "time_law": law, "path": _path_dict(trajectory.path)}


def path_from_law(data: dict):
    """The :class:`~shoulder_ctrl.paths.Path` of a timing law's ``path`` entry (rebuilt from its definition)."""
    from ..paths import ExpressionPath, WaypointPath
    kind = data.get("kind")
    if kind == "expression":
        return ExpressionPath(tuple(str(e) for e in data["expressions"]))
    if kind in ("waypoints", "point_to_point"):
        return WaypointPath(np.asarray(data["points"], float), kind=kind)
    raise InputError(f"timing law: path.kind = {kind!r}: must be 'expression', 'waypoints' or 'point_to_point'")


def trajectory_from_law(data: dict):
    """Rebuild the trajectory of a :func:`timing_law` dict (as read back from its JSON).

    Returns
    -------
    Trajectory
        A :class:`~.smooth.SplinePathTrajectory` (kind "path": s(t) of any order on the rebuilt path)
        or a :class:`~shoulder_ctrl.trajectory.PolyTrajectory` (kind "poly").

    Raises
    ------
    InputError
        Not a timing law of this format, or an inconsistent one (one line naming the key).
    """
    from ..trajectory import PolyTrajectory
    from .smooth import SplinePathTrajectory
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        got = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise InputError(f"timing law: format = {got!r}: must be {FORMAT!r}")
    kind = data.get("kind")
    key = {"path": "time_law", "poly": "psi_law"}.get(kind)
    if key is None:
        raise InputError(f"timing law: kind = {kind!r}: must be 'path' or 'poly'")
    law = data.get(key)
    try:
        breaks = np.asarray(law["breaks"], float)
        c = np.asarray(law["coefficients"], float)
        pp = PPoly(c, breaks)
    except (TypeError, KeyError, ValueError) as exc:
        raise InputError(f"timing law: {key}: breaks and coefficients must form a piecewise polynomial ({exc})") from None
    if not (np.all(np.isfinite(c)) and breaks[0] == 0.0):
        raise InputError(f"timing law: {key}: coefficients must be finite and breaks start at 0 s")
    if kind == "poly":
        if c.ndim != 3 or c.shape[2] != 3:
            raise InputError(f"timing law: psi_law.coefficients has shape {c.shape}: must be (order, K, 3)")
        return PolyTrajectory(pp, str(data.get("planner_kind", "poly")))
    if c.ndim != 2:
        raise InputError(f"timing law: time_law.coefficients has shape {c.shape}: must be (order, K)")
    return SplinePathTrajectory(path_from_law(data.get("path") or {}), pp)

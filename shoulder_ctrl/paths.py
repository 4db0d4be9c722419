"""Geometric paths psi(s) of the platform orientation, s in [0, 1].

A path only knows its geometry: ``path.evaluate(s)`` returns psi(s), psi'(s) = dpsi/ds and
psi''(s) = d^2 psi / ds^2, each of shape (N, 3), for s of shape (N,), in one vectorised call.
The timing of a path (how fast s runs) is :mod:`shoulder_ctrl.timing`'s business.

Three kinds:

* :class:`ExpressionPath`: analytic expressions of ``s`` (the paper's Eq. 27 cycle is
  ``pi/6*sin(2*pi*s)``, ``pi/6*cos(2*pi*s)``, ``pi/6*sin(2*pi*s)``); derivatives are exact
  (CasADi differentiation of the parsed expressions).
* :class:`WaypointPath`: a C2 spline through orientation waypoints. The interpolation is done
  on the rotation group, not on the Euler angles: each waypoint's rotation R_k is written as
  R_k = R_ref exp([r_k]) with R_ref the first waypoint and r_k the rotation vector (log map);
  a C2 cubic spline r(s) runs through the r_k with knots at the cumulative geodesic angle
  between consecutive waypoints (normalised to [0, 1]), and psi(s) = zyx(R_ref exp([r(s)])).
  The knot spacing and the curve do not depend on the Euler-angle chart (they depend only on
  the rotations and on the choice of R_ref); psi', psi'' are exact chain-rule derivatives.
  Rotations must stay within pi rad of R_ref.
* :func:`point_to_point`: the geodesic (shortest rotation) from one posture to another, a
  two-waypoint :class:`WaypointPath` (r(s) = s log(R_a^T R_b), uniform angular speed in s).

``path_from_table(node)`` reads a problem file's ``[path]`` table (see :func:`path_from_table`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
from scipy.interpolate import CubicSpline

from .batch import BatchFunction
from .config import Node
from .errors import InputError
from .kinematics import rotation_zyx
from .motion import ExpressionError, parse_expression, parse_motion


class Path:
    """Base class of geometric paths psi(s), s in [0, 1].

    Attributes
    ----------
    kind : str
    start_velocity, goal_velocity : ndarray, shape (3,)
        Boundary platform rates dpsi/dt, rad/s, used by free point-to-point planners (the
        path-following planners start and stop at rest unless told otherwise).
    """

    kind = "path"

    def __getstate__(self) -> dict:
        """Pickled without the compiled evaluator ``_batch`` (native code, not picklable): it is
        compiled again (loaded from the disk cache) at the first :meth:`evaluate` after unpickling."""
        state = dict(self.__dict__)
        state.pop("_batch", None)
        return state

    def evaluate(self, s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """psi, psi', psi'' at path positions ``s`` (shape (N,)), each shape (N, 3): rad, rad, rad."""
        raise NotImplementedError

    def __call__(self, s, order: int = 0) -> np.ndarray:
        """psi^(order)(s), shape (N, 3) for s of shape (N,) or (3,) for a scalar s."""
        scalar = np.ndim(s) == 0
        out = self.evaluate(np.atleast_1d(np.asarray(s, float)))[order]
        return out[0] if scalar else out

    @property
    def start(self) -> np.ndarray:
        """psi(0), shape (3,), rad."""
        return self(0.0)

    @property
    def goal(self) -> np.ndarray:
        """psi(1), shape (3,), rad."""
        return self(1.0)

    def waypoints(self, n: int = 9) -> np.ndarray:
        """Postures to pass through when a planner needs waypoints, shape (n, 3), rad."""
        return self.evaluate(np.linspace(0.0, 1.0, n))[0]

    def length(self, n: int = 2001) -> float:
        """Length of the path in Euler-angle space, integral of |psi'(s)| ds, rad."""
        s = np.linspace(0.0, 1.0, n)
        d = np.linalg.norm(self.evaluate(s)[1], axis=1)
        return float(np.sum(0.5 * (d[1:] + d[:-1]) * np.diff(s)))


@dataclass(frozen=True, eq=False)
class ExpressionPath(Path):
    """psi(s) from three expressions of ``s`` (see :func:`shoulder_ctrl.motion.parse_expression`).

    Parameters
    ----------
    expressions : tuple of 3 str
        alpha(s), beta(s), gamma(s), rad.
    """

    expressions: tuple
    kind: str = "expression"
    start_velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    goal_velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self):
        if len(self.expressions) != 3:
            raise InputError(f"ExpressionPath: expressions has {len(self.expressions)} entries: must have 3")
        s = ca.SX.sym("s")
        try:
            psi = ca.vertcat(*[parse_expression(e, {"s": s}) for e in self.expressions])
        except ExpressionError as exc:
            raise InputError(f"ExpressionPath: {exc}") from None
        d1 = ca.jacobian(psi, s)
        d2 = ca.jacobian(d1, s)
        fun = ca.Function("path", [s], [psi, d1, d2], ["s"], ["psi", "dpsi_ds", "ddpsi_ds2"])
        object.__setattr__(self, "_fun", fun)

    def evaluate(self, s):
        s = np.atleast_1d(np.asarray(s, float))
        if not hasattr(self, "_batch"):   # compiled to C on first use (cached on disk)
            from .codegen import compiled
            object.__setattr__(self, "_batch", BatchFunction(compiled(self._fun)))
        return tuple(self._batch(s))


# ------------------------------------------------------------------ rotation helpers
def _so3_exp(r):
    """Rotation matrix exp([r]) (CasADi), smooth at r = 0 (series below |r|^2 = 1e-4)."""
    t2 = ca.dot(r, r)
    t = ca.sqrt(t2 + 1e-300)
    A = ca.if_else(t2 < 1e-4, 1 - t2 / 6 + t2**2 / 120 - t2**3 / 5040, ca.sin(t) / t)
    B = ca.if_else(t2 < 1e-4, 0.5 - t2 / 24 + t2**2 / 720 - t2**3 / 40320, (1 - ca.cos(t)) / t2)
    S = ca.skew(r)
    return ca.DM.eye(3) + A * S + B * ca.mtimes(S, S)


def _zyx_from_R(R):
    """ZYX Euler angles (alpha, beta, gamma) of R = Rz Ry Rx (CasADi), away from beta = +-pi/2."""
    alpha = ca.atan2(R[1, 0], R[0, 0])
    beta = ca.atan2(-R[2, 0], ca.sqrt(R[0, 0] ** 2 + R[1, 0] ** 2))
    gamma = ca.atan2(R[2, 1], R[2, 2])
    return ca.vertcat(alpha, beta, gamma)


def rotation_matrix(psi) -> np.ndarray:
    """R_ZYX(psi) as a numpy array, shape (3, 3)."""
    return np.asarray(ca.DM(rotation_zyx(ca.DM(np.asarray(psi, float)))).full())


def so3_log(R) -> np.ndarray:
    """Rotation vector r with exp([r]) = R, shape (3,), |r| < pi (numpy)."""
    R = np.asarray(R, float)
    cos_t = np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)
    t = np.arccos(cos_t)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if t < 1e-8:
        return 0.5 * w
    if np.pi - t < 1e-6:
        raise InputError(f"rotation of {t:.6f} rad: must be less than pi rad from the reference waypoint")
    return t / (2 * np.sin(t)) * w


@dataclass(frozen=True, eq=False)
class WaypointPath(Path):
    """A C2 spline on the rotation group through orientation waypoints (see the module docstring).

    Parameters
    ----------
    points : ndarray, shape (M, 3)
        Waypoint postures psi_k, rad (M >= 2). The path passes through every one.
    """

    points: np.ndarray
    kind: str = "waypoints"
    start_velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    goal_velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self):
        pts = np.asarray(self.points, float)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 2:
            raise InputError(f"WaypointPath: points has shape {pts.shape}: must be (M, 3) with M >= 2")
        if not np.all(np.isfinite(pts)):
            raise InputError("WaypointPath: points must be finite numbers")
        object.__setattr__(self, "points", pts)
        R_ref = rotation_matrix(pts[0])
        rvecs = np.array([so3_log(R_ref.T @ rotation_matrix(p)) for p in pts])
        steps = [np.linalg.norm(so3_log(rotation_matrix(pts[k]).T @ rotation_matrix(pts[k + 1])))
                 for k in range(len(pts) - 1)]
        total = float(np.sum(steps))
        if total < 1e-9:
            knots = np.linspace(0.0, 1.0, len(pts))   # zero-length path: caught by the planners
        else:
            if min(steps) < 1e-9:
                k = int(np.argmin(steps))
                raise InputError(f"WaypointPath: waypoints {k} and {k + 1} are the same rotation: "
                                 "consecutive waypoints must differ")
            knots = np.concatenate([[0.0], np.cumsum(steps) / total])
        bc = "not-a-knot" if len(pts) >= 4 else ("natural" if len(pts) == 3 else "not-a-knot")
        spline = CubicSpline(knots, rvecs, axis=0, bc_type=bc)
        r, dr, ddr = ca.SX.sym("r", 3), ca.SX.sym("dr", 3), ca.SX.sym("ddr", 3)
        psi = _zyx_from_R(ca.mtimes(ca.DM(R_ref), _so3_exp(r)))
        J = ca.jacobian(psi, r)
        d1 = ca.mtimes(J, dr)
        d2 = ca.mtimes(J, ddr) + ca.jtimes(d1, r, dr)
        fun = ca.Function("waypoint_path", [r, dr, ddr], [psi, d1, d2])
        object.__setattr__(self, "_spline", spline)
        object.__setattr__(self, "_fun", fun)
        object.__setattr__(self, "knots", knots)
        object.__setattr__(self, "_offset", None)
        # Euler angles leave atan2 in (-pi, pi]; shift whole turns so psi(0) = points[0]
        p0 = self._raw(np.array([0.0]))[0][0]
        object.__setattr__(self, "_offset", np.round((pts[0] - p0) / (2 * np.pi)) * 2 * np.pi)

    def _raw(self, s):
        sp = self._spline
        s = np.clip(s, 0.0, 1.0)
        r, dr, ddr = sp(s), sp(s, 1), sp(s, 2)
        if not hasattr(self, "_batch"):   # compiled to C on first use (cached on disk)
            from .codegen import compiled
            object.__setattr__(self, "_batch", BatchFunction(compiled(self._fun)))
        psi, d1, d2 = self._batch(r, dr, ddr)
        return psi, d1, d2

    def evaluate(self, s):
        s = np.atleast_1d(np.asarray(s, float))
        psi, d1, d2 = self._raw(s)
        psi = np.unwrap(psi, axis=0)
        if self._offset is not None:
            psi = psi + self._offset
        return psi, d1, d2

    def waypoints(self, n: int = 0) -> np.ndarray:
        return self.points.copy()


def point_to_point(start, goal, start_velocity=None, goal_velocity=None) -> WaypointPath:
    """The geodesic from posture ``start`` to ``goal`` (shapes (3,), rad) as a path.

    ``start_velocity`` / ``goal_velocity`` (dpsi/dt, rad/s, default 0) are the boundary rates
    free point-to-point planners must meet.
    """
    sv = np.zeros(3) if start_velocity is None else np.asarray(start_velocity, float).reshape(3)
    gv = np.zeros(3) if goal_velocity is None else np.asarray(goal_velocity, float).reshape(3)
    path = WaypointPath(np.array([start, goal], float), kind="point_to_point",
                        start_velocity=sv, goal_velocity=gv)
    return path


def path_from_table(node: Node) -> Path:
    """Build a path from a problem file's ``[path]`` table (validated; unknown keys rejected).

    Schema (angles rad, rates rad/s)::

        [path]
        kind = "expression"             # alpha, beta, gamma: expressions of s in [0, 1]
        alpha = "pi/6*sin(2*pi*s)"
        beta = "pi/6*cos(2*pi*s)"
        gamma = "pi/6*sin(2*pi*s)"

        kind = "waypoints"              # a C2 spline on SO(3) through the waypoints
        waypoints = [[0, 0, 0], [0.3, 0.1, 0], [0.2, 0.4, 0.1]]

        kind = "point_to_point"         # the geodesic from start to goal
        start = [0, 0, 0]
        goal = [0.5, 0.2, -0.3]
        start_velocity = [0, 0, 0]      # optional, for the free point-to-point planner
        goal_velocity = [0, 0, 0]

    Raises
    ------
    ProblemFileError
        Naming the file, key, value and rule.
    """
    kind = node.str("kind", choices=("expression", "waypoints", "point_to_point"))
    if kind == "expression":
        texts = {key: node.str(key) for key in ("alpha", "beta", "gamma")}
        try:
            parse_motion(texts, "s", np.linspace(0.0, 1.0, 1001))
        except ExpressionError as exc:
            raise node.error(exc.key, texts[exc.key], str(exc)) from None
        node.finish()
        return ExpressionPath(tuple(texts.values()))
    if kind == "waypoints":
        pts = node.data.get("waypoints")
        if not isinstance(pts, list) or len(pts) < 2:
            raise node.error("waypoints", pts if pts is not None else "missing",
                             "must be a list of at least 2 postures [alpha, beta, gamma]")
        arr = node.matrix("waypoints", (len(pts), 3))
        node.finish()
        try:
            return WaypointPath(arr)
        except InputError as exc:
            raise node.error("waypoints", arr.tolist(), str(exc)) from None
    start = node.vector("start", 3)
    goal = node.vector("goal", 3)
    sv = node.vector("start_velocity", 3, np.zeros(3))
    gv = node.vector("goal_velocity", 3, np.zeros(3))
    node.finish()
    try:
        return point_to_point(start, goal, sv, gv)
    except InputError as exc:
        raise node.error("goal", goal.tolist(), str(exc)) from None


def problem_path(problem) -> Path:
    """The ``[path]`` of a problem (see :func:`path_from_table`).

    Raises
    ------
    ProblemFileError
        If the problem file has no ``[path]`` table or it is malformed.
    """
    from .errors import ProblemFileError
    raw = problem.raw.get("path")
    if raw is None:
        raise ProblemFileError(f"{problem.path}: path: required table is missing (needed for timing)")
    if not isinstance(raw, dict):
        raise ProblemFileError(f"{problem.path}: path = {raw!r}: must be a table")
    # one Path per table content: its compiled evaluation and batched maps are reused by every
    # plan of problems sharing the table (co-design times the same path for many candidates)
    key = json.dumps(raw, sort_keys=True, default=repr)
    path = _PROBLEM_PATHS.get(key)
    if path is None:
        path = path_from_table(Node(raw, str(problem.path), "path"))
        if len(_PROBLEM_PATHS) >= 32:
            _PROBLEM_PATHS.clear()
        _PROBLEM_PATHS[key] = path
    return path


_PROBLEM_PATHS: dict[str, Path] = {}

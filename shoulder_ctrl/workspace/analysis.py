"""The workspace analysis itself: measures at a batch of orientations, their statistics, and
:func:`workspace` over a problem's cone, torsion slices, path and motion (see :mod:`shoulder_ctrl.workspace`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import kinematics as kin
from .geometry import (ConeGrid, angle, chart, cone_grid, cone_margin, cone_measure, euler_rate_inverse_product,
                       inverse_condition, link_angle, tilt_torsion_rotation, zyx_angles)
from .settings import WorkspaceSettings, workspace_settings

#: |cos beta| below which the ZYX chart cannot carry the velocity map (dexterity NaN there)
CHART_TOL = 1e-9
#: samples along a problem's path (in s) and motion (in t)
PATH_SAMPLES = 501
MOTION_SAMPLES = 1001


@dataclass(frozen=True)
class OrientationMeasures:
    """Measures at N orientations (see the module docstring); NaN where an orientation is unreachable.

    Attributes
    ----------
    psi : ndarray (N, 3)
        ZYX Euler angles of each orientation, rad.
    reach_margin : ndarray (N, 3)
        Per limb, the distance of angle(U_i, V_i) inside the interval where the two cones meet, rad.
    reachable : ndarray (N,) of bool
        Every limb's margin > 0.
    dexterity : ndarray (N,)
        Inverse condition number of the omega -> dtheta map, in [0, 1].
    serial : ndarray (N, 3)
        Serial measure per limb / its home value.
    parallel, euler : ndarray (N,)
        Parallel and Euler-chart measures / their home values.
    link_angle : ndarray (N,)
        Least angle between links of different limbs, rad.
    raw_serial, raw_parallel : ndarray (N, 3), (N,)
        The model's measures themselves (what :meth:`ShoulderModel.check_posture` compares).
    """

    psi: np.ndarray
    reach_margin: np.ndarray
    reachable: np.ndarray
    dexterity: np.ndarray
    serial: np.ndarray
    parallel: np.ndarray
    euler: np.ndarray
    link_angle: np.ndarray
    raw_serial: np.ndarray
    raw_parallel: np.ndarray

    @property
    def nearest(self) -> np.ndarray:
        """Distance to the nearest singularity of the mechanism (serial or parallel, normalised), (N,)."""
        return np.minimum(self.serial.min(axis=1), self.parallel)

    @property
    def chart_singular(self) -> np.ndarray:
        """Reachable orientations where the ZYX chart cannot carry the velocity map, (N,) of bool."""
        return self.reachable & ~np.isfinite(self.dexterity)


def _raw_measures(model, psi):
    serial, A, euler = model.np.call("singularity", psi)
    return (np.asarray(serial).reshape(-1, 3), inverse_condition(np.asarray(A).reshape(-1, 3, 3)),
            np.asarray(euler).reshape(-1))


def home_measures(model) -> dict:
    """The model's raw measures at the home posture psi = 0 (the normalisers): serial (3,), parallel, euler."""
    serial, parallel, euler = _raw_measures(model, np.zeros((1, 3)))
    return {"serial": serial[0], "parallel": float(parallel[0]), "euler": float(euler[0])}


def velocity_jacobian(model, psi) -> np.ndarray:
    """J with dtheta = J omega (omega the platform's angular velocity, fixed frame), (N, 3, 3):
    K E^-1 from the model's ``velocity_map``; NaN where |cos beta| < :data:`CHART_TOL`."""
    psi = np.asarray(psi, float).reshape(-1, 3)
    K = np.asarray(model.np.velocity_map(psi)).reshape(-1, 3, 3)
    _, E = chart(psi)
    J = euler_rate_inverse_product(K, E)
    J[np.abs(np.cos(psi[:, 1])) < CHART_TOL] = np.nan
    return J


def evaluate_orientations(model, psi=None, R=None, *, links: bool = True, home: dict | None = None
                          ) -> OrientationMeasures:
    """Reachability, singularity distances, dexterity and link clearance at orientations given by
    ``psi`` (N, 3) or ``R`` (N, 3, 3) (see the module docstring).

    Parameters
    ----------
    model : ShoulderModel
        Its ``ik``, ``velocity_map`` and ``singularity`` Functions are used (compile them first for speed).
    links : bool
        Also compute the link clearance (else NaN).
    home : dict, optional
        :func:`home_measures` of the model (computed when not given).
    """
    mech = model.mechanism
    if psi is None:
        psi = zyx_angles(R)
    psi = np.asarray(psi, float).reshape(-1, 3)
    R, _ = chart(psi)
    n = len(psi)
    U = np.asarray(mech.base_axes, float).T                  # (3, limb), component-first
    W0 = kin.initial_middle_axes(mech).T
    V0 = np.asarray(mech.platform_axes, float)
    alpha1, alpha2 = angle(U, W0), angle(W0, V0.T)           # the link angles, (limb,)
    V = np.einsum("nij,kj->ikn", R, V0)                       # (3, limb, N)
    margin = cone_margin(U[:, :, None], V, alpha1[:, None], alpha2[:, None]).T
    reachable = (margin > 0).all(axis=1)
    home = home_measures(model) if home is None else home
    nan = np.full(n, np.nan)
    dex, serial, parallel, euler, lnk = nan.copy(), np.full((n, 3), np.nan), nan.copy(), nan.copy(), nan.copy()
    rs, rp = np.full((n, 3), np.nan), nan.copy()
    k = np.flatnonzero(reachable)
    if k.size:
        p = psi[k]
        rs[k], rp[k], e = _raw_measures(model, p)
        serial[k], parallel[k], euler[k] = rs[k] / home["serial"], rp[k] / home["parallel"], e / home["euler"]
        dex[k] = inverse_condition(velocity_jacobian(model, p))
        if links:
            lnk[k] = link_angle(mech, R[k], np.asarray(model.np.ik(p)).reshape(-1, 3))
    return OrientationMeasures(psi, margin, reachable, dex, serial, parallel, euler, lnk, rs, rp)


def _stats(m: OrientationMeasures, weights: np.ndarray) -> dict:
    """Weighted statistics of measures over a set (weights: the set's measure per orientation)."""
    w = np.asarray(weights, float).reshape(-1)
    ok = m.reachable & np.isfinite(m.dexterity)
    out = {"orientations": int(len(w)), "reachable_fraction": float(w[m.reachable].sum() / w.sum()) if w.sum() else 0.0,
           "chart_singular": int(m.chart_singular.sum())}
    if not ok.any():
        return out | {"gci": None}
    d, wk = m.dexterity[ok], w[ok]
    i = int(np.flatnonzero(ok)[np.argmin(d)])
    near = m.nearest
    j = int(np.nanargmin(near))
    out |= {"gci": float(np.sum(wk * d) / wk.sum()), "min_dexterity": float(d.min()), "max_dexterity": float(d.max()),
            "min_dexterity_at_psi": m.psi[i].tolist(),
            "min_serial": float(np.nanmin(m.serial)), "min_parallel": float(np.nanmin(m.parallel)),
            "min_euler": float(np.nanmin(m.euler)), "min_nearest_singularity": float(near[j]),
            "nearest_singularity_at_psi": m.psi[j].tolist(),
            "nearest_singularity_kind": "parallel" if m.parallel[j] <= m.serial[j].min() else
            f"serial (limb {int(np.argmin(m.serial[j])) + 1})",
            "min_raw_serial": float(np.nanmin(m.raw_serial)), "min_raw_parallel": float(np.nanmin(m.raw_parallel))}
    if np.isfinite(m.link_angle).any():
        out["min_link_angle"] = float(np.nanmin(m.link_angle))
    return out


def _arc_weights(psi: np.ndarray) -> np.ndarray:
    """Trapezoid weights of samples along a curve of rotations by the rotation angle between neighbours, (N,)."""
    R, _ = chart(psi)
    rel = np.einsum("nji,njk->nik", R[:-1], R[1:])
    step = np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1.0, 1.0))
    w = np.zeros(len(psi))
    w[:-1] += step / 2
    w[1:] += step / 2
    return w


# ----------------------------------------------------------------------------- the whole analysis
@dataclass(frozen=True)
class Curve:
    """Measures along a problem's path (``kind`` "path", abscissa s) or motion ("motion", t in s)."""

    kind: str
    x: np.ndarray
    measures: OrientationMeasures
    weights: np.ndarray

    def summary(self) -> dict:
        """Statistics along the curve (the GCI weighted by the rotation angle for a path, by time for a motion)."""
        return {"kind": self.kind, "samples": len(self.x), "weighting": "rotation angle" if self.kind == "path"
                else "time"} | _stats(self.measures, self.weights)


@dataclass(frozen=True)
class WorkspaceResult:
    """Workspace and dexterity of one mechanism over the cone and the problem's path and motion.

    Attributes
    ----------
    settings : WorkspaceSettings
    grid : ConeGrid
    cone : OrientationMeasures
        At the grid's cells, N = nt * nd * ns in C order of (tilt, direction, torsion).
    slices : tuple of (float, OrientationMeasures)
        Per torsion of ``settings.torsions``, the measures on the (tilt, direction) cells, nt * nd.
    curves : tuple of Curve
        The problem's path and motion, those it has.
    home : dict
        The model's raw measures at psi = 0 and the dexterity there.
    success : bool
        Every orientation reachable, the model's serial and parallel measures above
        :meth:`ShoulderModel.check_posture`'s tolerances, links no closer than ``min_link_angle``.
    message : str
    """

    mechanism: str
    settings: WorkspaceSettings
    grid: ConeGrid
    cone: OrientationMeasures
    slices: tuple
    curves: tuple
    home: dict
    success: bool
    message: str

    def summary(self) -> dict:
        """JSON-able summary (angles in rad; distances normalised to the home posture's measures)."""
        s = self.settings
        return {"mechanism": self.mechanism, "success": self.success, "message": self.message,
                "settings": s.summary(),
                "home": {"dexterity": self.home["dexterity"], "serial": [float(v) for v in self.home["serial"]],
                         "parallel": self.home["parallel"], "euler": self.home["euler"]},
                "cone": {"measure": float(self.grid.weights.sum()),
                         "measure_closed_form": cone_measure(s.max_tilt, s.torsion[1] - s.torsion[0]),
                         "grid": [len(self.grid.tilt), len(self.grid.direction), len(self.grid.torsion)]}
                | _stats(self.cone, self.grid.weights),
                "slices": [{"torsion": t} | _stats(m, self.grid.weights[:, :, 0]) for t, m in self.slices],
                "curves": [c.summary() for c in self.curves]}


def _verdict(mech_name, parts, settings, model_tols) -> tuple[bool, str]:
    serial_tol, parallel_tol = model_tols
    for name, m in parts:
        if not m.reachable.all():
            k = int(np.argmin(m.reachable))
            limb = int(np.argmin(m.reach_margin[k])) + 1
            return False, (f"{name}: {int((~m.reachable).sum())} of {len(m.reachable)} orientations unreachable "
                           f"(first at psi = ({', '.join(f'{v:.4f}' for v in m.psi[k])}) rad: limb {limb}'s cones do not meet)")
        if np.nanmin(m.raw_serial) < serial_tol:
            return False, f"{name}: a serial singularity: |U_i x V_i| = {np.nanmin(m.raw_serial):.3g} < {serial_tol:g}"
        if np.nanmin(m.raw_parallel) < parallel_tol:
            return False, (f"{name}: a parallel singularity: inverse condition number of A = "
                           f"{np.nanmin(m.raw_parallel):.3g} < {parallel_tol:g}")
        if settings.min_link_angle > 0 and np.nanmin(m.link_angle) < settings.min_link_angle:
            return False, (f"{name}: links of two limbs come within {np.nanmin(m.link_angle):.4g} rad "
                           f"< min_link_angle = {settings.min_link_angle:g} rad")
    return True, f"{mech_name}: every orientation reachable and clear of the singularities"


def workspace(problem, settings: WorkspaceSettings | None = None) -> WorkspaceResult:
    """Workspace and dexterity of ``problem``'s mechanism over the cone of ``settings`` (default: the
    problem's ``[workspace]``) and along its path and motion (those it has)."""
    from ..model import PARALLEL_TOL, SERIAL_TOL
    settings = workspace_settings(problem) if settings is None else settings
    model = problem.model
    home = home_measures(model)
    home["dexterity"] = float(inverse_condition(velocity_jacobian(model, np.zeros((1, 3))))[0])
    axis = settings.torsion_axis
    grid = cone_grid(settings.max_tilt, settings.torsion, settings.resolution)
    T, D, S = np.meshgrid(grid.tilt, grid.direction, grid.torsion, indexing="ij")
    cone = evaluate_orientations(model, R=tilt_torsion_rotation(T.ravel(), D.ravel(), S.ravel(), axis), home=home)
    T2, D2 = np.meshgrid(grid.tilt, grid.direction, indexing="ij")
    slices = tuple((float(t), evaluate_orientations(
        model, R=tilt_torsion_rotation(T2.ravel(), D2.ravel(), np.full(T2.size, t), axis), home=home))
        for t in settings.torsions)
    curves = []
    if "path" in problem.raw:
        from ..paths import problem_path
        s = np.linspace(0.0, 1.0, PATH_SAMPLES)
        psi = np.asarray(problem_path(problem).evaluate(s)[0])
        curves.append(Curve("path", s, evaluate_orientations(model, psi, home=home), _arc_weights(psi)))
    if problem.motion is not None:
        t = np.linspace(0.0, problem.motion.duration, MOTION_SAMPLES)
        w = np.full(len(t), t[1] - t[0])
        w[[0, -1]] /= 2
        curves.append(Curve("motion", t, evaluate_orientations(model, problem.motion.sample(t)[0], home=home), w))
    parts = [("cone", cone)] + [(f"torsion slice {t:g} rad", m) for t, m in slices] + [(c.kind, c.measures) for c in curves]
    ok, message = _verdict(problem.name, parts, settings, (SERIAL_TOL, PARALLEL_TOL))
    return WorkspaceResult(problem.name, settings, grid, cone, slices, tuple(curves), home, ok, message)

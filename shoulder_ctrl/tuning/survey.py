"""The workspace survey and the coupled 3-DOF loop over it.

* :func:`workspace_inertia` samples the joint-space inertia ``M_theta = K^-T M K^-1`` (rotor
  inertia included, as the model includes it) over the orientations the problem works in (a grid and
  random postures within +-``extent`` per Euler angle, or within the problem's ``[workspace]`` cone of
  tilt and torsion when it has one (:func:`survey_region`), plus the postures of a trajectory), skips
  postures near a singularity or out of reach, and keeps the minimum, nominal (home posture) and maximum
  effective inertia each motor sees, and the joint-space gravity stiffness
  ``G_theta = d tau_g / d theta`` at every posture (:class:`InertiaSurvey`).

  Why the set comes from the problem: the Euler box +-45 deg was chosen for the paper's shoulder (its
  Eq. 27 motion spans +-30 deg per angle; its parallel measure stays >= 0.27 of home over the box). A
  non-orthogonal design may meet its parallel singularities inside such a box (``problems/spm_symmetric``
  does: parallel measure down to 2.3 % of home's, effective inertia up to 255 x home's, joint-space
  gravity stiffness eigenvalues down to -255 N*m/rad against kp = 1.8 N*m/rad for 8 Hz), where no PD of
  the target's bandwidth can hold the platform: checking gains there judges the mechanism's
  singularities, not the gains, at postures the problem never visits (its path stays within tilt
  0.36 rad; over its ``[workspace]`` cone the parallel measure stays >= 21 % of home's).
* :func:`coupled_poles` linearises the coupled 3-DOF closed loop around postures at rest
  (``M_theta de'' + B de' + G_theta e = tau``, joint PD, the same sampling, lag, delay and
  velocity estimator as :mod:`.loop`) and returns its discrete closed-loop poles;
  :func:`scheduled_gains` scales the gains with the posture; :func:`check_gains` checks fixed
  gains over the survey.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import InputError, SingularPostureError
from .loop import _assemble, joint_loop, pole_frequency
from .plant import _continuous_plant, _zoh
from .target import _CASES, DesignTarget


@dataclass(frozen=True)
class InertiaSurvey:
    """The joint-space inertia over sampled postures.

    Attributes
    ----------
    psi : ndarray, shape (N, 3)
        Postures kept (not near a singularity), rad; row 0 is the home posture.
    M_theta : ndarray, shape (N, 3, 3)
        Joint-space inertia, kg*m^2.
    G_theta : ndarray, shape (N, 3, 3)
        Joint-space gravity stiffness d tau_g / d theta, N*m/rad.
    source : ndarray of str, shape (N,)
        "home", "grid", "random" or "trajectory".
    skipped : int
        Postures dropped as near-singular.
    extent : float
        Half-width of the sampled box per Euler angle, rad; for a cone survey, the largest |psi| component
        sampled (the half-width of the smallest Euler box around the cone's postures).
    region : dict or None
        The cone surveyed instead of the box (``{"kind": "cone", "max_tilt", "torsion", "torsion_axis"}``,
        rad, from the problem's ``[workspace]``), None for the Euler box.
    """

    psi: np.ndarray
    M_theta: np.ndarray
    G_theta: np.ndarray
    source: np.ndarray
    skipped: int
    extent: float
    region: dict | None = None

    def describe(self) -> str:
        """The surveyed set in words (degrees), for titles and tables."""
        if self.region is None:
            return f"+-{math.degrees(self.extent):.0f} deg per Euler angle"
        lo, hi = self.region["torsion"]
        return (f"tilt <= {math.degrees(self.region['max_tilt']):.0f} deg, torsion "
                f"{math.degrees(lo):.0f}..{math.degrees(hi):.0f} deg")

    @property
    def diagonal(self) -> np.ndarray:
        """Effective inertia of each joint, shape (N, 3), kg*m^2."""
        return np.diagonal(self.M_theta, axis1=1, axis2=2)

    def effective(self, case: str) -> np.ndarray:
        """Per-joint effective inertia for ``case`` in ("min", "nominal", "max"), shape (3,)."""
        d = self.diagonal
        return {"min": d.min(axis=0), "nominal": d[0], "max": d.max(axis=0)}[case]

    def argcase(self, case: str) -> np.ndarray:
        """Index of the posture of each joint's min / nominal / max effective inertia, shape (3,)."""
        d = self.diagonal
        return {"min": d.argmin(axis=0), "nominal": np.zeros(3, int), "max": d.argmax(axis=0)}[case]

    def coupling(self) -> np.ndarray:
        """Largest |M_theta_ij| / sqrt(M_ii M_jj) over the postures, per pair (12, 13, 23)."""
        d = self.diagonal
        return np.array([np.max(np.abs(self.M_theta[:, i, j]) / np.sqrt(d[:, i] * d[:, j]))
                         for i, j in ((0, 1), (0, 2), (1, 2))])

    def summary(self) -> dict:
        return {"n_postures": int(len(self.psi)), "skipped_singular": int(self.skipped), "extent_rad": self.extent,
                "region": self.region,
                "effective_inertia": {c: self.effective(c) for c in _CASES},
                "posture_of_min": self.psi[self.argcase("min")], "posture_of_max": self.psi[self.argcase("max")],
                "max_normalised_coupling": {"12": self.coupling()[0], "13": self.coupling()[1],
                                            "23": self.coupling()[2]},
                "gravity_stiffness_eig_range": [float(np.linalg.eigvalsh(self.G_theta).min()),
                                                float(np.linalg.eigvalsh(self.G_theta).max())]}


def gravity_stiffness_function(model):
    """casadi.Function psi -> G_theta = d tau_g / d theta (3x3), tau_g = inverse_dynamics(psi, 0, 0)."""
    import casadi as ca
    psi = ca.SX.sym("psi", 3)
    zero = ca.SX.zeros(3)
    tau_g = model.functions["inverse_dynamics"](psi, zero, zero)
    K = model.functions["velocity_map"](psi)
    G = ca.mtimes(ca.jacobian(tau_g, psi), ca.inv(K))
    return ca.Function("gravity_stiffness", [psi], [G], ["psi"], ["G_theta"])


def survey_region(problem):
    """The orientation set the tuning surveys for ``problem``: its ``[workspace]`` cone, or None (the Euler box).

    Returns
    -------
    WorkspaceSettings or None
        The validated ``[workspace]`` table (:func:`shoulder_ctrl.workspace.workspace_settings`) when the
        problem has one, else None.
    """
    if "workspace" not in problem.raw:
        return None
    from ..workspace import workspace_settings
    return workspace_settings(problem)


def cone_postures(region, grid: int, n_random: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """ZYX postures of a cone of tilt and torsion: its grid's cell centres and Haar-uniform random ones.

    Parameters
    ----------
    region : WorkspaceSettings
        ``max_tilt``, ``torsion`` (min, max) and ``torsion_axis`` are used (rad).
    grid : int
        Tilt cells of :func:`shoulder_ctrl.workspace.cone_grid` (2 x that many directions, as many torsions).
    n_random : int
        Random orientations, uniform in the Haar measure (cos tilt, direction and torsion uniform: the
        measure is sin(tilt) dtilt ddirection dtorsion), seeded.

    Returns
    -------
    grid_psi : ndarray, shape (2 grid^3, 3) (2 grid^2 for a single torsion)
    random_psi : ndarray, shape (n_random, 3)
    """
    from ..workspace import cone_grid, tilt_torsion_rotation, zyx_angles
    g = cone_grid(region.max_tilt, tuple(region.torsion), grid)
    t, d, s = np.meshgrid(g.tilt, g.direction, g.torsion, indexing="ij")
    grid_psi = zyx_angles(tilt_torsion_rotation(t.ravel(), d.ravel(), s.ravel(), region.torsion_axis))
    rng = np.random.default_rng(seed)
    tilt = np.arccos(rng.uniform(math.cos(region.max_tilt), 1.0, n_random))
    direction = rng.uniform(0.0, 2 * math.pi, n_random)
    torsion = rng.uniform(region.torsion[0], region.torsion[1], n_random)
    random_psi = zyx_angles(tilt_torsion_rotation(tilt, direction, torsion, region.torsion_axis))
    return grid_psi, random_psi.reshape(-1, 3)


def workspace_inertia(model, *, extent: float = math.pi / 4, grid: int = 7, n_random: int = 1000,
                      seed: int = 0, trajectory=None, n_trajectory: int = 400, region=None) -> InertiaSurvey:
    """Sample M_theta and G_theta over the workspace.

    Parameters
    ----------
    model : ShoulderModel
    extent : float
        Half-width of the box of ZYX Euler angles sampled, rad (0 < extent < pi/2); unused with ``region``.
    grid : int
        Points per axis of the regular grid (>= 2); with ``region``, the cone grid's tilt cells.
    n_random : int
        Extra uniformly random postures (seeded): uniform in the box, or Haar-uniform in the cone.
    trajectory : object with ``duration`` and ``sample(t)``, optional
        Its postures are added (``n_trajectory`` samples).
    region : WorkspaceSettings, optional
        A cone of tilt and torsion (a problem's ``[workspace]``, :func:`survey_region`) sampled instead of
        the Euler box (:func:`cone_postures`).

    Raises
    ------
    InputError
        On bad sizes.
    SingularPostureError
        If the home posture itself is near a singularity.
    """
    from ..model import EULER_TOL, PARALLEL_TOL, SERIAL_TOL
    if region is None and not 0 < extent < math.pi / 2:
        raise InputError(f"extent = {extent:g} rad: must be in (0, pi/2)")
    if grid < 2 or n_random < 0:
        raise InputError(f"grid = {grid}, n_random = {n_random}: need grid >= 2 and n_random >= 0")
    if region is None:
        axis = np.linspace(-extent, extent, grid)
        sampled = [np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3),
                   np.random.default_rng(seed).uniform(-extent, extent, (n_random, 3))]
    else:
        sampled = list(cone_postures(region, grid, n_random, seed))
    parts = [np.zeros((1, 3)), *sampled]
    src = [["home"], ["grid"] * len(sampled[0]), ["random"] * n_random]
    if trajectory is not None:
        t = np.linspace(0.0, float(trajectory.duration), n_trajectory)
        parts.append(np.asarray(trajectory.sample(t)[0], float))
        src.append(["trajectory"] * n_trajectory)
    psi = np.concatenate(parts)
    source = np.array(sum(src, []))
    serial, parallel, euler = model.np.singularity_measures(psi)
    with np.errstate(invalid="ignore"):      # NaN measures: out of reach (the cones do not meet), dropped
        keep = (serial.min(axis=1) >= SERIAL_TOL) & (parallel >= PARALLEL_TOL) & (euler >= EULER_TOL)
    if not keep[0]:
        model.check_posture(psi[0])
        raise SingularPostureError("the home posture psi = 0 is near a singularity")
    psi, source = psi[keep], source[keep]
    M = model.np.joint_inertia(psi)
    Gf = gravity_stiffness_function(model)
    G = _unmap(Gf, psi)
    if region is not None:
        extent = float(np.abs(psi).max())
        region = {"kind": "cone", "max_tilt": float(region.max_tilt), "torsion": [float(v) for v in region.torsion],
                  "torsion_axis": [float(v) for v in region.torsion_axis]}
    return InertiaSurvey(psi, np.asarray(M).reshape(-1, 3, 3), G, source, int((~keep).sum()), float(extent), region)


def _unmap(fun, psi: np.ndarray) -> np.ndarray:
    """Evaluate a psi -> 3x3 Function on (N, 3) postures in one mapped call: (N, 3, 3)."""
    out = np.asarray(fun.map(len(psi))(psi.T).full())          # 3 x 3N, sample k in columns 3k..3k+2
    return out.reshape(3, len(psi), 3).transpose(1, 0, 2)


# ------------------------------------------------------------------------------ coupled loop
def coupled_closed_loop(M_theta, G_theta, friction, kp, kd, target: DesignTarget, *, open_loop: bool = False,
                        gain_matrices: bool = False):
    """Closed-loop matrices of the coupled 3-DOF sampled PD loop, batched over postures.

    Parameters
    ----------
    M_theta, G_theta : ndarray, shape (N, 3, 3)
        Inertia (kg*m^2) and gravity stiffness (N*m/rad) at rest postures.
    friction : ndarray, shape (3,)
        Viscous friction, N*m*s/rad.
    kp, kd : ndarray, shape (3,), or (3, 3) with ``gain_matrices=True``
        Diagonal gains, or the full gain matrices of a coupled PD law (tau = Kp e + Kd de).
    target : DesignTarget
        Sampling, delay, lag, velocity estimator.

    Returns
    -------
    dict
        ``A`` (N, nx, nx), ``Br`` (N, nx, 3), ``Bw``, ``Cth`` (3, nx), ``Ky`` (3, nx).
    """
    M = np.asarray(M_theta, float)
    B = np.broadcast_to(np.diag(np.asarray(friction, float)), M.shape)
    Ac, Bc = _continuous_plant(M, B, np.asarray(G_theta, float), target.actuator_lag)
    Ad, Bd = _zoh(Ac, Bc, target.sample_time)
    return _assemble(Ad, Bd[..., :3], Bd[..., 3:], 3, target.sample_time, target.delay_ticks,
                     np.asarray(kp, float), np.asarray(kd, float), target.velocity, target.filter_pole,
                     open_loop=open_loop, gain_matrices=gain_matrices)


def coupled_poles(M_theta, G_theta, friction, kp, kd, target: DesignTarget, *,
                  gain_matrices: bool = False) -> np.ndarray:
    """Closed-loop poles of the coupled loop at every posture, shape (N, nx), complex.

    ``gain_matrices=True``: kp, kd are (3, 3) matrices of a coupled PD law (see :func:`coupled_closed_loop`).
    """
    return np.linalg.eigvals(coupled_closed_loop(M_theta, G_theta, friction, kp, kd, target,
                                                 gain_matrices=gain_matrices)["A"])


def scheduled_gains(kp, kd, survey: InertiaSurvey, M_theta) -> tuple[np.ndarray, np.ndarray]:
    """Gain scheduling over posture: each joint's gains scaled by its effective inertia.

    ``kp_j(psi) = kp_j M_jj(psi) / M_jj(design)`` (same for kd), with M_jj(design) the design
    (nominal) inertia of :attr:`InertiaSurvey.effective`. For a frictionless joint the per-joint
    loop L is then the same at every posture (L scales with gain / J), so the placed poles stay
    where they were placed; what is left is the coupling (off-diagonal M_theta, gravity stiffness).

    Parameters
    ----------
    kp, kd : ndarray, shape (3,)
    M_theta : ndarray, shape (N, 3, 3)

    Returns
    -------
    kp, kd : ndarray, shape (N, 3)
    """
    scale = np.diagonal(np.asarray(M_theta, float), axis1=-2, axis2=-1) / survey.effective("nominal")
    return np.asarray(kp, float) * scale, np.asarray(kd, float) * scale


def dominant_pole_stats(poles, ts: float, count: int = 6) -> dict:
    """Spread of the ``count`` slowest closed-loop poles (the three placed pairs) over postures.

    Parameters
    ----------
    poles : ndarray, shape (N, nx), complex

    Returns
    -------
    dict
        ``zeta_min``, ``zeta_max`` (damping ratio), ``wn_min_hz``, ``wn_max_hz`` over every
        posture's ``count`` largest-modulus poles, and ``max_modulus``.
    """
    poles = np.asarray(poles)
    idx = np.argsort(-np.abs(poles), axis=1)[:, :count]
    slow = np.take_along_axis(poles, idx, axis=1)
    wn, zeta = pole_frequency(slow, ts)
    return {"zeta_min": float(zeta.min()), "zeta_max": float(zeta.max()),
            "wn_min_hz": float(wn.min() / (2 * math.pi)), "wn_max_hz": float(wn.max() / (2 * math.pi)),
            "max_modulus": float(np.abs(poles).max())}


def check_gains(survey: InertiaSurvey, friction, kp, kd, target: DesignTarget):
    """Check joint PD gains over the workspace.

    Returns
    -------
    robustness : dict
        ``robustness[case][j]``: :class:`LoopFigures` of joint j at the min / nominal / max
        effective inertia.
    poles : ndarray, shape (N, nx), complex
        Coupled closed-loop poles at every surveyed posture.
    problems : list of str
        Empty when every loop is stable with positive margins and the coupled loop is stable at
        every posture; else one line per failure.
    """
    friction = np.asarray(friction, float)
    kp, kd = np.asarray(kp, float), np.asarray(kd, float)
    robustness = {}
    for case in _CASES:
        J = survey.effective(case)
        robustness[case] = [joint_loop(target, J[j], friction[j], kp[j], kd[j]).figures() for j in range(3)]
    poles = coupled_poles(survey.M_theta, survey.G_theta, friction, kp, kd, target)
    problems = []
    rho = np.abs(poles).max(axis=1)
    if rho.max() >= 1.0:
        k = int(np.argmax(rho))
        problems.append(f"coupled loop unstable at {int((rho >= 1).sum())} of {len(rho)} postures, worst psi = "
                        f"{np.round(survey.psi[k], 4).tolist()} rad (pole modulus {rho[k]:.4f})")
    for c in _CASES:
        for j, f in enumerate(robustness[c]):
            if not f.stable or not f.gain_margin_db > 0 or not f.phase_margin_deg > 0:
                problems.append(f"joint {j + 1} at {c} inertia {f.inertia:.4g} kg*m^2: GM {f.gain_margin_db:.3g} dB, "
                                f"PM {f.phase_margin_deg:.3g} deg, spectral radius {f.spectral_radius:.4f}")
    return robustness, poles, problems

"""The dynamics regressor tau = Y(psi, dpsi, ddpsi) pi and the base parameters of the closed chain.

pi are the standard inertial parameters (:data:`shoulder_ctrl.parametric.INERTIAL` within p, 89
values): 10 per body (m, m c, the inertia about O in the body frame; frame links, connecting links,
platform, payload) and per joint the reflected rotor inertia, viscous and Coulomb friction. The
joint torques are linear in pi, so Y = d tau / d pi (a CasADi jacobian; the parametric model checks
that Y does not depend on pi, ``regressor_is_linear``) and tau(pi) = Y pi holds to rounding.

Not every column of Y is independent. Structurally: every body turns about O, so its mass alone
never enters (only m c and the inertia about O: the 8 mass columns are zero); a frame link turns
about its fixed U_i, so only its inertia about U_i (I_xx, whose column is the rotor inertia's) and the
two components of m c normal to U_i act (gravity); the payload moves with the platform (its columns
are the platform's). That leaves at most 51 columns; the closed chain ties further ones together.
:func:`base_parameters` finds a numerically independent set from Y stacked over random regular
states: the columns, scaled to a common size, are taken in the order of pi, and a column is
independent when its residual after projection onto the independent columns before it exceeds
``rank_tol`` of its norm (Gram-Schmidt, twice; the classic numerical base parameters of Gautier
1990). Taking them in a fixed order makes the set the same for every seed and sample count (a
pivoted QR picks among equivalent columns by the noise of the samples). The mapping beta = pi_b +
K_d pi_d then gives tau = Y_b beta with Y_b the independent columns.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .parametric import INERTIAL, N_INERTIAL, parameter_names

#: a scaled column is dependent when its residual is below this fraction of its norm
RANK_TOL = 1e-9
#: a column is zero when its norm is below this fraction of the largest column's norm. With SI
#: parameters and the sampled states (O(1) rad, rad/s, O(10) rad/s^2) the natural columns lie within
#: a few decades of each other (about 10 to 1e4 N*m per unit on the shoulders shipped), while a
#: structurally zero column holds the rounding of the general formulas (1e-16 of the largest)
ZERO_TOL = 1e-10


def regressor(model, psi, dpsi, ddpsi) -> np.ndarray:
    """Y at the samples for the geometry of ``model`` (a ShoulderModel), shape (3, N_INERTIAL) or (N, 3, N_INERTIAL).

    Parameters
    ----------
    psi, dpsi, ddpsi : array_like, shape (3,) or (N, 3)
        rad, rad/s, rad/s^2.

    Returns
    -------
    Y : ndarray, shape (3, N_INERTIAL) or (N, 3, N_INERTIAL)
        tau = Y pi, N*m, with pi = :func:`inertial_parameters` (the geometry is ``model``'s; Y does
        not depend on pi).

    Notes
    -----
    The regressor Function is compiled at the first call (through the disk cache: about 1 s once per
    machine, then about 0.6 M samples/s here against about 4 k/s in CasADi's virtual machine).
    """
    model.parametric.compile(["regressor"], lazy=True)
    return model.parametric.np.call("regressor", psi, dpsi, ddpsi, model.parameters)


def inertial_parameters(model) -> np.ndarray:
    """pi of ``model``, shape (N_INERTIAL,) (SI: kg, kg*m, kg*m^2, N*m*s/rad, N*m)."""
    return np.asarray(model.parameters)[INERTIAL]


@dataclass(frozen=True)
class BaseParameters:
    """An independent set of inertial parameters and the map to it.

    Attributes
    ----------
    independent : ndarray of int, shape (r,)
        Indices into pi of the base parameters' leading columns (pi_b), ascending.
    dependent : ndarray of int, shape (N_INERTIAL - r,)
        The other indices (pi_d), ascending.
    K_d : ndarray, shape (r, N_INERTIAL - r)
        Y_d = Y_b K_d, so beta = pi_b + K_d pi_d and tau = Y_b beta.
    names : list of str
        Names of pi_b.
    diagonal : ndarray, shape (N_INERTIAL,)
        |R_kk| of the ordered orthogonalisation of the scaled columns, in the order of pi: each
        column's residual after the independent columns before it, relative to its norm (0 for a
        zero column); the rank's evidence (independent > ``rank_tol`` > dependent).
    """

    independent: np.ndarray
    dependent: np.ndarray
    K_d: np.ndarray
    names: list
    diagonal: np.ndarray

    @property
    def rank(self) -> int:
        """r, the number of base parameters."""
        return len(self.independent)

    def beta(self, pi) -> np.ndarray:
        """Base parameters of pi (shape (N_INERTIAL,) or (N, N_INERTIAL)): pi_b + K_d pi_d, shape (r,) or (N, r)."""
        pi = np.asarray(pi, float)
        return pi[..., self.independent] + pi[..., self.dependent] @ self.K_d.T

    def base_regressor(self, Y) -> np.ndarray:
        """Y_b: the independent columns of Y (..., 3, N_INERTIAL) -> (..., 3, r)."""
        return np.asarray(Y)[..., self.independent]


def regular_states(model, n_samples: int, rng, *, extent: float = 0.5, speed: float = 3.0,
                   acceleration: float = 30.0):
    """``n_samples`` random states away from singularities, each (n_samples, 3): psi, dpsi, ddpsi.

    Postures uniform in [-extent, extent]^3 rad, those ``model.check_posture`` would refuse (near a
    singularity or out of reach) drawn again; rates in [-speed, speed] rad/s, accelerations in
    [-acceleration, acceleration] rad/s^2.
    """
    from .model import check_measures
    from .errors import SingularPostureError
    psi = np.zeros((0, 3))
    for _ in range(100):
        cand = rng.uniform(-extent, extent, (2 * n_samples, 3))
        serial, A, euler = model.np.call("singularity", cand)
        ok = np.ones(len(cand), bool)
        for k in range(len(cand)):
            try:
                check_measures(cand[k:k + 1], serial[k:k + 1], A[k:k + 1], euler[k:k + 1])
            except SingularPostureError:
                ok[k] = False
        psi = np.concatenate([psi, cand[ok]])
        if len(psi) >= n_samples:
            break
    else:
        raise InputError(f"extent = {extent:g} rad: fewer than {n_samples} regular postures found in "
                         f"{100 * 2 * n_samples} draws (choose a smaller extent)")
    psi = psi[:n_samples]
    return psi, rng.uniform(-speed, speed, psi.shape), rng.uniform(-acceleration, acceleration, psi.shape)


def base_parameters(model, n_samples: int = 200, seed: int = 0, *, extent: float = 0.5, speed: float = 3.0,
                    acceleration: float = 30.0, rank_tol: float = RANK_TOL,
                    zero_tol: float = ZERO_TOL) -> BaseParameters:
    """The base parameters of ``model``'s geometry from ``n_samples`` random regular states.

    Parameters
    ----------
    model : ShoulderModel
        Its geometry (``model.parameters``) fixes Y; pi does not matter.
    n_samples : int
        States stacked (3 n_samples rows; at least N_INERTIAL rows).
    seed : int
        Of the random states (:func:`regular_states` with ``extent``, ``speed``, ``acceleration``).
    rank_tol, zero_tol
        See :data:`RANK_TOL` and :data:`ZERO_TOL`.

    Returns
    -------
    BaseParameters
    """
    if n_samples * 3 < N_INERTIAL:
        raise InputError(f"n_samples = {n_samples}: must be >= {-(-N_INERTIAL // 3)} (3 n_samples rows for "
                         f"{N_INERTIAL} parameters)")
    rng = np.random.default_rng(seed)
    psi, dpsi, ddpsi = regular_states(model, n_samples, rng, extent=extent, speed=speed, acceleration=acceleration)
    W = regressor(model, psi, dpsi, ddpsi).reshape(-1, N_INERTIAL)
    norms = np.linalg.norm(W, axis=0)
    zero = norms <= zero_tol * norms.max()
    s = np.where(zero, 1.0, norms)
    Ws = np.where(zero, 0.0, W / s)                 # unit columns (parameters of very different units)
    Q = np.zeros((W.shape[0], 0))
    diagonal = np.zeros(N_INERTIAL)
    independent = []
    for k in range(N_INERTIAL):
        if zero[k]:
            continue
        r = Ws[:, k].copy()
        for _ in range(2):                          # twice is enough (Kahan, Parlett)
            r -= Q @ (Q.T @ r)
        diagonal[k] = np.linalg.norm(r)
        if diagonal[k] > rank_tol:
            independent.append(k)
            Q = np.column_stack([Q, r / diagonal[k]])
    ind = np.array(independent, int)
    dep = np.setdiff1d(np.arange(N_INERTIAL), ind)
    Kd_scaled = np.linalg.lstsq(Ws[:, ind], Ws[:, dep], rcond=None)[0]
    K_d = Kd_scaled * s[dep][None, :] / s[ind][:, None]      # back to the unscaled columns
    names = parameter_names()[INERTIAL.start:]
    return BaseParameters(ind, dep, K_d, [names[k] for k in ind], diagonal)

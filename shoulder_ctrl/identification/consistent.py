"""The physically consistent parameter set closest to a weighted least-squares estimate: a semidefinite programme.

A rigid body's parameters (m, h = m c, I_O about O) are those of a real, positive mass distribution
exactly when its pseudo-inertia (Wensing, Kim & Slotine 2017)::

    J = [[Sigma, h], [h^T, m]],     Sigma = tr(I_O) / 2 * 1 - I_O   (= integral of x x^T dm)

is positive semi-definite: then m >= 0, the inertia about the mass centre is positive semi-definite and
its principal moments obey the triangle inequality. Here every body (three frame links, three connecting
links, and the platform carrying the payload: the two move as one, so only their sum is identifiable
and the result puts it on the platform) gets J = T (J~) T with T = sqrt(m0) diag(L0, L0, L0, 1) from its
nominal mass m0 and radius of gyration L0 = sqrt(tr Sigma0 / m0), and J~ >= ``margin`` x identity (strict:
the identified file then loads, which refuses an inertia that is not positive definite). Each joint's
reflected rotor inertia, viscous and Coulomb friction are >= 0.

The objective, in chi-square units of the weighted data (weights 1 / sigma_j)::

    || Y_w B pi - y_w ||^2  +  prior * ( sum_b ||J~_b - J~_b,0||_F^2 + sum_j ((x_j - x_j,0) / s_j)^2 )

with B the map pi -> beta of the base parameters: a deviation of the size of a body's nominal values
costs as much as ``1 / prior`` unit of misfit, so identified directions follow the data and unidentified
ones keep the nominal values (a Gaussian prior of one nominal size). Solved by Clarabel through cvxpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import SolverError
from ..parametric import BODIES

#: J~ >= MARGIN * identity (relative to each body's nominal size)
MARGIN = 1e-4
#: weight of the prior (module docstring)
PRIOR = 1.0
#: bodies whose pseudo-inertias are variables (the payload is folded into the platform)
N_BODIES = len(BODIES) - 1


@dataclass(frozen=True)
class ConsistentSet:
    """The SDP's answer.

    Attributes
    ----------
    pi : ndarray (89,)
        The standard parameters (payload zeros).
    status : str
        cvxpy's status.
    success : bool
    min_eigenvalues : ndarray (7,)
        Smallest eigenvalue of each body's scaled pseudo-inertia J~ (>= margin when consistent).
    misfit : float
        The data term (chi-square units).
    """

    pi: np.ndarray
    status: str
    success: bool
    min_eigenvalues: np.ndarray
    misfit: float

    def summary(self) -> dict:
        """JSON-able."""
        return {"computed": True, "success": self.success, "status": self.status, "misfit_chi2": self.misfit,
                "bodies": list(BODIES[:N_BODIES]), "min_scaled_pseudo_inertia_eigenvalue": self.min_eigenvalues,
                "margin": MARGIN, "prior": PRIOR}


def pseudo_inertia(q) -> np.ndarray:
    """J (4, 4) of one body's 10 parameters (m, h, I_O: xx, yy, zz, xy, xz, yz)."""
    q = np.asarray(q, float)
    I = np.array([[q[4], q[7], q[8]], [q[7], q[5], q[9]], [q[8], q[9], q[6]]])
    S = 0.5 * np.trace(I) * np.eye(3) - I
    J = np.zeros((4, 4))
    J[:3, :3], J[:3, 3], J[3, :3], J[3, 3] = S, q[1:4], q[1:4], q[0]
    return J


def body_of_pseudo_inertia(J) -> list:
    """The 10 parameters of J (cvxpy expressions or numbers): m, h, I_O = tr(Sigma) 1 - Sigma."""
    S = J[0:3, 0:3]
    tr = S[0, 0] + S[1, 1] + S[2, 2]
    return [J[3, 3], J[0, 3], J[1, 3], J[2, 3], tr - S[0, 0], tr - S[1, 1], tr - S[2, 2], -S[0, 1], -S[0, 2], -S[1, 2]]


def _body_scale(q) -> np.ndarray:
    """T of the module docstring for nominal parameters q (10,)."""
    m = max(float(q[0]), 1e-9)
    J = pseudo_inertia(q)
    L = np.sqrt(max(np.trace(J[:3, :3]) / m, 1e-12))
    return np.sqrt(m) * np.diag([L, L, L, 1.0])


def consistent_parameters(model, bp, Yw, yw, *, margin: float = MARGIN, prior: float = PRIOR,
                          max_condition: float = 1e4) -> ConsistentSet:
    """Solve the SDP of the module docstring.

    Parameters
    ----------
    model : ShoulderModel
        The nominal model (its parameters are the prior's centre and set the scales).
    bp : BaseParameters
    Yw : ndarray (n, r)
        Weighted base regressor rows.
    yw : ndarray (n,)
        Weighted torques.
    """
    import cvxpy as cp
    from ..regressor import inertial_parameters
    pi0 = np.array(inertial_parameters(model), float)
    pi0[60:70] += pi0[70:80]          # the payload onto the platform (same frame, same motion)
    pi0[70:80] = 0.0
    npi = pi0.size
    r = bp.rank
    B = np.zeros((r, npi))
    B[np.arange(r), bp.independent] = 1.0
    B[:, bp.dependent] += bp.K_d
    # the data term through a QR of Y_w: ||Y_w beta - y_w||^2 = ||R beta - Q^T y_w||^2 + const
    Q, R = np.linalg.qr(Yw)
    qy = Q.T @ yw
    const = float(yw @ yw - qy @ qy)
    Js, parts, cons, reg = [], [], [], []
    for k in range(N_BODIES):
        q0 = pi0[10 * k:10 * k + 10]
        T = _body_scale(q0)
        Jt = cp.Variable((4, 4), symmetric=True, name=f"J_{BODIES[k]}")
        Ti = np.linalg.inv(T)
        Jt0 = Ti @ pseudo_inertia(q0) @ Ti
        cons.append(Jt - margin * np.eye(4) >> 0)
        J = T @ Jt @ T
        parts += body_of_pseudo_inertia(J)
        reg.append(cp.sum_squares(Jt - Jt0))
        Js.append(Jt)
    parts += [0.0] * 10               # the payload
    act = model.mechanism.actuators
    tau_scale = float(np.max(act.max_torque))
    x0 = pi0[80:89]
    s = np.maximum(np.abs(x0), np.concatenate([np.full(3, max(np.abs(pi0[:70]).max() * 1e-2, 1e-9)),
                                               np.full(6, 1e-2 * tau_scale)]))
    xt = cp.Variable(9, name="joints")
    cons.append(xt >= 0)
    reg.append(cp.sum_squares(xt - x0 / s))
    pi = cp.hstack(parts[:80] + [xt[j] * s[j] for j in range(9)])
    misfit = cp.sum_squares(R @ (B @ pi) - qy)
    problem = cp.Problem(cp.Minimize(misfit + prior * cp.sum(cp.hstack(reg))), cons)
    try:
        problem.solve(solver=cp.CLARABEL)
    except cp.SolverError as exc:
        raise SolverError(f"the physically consistent projection (Clarabel): {str(exc)[:200]}") from None
    except BaseException as exc:        # Clarabel's Rust panic (pyo3's PanicException) is no Exception
        if type(exc).__name__ != "PanicException":
            raise
        raise SolverError(f"the physically consistent projection (Clarabel) failed: {str(exc)[:120]}") from None
    status = str(problem.status)
    if pi.value is None:
        return ConsistentSet(pi0, status, False, np.full(N_BODIES, np.nan), np.nan)
    value = np.asarray(pi.value, float).reshape(npi)
    mins = np.array([np.linalg.eigvalsh(0.5 * (J.value + J.value.T)).min() for J in Js])
    ok = status in ("optimal", "optimal_inaccurate") and bool(np.all(mins >= 0.5 * margin))
    return ConsistentSet(value, status, ok, mins, float(misfit.value) + const)

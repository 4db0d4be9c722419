"""Orientation geometry on numpy arrays: ZYX rotation matrices, the geodesic angle, angle wrapping.

Used by the sensors (wrapping encoder readings), the result (joint errors) and the metrics
(orientation errors). Angles in rad; ``psi`` = (alpha, beta, gamma), ZYX Euler angles.
"""

from __future__ import annotations

import numpy as np

#: names of the components of psi, in order (column suffixes of the time series)
AXES = ("alpha", "beta", "gamma")


def _wrap(x):
    return np.angle(np.exp(1j * np.asarray(x, float)))


def rotation_zyx_np(psi: np.ndarray) -> np.ndarray:
    """R = Rz(alpha) Ry(beta) Rx(gamma) for psi of shape (N, 3); returns (N, 3, 3)."""
    psi = np.atleast_2d(psi)
    a, b, g = psi[:, 0], psi[:, 1], psi[:, 2]
    ca_, sa, cb, sb, cg, sg = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(g), np.sin(g)
    R = np.empty((len(psi), 3, 3))
    R[:, 0] = np.stack([ca_ * cb, ca_ * sb * sg - sa * cg, ca_ * sb * cg + sa * sg], 1)
    R[:, 1] = np.stack([sa * cb, sa * sb * sg + ca_ * cg, sa * sb * cg - ca_ * sg], 1)
    R[:, 2] = np.stack([-sb, cb * sg, cb * cg], 1)
    return R


def geodesic_angle(psi_a: np.ndarray, psi_b: np.ndarray) -> np.ndarray:
    """Angle of the rotation R(psi_a)^T R(psi_b), (N,) rad in [0, pi] (robust near 0 and pi)."""
    E = np.einsum("nji,njk->nik", rotation_zyx_np(psi_a), rotation_zyx_np(psi_b))
    c = 0.5 * (np.trace(E, axis1=1, axis2=2) - 1.0)
    v = np.stack([E[:, 2, 1] - E[:, 1, 2], E[:, 0, 2] - E[:, 2, 0], E[:, 1, 0] - E[:, 0, 1]], 1)
    s = 0.5 * np.linalg.norm(v, axis=1)
    return np.arctan2(s, c)

"""Geometry of the workspace analysis: tilt-and-torsion rotations and their Haar measure, the ZYX chart,
the closed-form inverse condition number, the cones' intersection and distances between great-circle arcs.

Vectors in the batched kernels are *component-first*, arrays of shape (3, N) (``a[0]`` is every x
component), so each operation runs on whole length-N rows; rotations are (N, 3, 3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .. import kinematics as kin
from ..batch import BatchFunction


# ----------------------------------------------------------------------------- rotations and measure
def tilt_frame(axis) -> np.ndarray:
    """(e1, e2, k) as rows, shape (3, 3): k = unit(axis), e1 the fixed x axis projected off k (y if x
    is within 1e-6 of k), e2 = k x e1 (tilt direction 0 is e1, pi/2 is e2)."""
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    ref = np.array([1.0, 0.0, 0.0]) if np.linalg.norm(np.cross(k, [1.0, 0.0, 0.0])) > 1e-6 else np.array([0.0, 1.0, 0.0])
    e1 = ref - (ref @ k) * k
    e1 /= np.linalg.norm(e1)
    return np.array([e1, np.cross(k, e1), k])


def axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotations about unit axes (N, 3) by angles (N,), Rodrigues' formula: (N, 3, 3)."""
    x, y, z = axis[:, 0], axis[:, 1], axis[:, 2]
    c, s = np.cos(angle), np.sin(angle)
    C = 1 - c
    return np.stack([np.stack([c + x * x * C, x * y * C - z * s, x * z * C + y * s], -1),
                     np.stack([y * x * C + z * s, c + y * y * C, y * z * C - x * s], -1),
                     np.stack([z * x * C - y * s, z * y * C + x * s, c + z * z * C], -1)], -2)


def tilt_torsion_rotation(tilt, direction, torsion, axis) -> np.ndarray:
    """R = Rot(k x d(direction), tilt) Rot(k, torsion), d = cos(direction) e1 + sin(direction) e2 (see
    :mod:`shoulder_ctrl.workspace`), shape (N, 3, 3).

    Parameters
    ----------
    tilt, direction, torsion : array_like, shape (N,) (broadcast)
        Tilt angle, tilt direction and torsion, rad.
    axis : array_like, shape (3,)
        The torsion axis k.
    """
    tilt, direction, torsion = np.broadcast_arrays(*(np.atleast_1d(np.asarray(a, float)) for a in
                                                     (tilt, direction, torsion)))
    e1, e2, k = tilt_frame(axis)
    d = np.cos(direction)[:, None] * e1 + np.sin(direction)[:, None] * e2
    lean = axis_angle(np.cross(k, d), tilt)
    turn = axis_angle(np.broadcast_to(k, d.shape), torsion)
    return lean @ turn


def tilt_torsion_angles(R, axis) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(tilt, direction, torsion) of rotations R (N, 3, 3), the inverse of :func:`tilt_torsion_rotation`,
    each (N,), rad: tilt in [0, pi], direction and torsion in (-pi, pi] (direction 0 at zero tilt)."""
    R = np.asarray(R, float).reshape(-1, 3, 3)
    e1, e2, k = tilt_frame(axis)
    kp = R @ k
    tilt = np.arctan2(np.linalg.norm(np.cross(k, kp), axis=1), kp @ k)
    direction = np.where(tilt > 0, np.arctan2(kp @ e2, kp @ e1), 0.0)
    d = np.cos(direction)[:, None] * e1 + np.sin(direction)[:, None] * e2
    lean = axis_angle(np.cross(k, d), tilt)
    m = (np.swapaxes(lean, 1, 2) @ R) @ e1               # Rot(k, torsion) e1
    return tilt, direction, np.arctan2(m @ e2, m @ e1)


def cone_measure(max_tilt: float, torsion_span: float) -> float:
    """Haar measure of the cone, 2 pi (1 - cos max_tilt) torsion_span (8 pi^2 for SO(3)); with a zero
    span, the slice's measure 2 pi (1 - cos max_tilt)."""
    return 2 * math.pi * (1 - math.cos(max_tilt)) * (torsion_span if torsion_span > 0 else 1.0)


@dataclass(frozen=True)
class ConeGrid:
    """Cell centres and exact Haar weights of the cone.

    Attributes
    ----------
    tilt : ndarray (nt,)
        Cell-centre tilt angles, rad; ``tilt_edges`` (nt + 1,) their edges.
    direction : ndarray (nd,)
        Cell-centre tilt directions, rad, in [0, 2 pi).
    torsion : ndarray (ns,)
        Cell-centre torsions, rad (one value for a single torsion).
    weights : ndarray (nt, nd, ns)
        (cos t_lo - cos t_hi) dphi ds per cell (ds = 1 for a single torsion): they sum to
        :func:`cone_measure`.
    """

    tilt: np.ndarray
    tilt_edges: np.ndarray
    direction: np.ndarray
    torsion: np.ndarray
    weights: np.ndarray


def cone_grid(max_tilt: float, torsion: tuple, resolution: int) -> ConeGrid:
    """The cone's grid: ``resolution`` tilt cells, 2 x that many directions and as many torsions."""
    edges = np.linspace(0.0, max_tilt, resolution + 1)
    tilt = 0.5 * (edges[1:] + edges[:-1])
    nd = 2 * resolution
    direction = (np.arange(nd) + 0.5) * (2 * np.pi / nd)
    lo, hi = torsion
    if hi > lo:
        s_edges = np.linspace(lo, hi, resolution + 1)
        tors, ds = 0.5 * (s_edges[1:] + s_edges[:-1]), (hi - lo) / resolution
    else:
        tors, ds = np.array([float(lo)]), 1.0
    w_t = np.cos(edges[:-1]) - np.cos(edges[1:])
    weights = w_t[:, None, None] * (2 * np.pi / nd) * ds * np.ones((1, nd, len(tors)))
    return ConeGrid(tilt, edges, direction, tors, weights)


# ----------------------------------------------------------------------------- the ZYX chart
def zyx_angles(R) -> np.ndarray:
    """ZYX Euler angles psi of rotations R = Rz(alpha) Ry(beta) Rx(gamma) (the inverse of
    :func:`~shoulder_ctrl.kinematics.rotation_zyx`, as ``paths._zyx_from_R``), shape (N, 3), rad."""
    R = np.asarray(R, float).reshape(-1, 3, 3)
    return np.stack([np.arctan2(R[:, 1, 0], R[:, 0, 0]),
                     np.arctan2(-R[:, 2, 0], np.hypot(R[:, 0, 0], R[:, 1, 0])),
                     np.arctan2(R[:, 2, 1], R[:, 2, 2])], axis=1)


_CHART: dict = {}


def chart(psi) -> tuple[np.ndarray, np.ndarray]:
    """(R, E) at postures psi (N, 3): :func:`~shoulder_ctrl.kinematics.rotation_zyx` and the Euler-rate
    matrix (omega = E dpsi, :func:`~shoulder_ctrl.kinematics.euler_rate_matrix`), each (N, 3, 3)."""
    fn = _CHART.get("fn")
    if fn is None:
        from ..codegen import compiled
        p = ca.SX.sym("psi", 3)
        f = ca.Function("workspace_chart", [p], [ca.reshape(kin.rotation_zyx(p), 9, 1),
                                                 ca.reshape(kin.euler_rate_matrix(p), 9, 1)], ["psi"], ["R", "E"])
        fn = _CHART["fn"] = BatchFunction(compiled(f))
    psi = np.ascontiguousarray(np.asarray(psi, float).reshape(-1, 3))
    R, E = fn(psi)                       # column-major 3 x 3 per row
    return R.reshape(-1, 3, 3).transpose(0, 2, 1), E.reshape(-1, 3, 3).transpose(0, 2, 1)


# ----------------------------------------------------------------------------- small matrices, batched
def _det3(a) -> np.ndarray:
    """Determinants of a (3, 3, N) stack, (N,)."""
    return (a[0, 0] * (a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1]) - a[0, 1] * (a[1, 0] * a[2, 2] - a[1, 2] * a[2, 0])
            + a[0, 2] * (a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0]))


def inverse_condition(J) -> np.ndarray:
    """sigma_min / sigma_max of each matrix of J (N, 3, 3), closed form, shape (N,) (NaN for a matrix
    that is not finite).

    The largest eigenvalue l_max of G = J^T J by the trigonometric method on G - tr(G)/3 I (no
    cancellation near isotropy: 1 for a scaled orthogonal matrix up to rounding); the other two have
    the sum tr G - l_max and the product det(J)^2 / l_max, which give sigma_mid, and
    sigma_min / sigma_max = |det J| / (l_max sigma_mid), accurate relative to det J near a singular
    matrix. Several times faster than a batched SVD.
    """
    J = np.asarray(J, float).reshape(-1, 3, 3)
    a = np.moveaxis(J, 0, -1)                                   # (3, 3, N)
    G = np.einsum("kin,kjn->ijn", a, a)
    q = (G[0, 0] + G[1, 1] + G[2, 2]) / 3
    B = G - q * np.eye(3)[:, :, None]
    p = np.sqrt(np.einsum("ijn,ijn->n", B, B) / 6)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(p > 0, _det3(B / np.where(p > 0, p, 1.0)) / 2, 0.0)
        lmax = q + 2 * p * np.cos(np.arccos(np.clip(r, -1.0, 1.0)) / 3)
        det = _det3(a)
        s = 3 * q - lmax
        prod = det * det / lmax
        lmid = 0.5 * (s + np.sqrt(np.maximum(s * s - 4 * prod, 0.0)))
        out = np.abs(det) / (lmax * np.sqrt(lmid))
    finite = np.isfinite(a).all(axis=(0, 1))
    return np.where(finite, np.where(np.isfinite(out), np.clip(out, 0.0, 1.0), 0.0), np.nan)


def euler_rate_inverse_product(K, E) -> np.ndarray:
    """K E^-1 for stacks K, E (N, 3, 3) (E^-1 by its adjugate; inf / NaN where E is singular), (N, 3, 3)."""
    c0, c1, c2 = (np.moveaxis(E[:, :, j], 0, -1) for j in range(3))      # columns, (3, N)
    rows = [np.cross(c1, c2, axis=0), np.cross(c2, c0, axis=0), np.cross(c0, c1, axis=0)]
    det = np.sum(c0 * rows[0], axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        Einv = np.stack(rows, axis=0) / det                                # (3, 3, N): Einv[k, j]
    k = np.moveaxis(K, 0, -1)                                              # (3, 3, N)
    return np.moveaxis(np.einsum("ikn,kjn->ijn", k, Einv), -1, 0)


# ----------------------------------------------------------------------------- cones and arcs (component-first)
def dot(a, b) -> np.ndarray:
    """Dot products of component-first vectors (3, ...), shape (...)."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross(a, b) -> np.ndarray:
    """Cross products of component-first vectors (3, ...), shape (3, ...)."""
    return np.stack([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def norm(a) -> np.ndarray:
    """Lengths of component-first vectors (3, ...), shape (...)."""
    return np.sqrt(dot(a, a))


def angle(p, q) -> np.ndarray:
    """Angles between component-first vectors (3, ...), rad, by atan2 (accurate near 0 and pi)."""
    return np.arctan2(norm(cross(p, q)), dot(p, q))


def cone_margin(U, V, alpha1, alpha2) -> np.ndarray:
    """Distance of c = angle(U, V) into [|alpha1 - alpha2|, min(alpha1 + alpha2, 2 pi - alpha1 - alpha2)], rad,
    signed: > 0 when the cone of half-angle alpha1 about U meets the cone of half-angle alpha2 about V
    transversally (two middle axes W), 0 when they touch, < 0 when they do not meet. (Over the first cone
    angle(W, V) spans [|c - alpha1|, min(c + alpha1, 2 pi - c - alpha1)].) U, V component-first (3, ...)."""
    c = angle(np.asarray(U, float), np.asarray(V, float))
    return np.minimum(c - np.abs(alpha1 - alpha2), np.minimum(alpha1 + alpha2, 2 * np.pi - alpha1 - alpha2) - c)


def point_arc_distance(p, a, b) -> np.ndarray:
    """Least angle from unit vectors p to the minor great-circle arcs a -> b (component-first (3, ...)), rad."""
    n = cross(a, b)
    h = dot(p, n) / norm(n)
    proj = p - h * n / norm(n)
    inside = (dot(cross(a, proj), n) >= 0) & (dot(cross(proj, b), n) >= 0)
    d_in = np.arctan2(np.abs(h), norm(proj))
    return np.where(inside, d_in, np.minimum(angle(p, a), angle(p, b)))


def arc_distance(a0, a1, b0, b1) -> np.ndarray:
    """Least angle between the minor great-circle arcs a0 -> a1 and b0 -> b1 (unit vectors, component-first
    (3, ...)), rad.

    0 where they cross; otherwise the least of the four endpoint-to-arc distances (points interior to
    both arcs at a stationary distance lie on the common perpendicular of the two great circles, where
    their distance is largest, so they are never the nearest pair).
    """
    nA, nB = cross(a0, a1), cross(b0, b1)
    x = cross(nA, nB)
    transversal = norm(x) > 1e-12 * norm(nA) * norm(nB)
    meet = np.zeros(transversal.shape, bool)
    for sx in (x, -x):
        on_a = (dot(cross(a0, sx), nA) >= 0) & (dot(cross(sx, a1), nA) >= 0)
        on_b = (dot(cross(b0, sx), nB) >= 0) & (dot(cross(sx, b1), nB) >= 0)
        meet |= on_a & on_b
    d = np.minimum(np.minimum(point_arc_distance(a0, b0, b1), point_arc_distance(a1, b0, b1)),
                   np.minimum(point_arc_distance(b0, a0, a1), point_arc_distance(b1, a0, a1)))
    return np.where(transversal & meet, 0.0, d)


def link_arcs(mech, R, theta) -> list[tuple[tuple, tuple]]:
    """Each limb's links as arcs, component-first (3, N): [((U_i, W_i), (W_i, V_i)) for each limb], W_i the
    rotation of W_i0 about U_i by theta_i (the definition of theta_i), V_i = R V_i0."""
    W0 = kin.initial_middle_axes(mech)
    out = []
    for i in range(3):
        U = np.asarray(mech.base_axes[i], float)
        w0 = W0[i]
        c, s = np.cos(theta[:, i]), np.sin(theta[:, i])
        W = w0[:, None] * c + np.cross(U, w0)[:, None] * s + ((U @ w0) * U)[:, None] * (1 - c)
        V = np.moveaxis(R @ np.asarray(mech.platform_axes[i], float), 0, -1)
        out.append(((np.broadcast_to(U[:, None], W.shape), W), (W, V)))
    return out


def link_angle(mech, R, theta) -> np.ndarray:
    """Least angle between links of different limbs at rotations R (N, 3, 3) and joint angles theta (N, 3), rad."""
    arcs = link_arcs(mech, R, theta)
    best = np.full(len(R), np.inf)
    for i in range(3):
        for j in range(i + 1, 3):
            for a in arcs[i]:
                for b in arcs[j]:
                    best = np.minimum(best, arc_distance(a[0], a[1], b[0], b[1]))
    return best

"""Kinematics of the spherical 3-RRR shoulder as CasADi expressions.

The functions here build symbolic expressions (they accept CasADi ``SX``/``MX`` or plain
numbers); :mod:`shoulder_ctrl.model` turns them into ``casadi.Function`` objects once.

Notation: ``psi = (alpha, beta, gamma)`` are the ZYX Euler angles of the platform,
``R = Rz(alpha) Ry(beta) Rx(gamma)``; ``theta`` are the actuated joint angles.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .mechanism import Mechanism


def rotation_zyx(psi) -> ca.SX:
    """R = Rz(alpha) Ry(beta) Rx(gamma), shape (3, 3), for psi = (alpha, beta, gamma) in rad."""
    a, b, g = psi[0], psi[1], psi[2]
    ca_, sa, cb, sb, cg, sg = ca.cos(a), ca.sin(a), ca.cos(b), ca.sin(b), ca.cos(g), ca.sin(g)
    return ca.vertcat(
        ca.horzcat(ca_ * cb, ca_ * sb * sg - sa * cg, ca_ * sb * cg + sa * sg),
        ca.horzcat(sa * cb, sa * sb * sg + ca_ * cg, sa * sb * cg - ca_ * sg),
        ca.horzcat(-sb, cb * sg, cb * cg),
    )


def euler_rate_matrix(psi) -> ca.SX:
    """E(psi) with omega = E(psi) dpsi (omega in the fixed frame), shape (3, 3).

    omega = dalpha Z + dbeta Rz(alpha) Y + dgamma Rz(alpha) Ry(beta) X.
    """
    a, b = psi[0], psi[1]
    return ca.horzcat(
        ca.vertcat(0, 0, 1),
        ca.vertcat(-ca.sin(a), ca.cos(a), 0),
        ca.vertcat(ca.cos(a) * ca.cos(b), ca.sin(a) * ca.cos(b), -ca.sin(b)),
    )


def _row(A, i):
    """Row i of a (3, 3) array of axes as a CasADi column: numbers as DM, symbols (SX/MX) as they are."""
    if isinstance(A, (ca.SX, ca.MX)):
        return A[i, :].T
    return ca.DM(A[i])


def _mode(mech, i):
    m = mech.working_mode[i]
    return m if isinstance(m, (ca.SX, ca.MX)) else float(m)


def _alphas(mech, i):
    """(alpha1_i, alpha2_i), or None for the orthogonal closed forms (link_angles None)."""
    la = getattr(mech, "link_angles", None)
    if la is None:
        return None
    return la[i, 0], la[i, 1]


def middle_axis(U, V, mode, alphas=None):
    """The unit middle axis W of a limb with base axis U and platform axis V (CasADi columns).

    W is where the cone of half-angle alpha1 about U meets the cone of half-angle alpha2 about V, on
    the side ``sign(W . (U x V)) = mode``: W = a U + b V + c (U x V), a and b from W . U = cos alpha1 and
    W . V = cos alpha2, c = mode sqrt((1 - a cos alpha1 - b cos alpha2) / |U x V|^2). Where the cones do not
    meet (V out of the limb's reach) W is NaN, and so is everything computed from it (``check_posture``
    refuses such a posture as out of reach).
    ``alphas = None``: both 90 deg, W = mode unit(U x V).
    """
    n = mode * ca.cross(U, V)
    if alphas is None:
        return n / ca.norm_2(n)
    c1, c2 = ca.cos(alphas[0]), ca.cos(alphas[1])
    k = ca.dot(U, V)
    uv = ca.cross(U, V)
    s2 = ca.dot(uv, uv)                        # 1 - k^2, accurate near parallel axes
    a = (c1 - k * c2) / s2
    b = (c2 - k * c1) / s2
    c = mode * ca.sqrt((1 - a * c1 - b * c2) / s2)
    return a * U + b * V + c * uv


def limb_axes(mech: Mechanism, R):
    """Axes of every limb at platform rotation R.

    ``mech`` is a :class:`Mechanism` or any object with its geometry attributes (``base_axes``,
    ``platform_axes``, ``working_mode``, ``link_angles``), numbers or CasADi symbols.

    Returns
    -------
    list of (U_i, V_i, n_i)
        U_i the base axis, V_i = R V_i0 the platform axis, and n_i the *unnormalised* middle axis:
        n_i = |U_i x V_i| W_i (|n_i| = sin of the angle between U_i and V_i); for 90 deg link angles
        n_i = m_i (U_i x V_i).
    """
    out = []
    for i in range(3):
        U = _row(mech.base_axes, i)
        V = ca.mtimes(R, _row(mech.platform_axes, i))
        al = _alphas(mech, i)
        if al is None:
            n = _mode(mech, i) * ca.cross(U, V)
        else:
            n = ca.norm_2(ca.cross(U, V)) * middle_axis(U, V, _mode(mech, i), al)
        out.append((U, V, n))
    return out


def limb_middle_axes(mech: Mechanism, R):
    """[(U_i, V_i, W_i)] at platform rotation R, W_i the unit middle axis (see :func:`middle_axis`)."""
    out = []
    for i in range(3):
        U = _row(mech.base_axes, i)
        V = ca.mtimes(R, _row(mech.platform_axes, i))
        out.append((U, V, middle_axis(U, V, _mode(mech, i), _alphas(mech, i))))
    return out


def initial_middle_axes(mech: Mechanism) -> np.ndarray:
    """W_i0, the middle axes in the initial posture (R = I), shape (3, 3) (rows)."""
    W0 = np.empty((3, 3))
    for i in range(3):
        if mech.link_angles is None:
            n = mech.working_mode[i] * np.cross(mech.base_axes[i], mech.platform_axes[i])
            W0[i] = n / np.linalg.norm(n)
        else:
            W0[i] = np.asarray(middle_axis(ca.DM(mech.base_axes[i]), ca.DM(mech.platform_axes[i]),
                                           float(mech.working_mode[i]), tuple(mech.link_angles[i]))).ravel()
    return W0


def _initial_middle_axes_expr(mech):
    """W_i0 as CasADi columns (numbers for a Mechanism, expressions of symbolic geometry)."""
    if isinstance(mech, Mechanism):
        return [ca.DM(w) for w in initial_middle_axes(mech)]
    return [W for _, _, W in limb_middle_axes(mech, ca.DM.eye(3))]


def joint_angles(mech: Mechanism, psi) -> ca.SX:
    """Closed-form inverse kinematics: theta(psi), shape (3,), rad in (-pi, pi].

    theta_i is the rotation about U_i that carries W_i0 to W_i:
    theta_i = atan2(U_i . (W_i0 x W_i), W_i0 . W_i - (U_i . W_i0)(U_i . W_i)) (the components of W_i0 and
    W_i normal to U_i); for 90 deg link angles W_i is replaced by n_i (the positive |n_i| cancels).
    """
    R = rotation_zyx(psi)
    W0 = _initial_middle_axes_expr(mech)
    th = []
    if getattr(mech, "link_angles", None) is None:
        for i, (U, V, n) in enumerate(limb_axes(mech, R)):
            w0 = W0[i]
            th.append(ca.atan2(ca.dot(U, ca.cross(w0, n)), ca.dot(w0, n)))
        return ca.vertcat(*th)
    for i, (U, V, W) in enumerate(limb_middle_axes(mech, R)):
        w0 = W0[i]
        th.append(ca.atan2(ca.dot(U, ca.cross(w0, W)), ca.dot(w0, W) - ca.dot(U, w0) * ca.dot(U, W)))
    return ca.vertcat(*th)


def link_frames(U, V, W, orthogonal: bool):
    """(frame link, connecting link) body frames of one limb, each (3, 3) with the body axes as columns.

    Frame link (U, n(W - (W.U) U), U x that), connecting link (W, n(V - (V.W) W), W x that); with
    ``orthogonal`` (90 deg link angles) (U, W, U x W) and (W, V, W x V).
    """
    if orthogonal:
        return ca.horzcat(U, W, ca.cross(U, W)), ca.horzcat(W, V, ca.cross(W, V))
    e = W - ca.dot(W, U) * U
    e = e / ca.norm_2(e)
    f = V - ca.dot(V, W) * W
    f = f / ca.norm_2(f)
    return ca.horzcat(U, e, ca.cross(U, e)), ca.horzcat(W, f, ca.cross(W, f))


def body_frames(mech: Mechanism, psi):
    """Rotation matrices of every moving body, each shape (3, 3) with the body axes as columns.

    Returns
    -------
    frame_links : list of 3
        (U_i, n(W_i - (W_i . U_i) U_i), U_i x that); (U_i, W_i, U_i x W_i) at 90 deg
    connecting_links : list of 3
        (W_i, n(V_i - (V_i . W_i) W_i), W_i x that); (W_i, V_i, W_i x V_i) at 90 deg
    platform : SX (3, 3)
        R
    """
    R = rotation_zyx(psi)
    frames, conns = [], []
    orthogonal = getattr(mech, "link_angles", None) is None
    for U, V, W in limb_middle_axes(mech, R):
        fr, co = link_frames(U, V, W, orthogonal)
        frames.append(fr)
        conns.append(co)
    return frames, conns, R


def singularity_measures(mech: Mechanism, psi):
    """Distances to the singularities at posture psi.

    Returns
    -------
    serial : SX (3,)
        |U_i . (W_i x V_i)| / (sin alpha1_i sin alpha2_i): the sine of the angle between the planes
        (U_i, W_i) and (W_i, V_i), 0 at a serial (limb) singularity (U_i, W_i, V_i coplanar); for 90 deg
        link angles it is |U_i x V_i|, the sine of the angle between U_i and V_i.
    A : SX (3, 3)
        Row i is the unit vector along W_i x V_i: the map A omega = B dtheta from platform angular
        velocity omega to actuated rates, B = diag((U_i x W_i) . V_i / |W_i x V_i|). A loses rank at a
        parallel singularity; its inverse condition number is the parallel measure (1 at the home
        posture of the orthogonal design).
    euler : SX scalar
        |cos beta|; 0 at the representation singularity of the ZYX angles (not a singularity of
        the mechanism).
    """
    R = rotation_zyx(psi)
    serial, rows = [], []
    if getattr(mech, "link_angles", None) is None:
        for U, V, n in limb_axes(mech, R):
            s = ca.norm_2(n)
            serial.append(s)
            rows.append(ca.cross(n / s, V).T)
    else:
        for i, (U, V, W) in enumerate(limb_middle_axes(mech, R)):
            a1, a2 = _alphas(mech, i)
            wv = ca.cross(W, V)
            serial.append(ca.fabs(ca.dot(U, wv)) / (ca.sin(a1) * ca.sin(a2)))
            rows.append((wv / ca.norm_2(wv)).T)
    A = ca.vertcat(*rows)
    return ca.vertcat(*serial), A, ca.fabs(ca.cos(psi[1]))

"""The symmetric design family: design variables -> axes, link angles, the arcs' mass model and the
parameter vector p of :mod:`shoulder_ctrl.parametric` (batched over a population), and the plain
:class:`~shoulder_ctrl.mechanism.Mechanism` of one design.

Geometry (every angle in rad). With k the family's symmetry axis, e1 a unit vector normal to k and
e2 = k x e1, limb i (i = 0, 1, 2, phi_i = 2 pi i / 3) has

* U_i = cos(base_cone) k + sin(base_cone) (cos(phi_i) e1 + sin(phi_i) e2),
* V_i0 = cos(platform_cone) k + sin(platform_cone) (cos(phi_i + twist) e1 + sin(phi_i + twist) e2),
* link angles (alpha1, alpha2) for every limb, the working mode given.

The paper's orthogonal shoulder (U_i = X, Y, Z; V_i0 = z, x, y) is the member k = (1, 1, 1)/sqrt 3,
e1 along X projected off k, base_cone = platform_cone = arccos(1/sqrt 3), twist = -2 pi / 3,
alpha1 = alpha2 = pi/2.

Mass model (:func:`arc_parameters`): each link is a thin circular arc of linear density rho (kg/m,
the section area times the material's density) on the sphere of its radius r about O, lying in the
plane of its body frame's first two axes (docs/model.md): the frame link from U_i to W_i (angle
alpha1, radius ``frame_radius``), the connecting link from W_i to V_i (alpha2, ``connecting_radius``).
The arc r (cos s, sin s, 0), s in [0, a], has mass rho r a, first moment rho r^2 (sin a, 1 - cos a, 0)
and second moment S = rho r^3 [[a/2 + sin 2a / 4, sin^2 a / 2, 0], [., a/2 - sin 2a / 4, 0], [0, 0, 0]],
inertia about O tr(S) I - S. The platform and the payload are the template's (fixed).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..mechanism import Mechanism, RigidBody
from ..parametric import N_GEOMETRY, N_PARAMETERS, body_parameters

#: the design variables, in order, with their units
VARIABLES = ("alpha1", "alpha2", "base_cone", "platform_cone", "twist", "frame_radius", "connecting_radius",
             "linear_density")
UNITS = {"alpha1": "rad", "alpha2": "rad", "base_cone": "rad", "platform_cone": "rad", "twist": "rad",
         "frame_radius": "m", "connecting_radius": "m", "linear_density": "kg/m"}
#: the paper's cone angle arccos(1/sqrt 3), rad
ORTHOGONAL_CONE = float(np.arccos(1 / np.sqrt(3)))


def arc_parameters(angle, radius, density) -> np.ndarray:
    """(m, m c, I_O: xx, yy, zz, xy, xz, yz) of thin arcs r (cos s, sin s, 0), s in [0, angle], in the
    arc's frame (module docstring), shape (N, 10).

    Parameters
    ----------
    angle, radius, density : array_like, shape (N,) (broadcast)
        Arc angle (rad), radius (m) and linear density (kg/m).
    """
    a, r, rho = np.broadcast_arrays(*(np.atleast_1d(np.asarray(v, float)) for v in (angle, radius, density)))
    m = rho * r * a
    k = rho * r ** 2
    s3 = rho * r ** 3
    sxx = s3 * (a / 2 + np.sin(2 * a) / 4)
    syy = s3 * (a / 2 - np.sin(2 * a) / 4)
    sxy = s3 * np.sin(a) ** 2 / 2
    z = np.zeros_like(a)
    return np.stack([m, k * np.sin(a), k * (1 - np.cos(a)), z, syy, sxx, sxx + syy, -sxy, z, z], axis=1)


def arc_body(name: str, angle: float, radius: float, density: float) -> RigidBody:
    """The arc of :func:`arc_parameters` as a :class:`RigidBody` (inertia about its mass centre)."""
    q = arc_parameters(angle, radius, density)[0]
    m, c = q[0], q[1:4] / q[0]
    I_o = np.array([[q[4], q[7], q[8]], [q[7], q[5], q[9]], [q[8], q[9], q[6]]])
    return RigidBody(name, m, c, I_o - m * (c @ c * np.eye(3) - np.outer(c, c)))


def symmetric_axes(base_cone, platform_cone, twist, axis, reference) -> tuple[np.ndarray, np.ndarray]:
    """(U, V0) of symmetric designs, each (N, 3, 3) with limb i's axis in row i (module docstring).

    Parameters
    ----------
    base_cone, platform_cone, twist : array_like, shape (N,)
        rad.
    axis, reference : array_like, shape (3,)
        k and e1 (unit, normal to each other).
    """
    bc, pc, tw = np.broadcast_arrays(*(np.atleast_1d(np.asarray(v, float)) for v in (base_cone, platform_cone, twist)))
    k, e1 = np.asarray(axis, float), np.asarray(reference, float)
    e2 = np.cross(k, e1)
    phi = 2 * np.pi * np.arange(3) / 3

    def cone(beta, az):                      # (N, 3 limbs, 3 components)
        return (np.cos(beta)[:, None, None] * k + np.sin(beta)[:, None, None]
                * (np.cos(az)[:, :, None] * e1 + np.sin(az)[:, :, None] * e2))
    return cone(bc, np.broadcast_to(phi, (len(bc), 3))), cone(pc, phi[None, :] + tw[:, None])


def middle_axes(U, V, mode, alpha1, alpha2) -> np.ndarray:
    """Unit middle axes W where the cones (alpha1 about U, alpha2 about V) meet on the side of ``mode``,
    numpy (the formula of :func:`~shoulder_ctrl.kinematics.middle_axis`), shape like U (..., 3); NaN where
    they do not meet."""
    c1, c2 = np.cos(alpha1)[..., None], np.cos(alpha2)[..., None]
    k = np.sum(U * V, axis=-1, keepdims=True)
    uv = np.cross(U, V)
    s2 = np.sum(uv * uv, axis=-1, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        a = (c1 - k * c2) / s2
        b = (c2 - k * c1) / s2
        c = np.asarray(mode, float)[..., None] * np.sqrt((1 - a * c1 - b * c2) / s2)
    return a * U + b * V + c * uv


@dataclass(frozen=True)
class DesignFamily:
    """What every design family shares (:class:`Family`, the symmetric one, and
    :class:`~.free_family.FreeFamily`): the template, the reference directions, which variables of the
    family's ``names`` are free and their bounds; the parameter tail fixed for every design (platform,
    payload, the drives' reflected inertia and friction). See the subclasses for the attributes."""

    template: Mechanism
    axis: np.ndarray
    reference: np.ndarray
    working_mode: np.ndarray
    values: dict
    free: tuple
    lower: np.ndarray
    upper: np.ndarray
    _fixed_pi: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        t = self.template
        act = t.actuators
        tail = np.concatenate([body_parameters(t.platform), body_parameters(t.payload), act.reflected_inertia,
                               act.viscous_friction, act.coulomb_friction])
        object.__setattr__(self, "_fixed_pi", tail)

    @property
    def n_free(self) -> int:
        """Number of free variables."""
        return len(self.free)

    def full(self, X) -> np.ndarray:
        """Every variable of designs X (N, n_free) (free ones from X, the others fixed), (N, len(names))."""
        X = np.atleast_2d(np.asarray(X, float))
        names = list(self.names)
        out = np.tile([self.values[v] for v in names], (len(X), 1))
        for j, name in enumerate(self.free):
            out[:, names.index(name)] = X[:, j]
        return out


@dataclass(frozen=True)
class Family(DesignFamily):
    """The symmetric designs of a template mechanism: which variables are free and their bounds.

    Attributes
    ----------
    template : Mechanism
        Gives the platform, payload, gravity, actuators and name (fixed for every design).
    axis, reference : ndarray (3,)
        k and e1 (module docstring).
    working_mode : ndarray (3,)
        +-1 per limb.
    values : dict
        name -> value (SI) of every variable of :data:`VARIABLES` (the fixed ones used as they are; a
        free one's entry is its bounds' middle).
    free : tuple of str
        The optimised variables, in :data:`VARIABLES` order.
    lower, upper : ndarray (n_free,)
        Their bounds.
    """

    names = VARIABLES
    units = UNITS
    kind = "symmetric"

    def axes(self, X) -> tuple[np.ndarray, np.ndarray]:
        """(U, V0), each (N, 3, 3), of designs X (N, n_free)."""
        v = self.full(X)
        return symmetric_axes(v[:, 2], v[:, 3], v[:, 4], self.axis, self.reference)

    def link_angles(self, X) -> tuple[np.ndarray, np.ndarray]:
        """(alpha1, alpha2), each (N, 3) rad (limb i in column i), of designs X (N, n_free)."""
        v = self.full(X)
        return np.repeat(v[:, 0:1], 3, axis=1), np.repeat(v[:, 1:2], 3, axis=1)

    def member_values(self, members: dict) -> dict:
        """The variables of the symmetric design ``members`` (:func:`family_members`' dict): that dict."""
        return dict(members)

    def parameters(self, X) -> np.ndarray:
        """p of designs X (N, n_free), shape (N, N_PARAMETERS) (:mod:`shoulder_ctrl.parametric`'s layout)."""
        v = self.full(X)
        n = len(v)
        U, V0 = symmetric_axes(v[:, 2], v[:, 3], v[:, 4], self.axis, self.reference)
        t = self.template
        frame = arc_parameters(v[:, 0], v[:, 5], v[:, 7])
        conn = arc_parameters(v[:, 1], v[:, 6], v[:, 7])
        P = np.empty((n, N_PARAMETERS))
        P[:, 0:9], P[:, 9:18] = U.reshape(n, 9), V0.reshape(n, 9)
        P[:, 18:24] = np.tile(v[:, 0:2], (1, 3))
        P[:, 24:27] = self.working_mode
        P[:, 27:30] = t.gravity
        P[:, 30] = t.actuators.coulomb_smoothing
        g = N_GEOMETRY
        P[:, g:g + 30] = np.tile(frame, (1, 3))
        P[:, g + 30:g + 60] = np.tile(conn, (1, 3))
        P[:, g + 60:] = self._fixed_pi
        return P

    def link_mass(self, X) -> np.ndarray:
        """Mass of the six links of designs X, kg, (N,)."""
        v = self.full(X)
        return 3 * v[:, 7] * (v[:, 0] * v[:, 5] + v[:, 1] * v[:, 6])

    def fixed_mass(self) -> float:
        """Mass of the platform and the payload, kg."""
        t = self.template
        return float(t.platform.mass + (t.payload.mass if t.payload is not None else 0.0))

    def mechanism(self, x, name: str | None = None) -> Mechanism:
        """The plain :class:`Mechanism` of one design x (n_free,): arcs as rigid bodies, the template's rest."""
        v = self.full(x)[0]
        U, V0 = symmetric_axes(v[2], v[3], v[4], self.axis, self.reference)
        frame = arc_body("frame_link", v[0], v[5], v[7])
        conn = arc_body("connecting_link", v[1], v[6], v[7])
        return replace(self.template, base_axes=U[0], platform_axes=V0[0], working_mode=np.array(self.working_mode, float),
                       frame_links=(frame,) * 3, connecting_links=(conn,) * 3, name=name or self.template.name,
                       link_angles=np.tile(v[0:2], (3, 1)))


def family_frame(mech: Mechanism) -> tuple[np.ndarray, np.ndarray]:
    """(k, e1) of a template: k = unit(sum of its base axes) (z if they cancel), e1 its first base axis
    projected off k (x, else y, if that axis is along k)."""
    s = np.sum(np.asarray(mech.base_axes, float), axis=0)
    k = s / np.linalg.norm(s) if np.linalg.norm(s) > 1e-9 else np.array([0.0, 0.0, 1.0])
    for ref in (np.asarray(mech.base_axes[0], float), np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])):
        e = ref - (ref @ k) * k
        if np.linalg.norm(e) > 1e-6:
            return k, e / np.linalg.norm(e)
    raise AssertionError("unreachable")     # pragma: no cover


def family_members(mech: Mechanism, axis, reference) -> dict | None:
    """The geometric variables (base_cone, platform_cone, twist, alpha1, alpha2) of ``mech`` if it is a
    symmetric member of the family of (axis, reference), else None (to 1e-9)."""
    k, e1 = np.asarray(axis, float), np.asarray(reference, float)
    e2 = np.cross(k, e1)
    U, V0 = np.asarray(mech.base_axes, float), np.asarray(mech.platform_axes, float)
    bc, pc = np.arccos(np.clip(U[0] @ k, -1, 1)), np.arccos(np.clip(V0[0] @ k, -1, 1))
    az_u = np.arctan2(U[0] @ e2, U[0] @ e1)
    tw = float(np.angle(np.exp(1j * (np.arctan2(V0[0] @ e2, V0[0] @ e1) - az_u))))
    la = mech.link_angle_pairs
    if abs(az_u) > 1e-9 or not np.allclose(la, la[0], atol=1e-12):
        return None
    U2, V2 = symmetric_axes([bc], [pc], [tw], k, e1)
    if not (np.allclose(U2[0], U, atol=1e-9) and np.allclose(V2[0], V0, atol=1e-9)):
        return None
    return {"alpha1": float(la[0, 0]), "alpha2": float(la[0, 1]), "base_cone": float(bc), "platform_cone": float(pc),
            "twist": tw}

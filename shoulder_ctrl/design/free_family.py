"""The free-axes design family (``[design] family = "free"``): every limb's base axis U_i, platform axis
V_i0 and link angles (alpha1_i, alpha2_i) its own, the same interface as the symmetric
:class:`~.family.Family` (``full``, ``axes``, ``link_angles``, ``parameters``, ``link_mass``, ``mechanism``),
so the batched evaluator, the plain path, the study and the report take either.

Parametrisation (every angle in rad). The symmetric family's directions are the reference: with k, e1,
e2 = k x e1 and phi_i = 2 pi i / 3 as in :mod:`.family`, limb i's reference base direction is
d = cos(b) k + sin(b) r(phi_i) (b = ``base_cone``, r(phi) = cos(phi) e1 + sin(phi) e2), its meridian
direction m = -sin(b) k + cos(b) r(phi_i) (towards larger cone angles) and its sideways direction
t = -sin(phi_i) e1 + cos(phi_i) e2 (towards larger azimuths); (d, m, t) is orthonormal for every b and
phi (no pole). Then

    U_i = unit(d + tan(u_tilt_i) m + tan(u_turn_i) t),

and V_i0 the same about the platform's reference (``platform_cone``, azimuth phi_i + ``twist``) with
``v_tilt_i`` and ``v_turn_i``. The map is smooth and one to one for |tilt|, |turn| < pi/2 (the bounds keep
them within :data:`MAX_TILT`); tilt alone turns the axis along its meridian by exactly that angle (a cone
angle change of that limb), turn alone sideways by exactly that angle; all zero is the symmetric design of
the reference. The reference's ``base_cone``, ``platform_cone`` and ``twist`` are fixed numbers (default:
the problem's, when it is a symmetric member).

Mass model: limb i's frame link an arc of angle alpha1_i on the sphere of ``frame_radius``, its
connecting link one of alpha2_i on ``connecting_radius``, linear density ``linear_density``
(:func:`~.family.arc_parameters`, as the symmetric family builds them), the platform and payload the
template's. Working mode: the study's (per limb), as for the symmetric family.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..mechanism import Mechanism
from ..parametric import N_GEOMETRY, N_PARAMETERS
from .family import DesignFamily, arc_body, arc_parameters

#: per-limb variables (each gives three design variables ``<name>_1`` .. ``<name>_3``)
PER_LIMB = ("alpha1", "alpha2", "u_tilt", "u_turn", "v_tilt", "v_turn")
#: the reference's and the mass model's variables (one value for every limb; the reference ones fixed)
REFERENCE = ("base_cone", "platform_cone", "twist")
SHARED = ("frame_radius", "connecting_radius", "linear_density")
#: the design variables, in order: alpha1_1, alpha1_2, alpha1_3, alpha2_1, ..., v_turn_3, then the rest
FREE_VARIABLES = tuple(f"{n}_{i}" for n in PER_LIMB for i in (1, 2, 3)) + REFERENCE + SHARED
FREE_UNITS = {v: ("m" if "radius" in v else "kg/m" if v == "linear_density" else "rad") for v in FREE_VARIABLES}
#: |tilt| and |turn| bound, rad (below pi/2: the parametrisation's one-to-one range)
MAX_TILT = 1.4


def _frame(cone, azimuth, k, e1, e2):
    """(d, m, t), each (N, 3 limbs, 3), of cone angles (N,) and azimuths (N, 3)."""
    c, s = np.cos(cone)[:, None, None], np.sin(cone)[:, None, None]
    r = np.cos(azimuth)[..., None] * e1 + np.sin(azimuth)[..., None] * e2
    t = -np.sin(azimuth)[..., None] * e1 + np.cos(azimuth)[..., None] * e2
    return c * k + s * r, -s * k + c * r, t


def free_axes(v, axis, reference) -> tuple[np.ndarray, np.ndarray]:
    """(U, V0), each (N, 3, 3) with limb i's axis in row i, of full variable rows v (N, len(FREE_VARIABLES))
    (module docstring); ``axis``, ``reference``: k and e1 (3,)."""
    v = np.atleast_2d(np.asarray(v, float))
    k, e1 = np.asarray(axis, float), np.asarray(reference, float)
    e2 = np.cross(k, e1)
    col = {n: FREE_VARIABLES.index(n) for n in FREE_VARIABLES}
    per = lambda n: v[:, col[f"{n}_1"]:col[f"{n}_1"] + 3]      # noqa: E731  (N, 3)
    phi = 2 * np.pi * np.arange(3) / 3
    out = []
    for cone, az, tilt, turn in ((v[:, col["base_cone"]], np.broadcast_to(phi, (len(v), 3)), "u_tilt", "u_turn"),
                                 (v[:, col["platform_cone"]], phi[None, :] + v[:, col["twist"]][:, None], "v_tilt",
                                  "v_turn")):
        d, m, t = _frame(cone, az, k, e1, e2)
        ta, tb = np.tan(per(tilt))[..., None], np.tan(per(turn))[..., None]
        # (d, m, t) orthonormal: |d + ta m + tb t| = sqrt(1 + ta^2 + tb^2) (exactly d when both are 0, so a
        # member of the symmetric family has that family's parameter vector bit for bit)
        out.append((d + ta * m + tb * t) / np.sqrt(1.0 + ta * ta + tb * tb))
    return out[0], out[1]


@dataclass(frozen=True)
class FreeFamily(DesignFamily):
    """The free-axes designs of a template mechanism (module docstring): which variables are free, their bounds.

    Attributes
    ----------
    template : Mechanism
        Gives the platform, payload, gravity, actuators and name (fixed for every design).
    axis, reference : ndarray (3,)
        k and e1 of the reference directions.
    working_mode : ndarray (3,)
        +-1 per limb.
    values : dict
        name -> value (SI) of every variable of :data:`FREE_VARIABLES` (a free one's entry: its bounds' middle).
    free : tuple of str
        The optimised variables, in :data:`FREE_VARIABLES` order.
    lower, upper : ndarray (n_free,)
        Their bounds.
    """

    names = FREE_VARIABLES
    units = FREE_UNITS
    kind = "free"

    def axes(self, X) -> tuple[np.ndarray, np.ndarray]:
        """(U, V0), each (N, 3, 3), of designs X (N, n_free)."""
        return free_axes(self.full(X), self.axis, self.reference)

    def link_angles(self, X) -> tuple[np.ndarray, np.ndarray]:
        """(alpha1, alpha2), each (N, 3) rad (limb i in column i), of designs X (N, n_free)."""
        v = self.full(X)
        return v[:, 0:3], v[:, 3:6]

    def _shared(self, v):
        i = FREE_VARIABLES.index("frame_radius")
        return v[:, i], v[:, i + 1], v[:, i + 2]

    def parameters(self, X) -> np.ndarray:
        """p of designs X (N, n_free), shape (N, N_PARAMETERS) (:mod:`shoulder_ctrl.parametric`'s layout)."""
        v = self.full(X)
        n = len(v)
        U, V0 = free_axes(v, self.axis, self.reference)
        a1, a2 = v[:, 0:3], v[:, 3:6]
        r1, r2, rho = self._shared(v)
        t = self.template
        P = np.empty((n, N_PARAMETERS))
        P[:, 0:9], P[:, 9:18] = U.reshape(n, 9), V0.reshape(n, 9)
        P[:, 18:24] = np.stack([a1, a2], axis=2).reshape(n, 6)
        P[:, 24:27] = self.working_mode
        P[:, 27:30] = t.gravity
        P[:, 30] = t.actuators.coulomb_smoothing
        g = N_GEOMETRY
        for i in range(3):
            P[:, g + 10 * i:g + 10 * i + 10] = arc_parameters(a1[:, i], r1, rho)
            P[:, g + 30 + 10 * i:g + 40 + 10 * i] = arc_parameters(a2[:, i], r2, rho)
        P[:, g + 60:] = self._fixed_pi
        return P

    def link_mass(self, X) -> np.ndarray:
        """Mass of the six links of designs X, kg, (N,)."""
        v = self.full(X)
        r1, r2, rho = self._shared(v)
        return rho * (v[:, 0:3].sum(axis=1) * r1 + v[:, 3:6].sum(axis=1) * r2)

    def fixed_mass(self) -> float:
        """Mass of the platform and the payload, kg."""
        t = self.template
        return float(t.platform.mass + (t.payload.mass if t.payload is not None else 0.0))

    def mechanism(self, x, name: str | None = None) -> Mechanism:
        """The plain :class:`Mechanism` of one design x (n_free,): per-limb arcs as rigid bodies, the template's rest."""
        v = self.full(x)
        U, V0 = free_axes(v, self.axis, self.reference)
        r1, r2, rho = (float(a[0]) for a in self._shared(v))
        frame = tuple(arc_body("frame_link", v[0, i], r1, rho) for i in range(3))
        conn = tuple(arc_body("connecting_link", v[0, 3 + i], r2, rho) for i in range(3))
        return replace(self.template, base_axes=U[0], platform_axes=V0[0],
                       working_mode=np.array(self.working_mode, float), frame_links=frame, connecting_links=conn,
                       name=name or self.template.name, link_angles=np.stack([v[0, 0:3], v[0, 3:6]], axis=1))

    def member_values(self, members: dict) -> dict:
        """The variables of the symmetric design ``members`` (``family.family_members``' dict) in this family:
        the per-limb link angles equal, the reference's cones and twist its own, every tilt and turn 0."""
        out = {f"{n}_{i}": float(members[n]) for n in ("alpha1", "alpha2") for i in (1, 2, 3)}
        out |= {f"{n}_{i}": 0.0 for n in PER_LIMB[2:] for i in (1, 2, 3)}
        return out | {n: float(members[n]) for n in REFERENCE}

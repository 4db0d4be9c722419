"""Geometry, mass model and actuator data of the orthogonal spherical 3-RRR shoulder.

Conventions (see ``docs/model.md``):

* All nine revolute axes pass through the centre O. ``base_axes[i]`` is U_i (fixed),
  ``platform_axes[i]`` is V_i0, the platform axis of limb i in the initial posture; V_i = R V_i0
  with R = Rz(alpha) Ry(beta) Rx(gamma).
* The link angles of limb i are alpha1_i = angle(U_i, W_i) and alpha2_i = angle(W_i, V_i); the middle
  axis W_i is where the cone of half-angle alpha1_i about U_i meets the cone of half-angle alpha2_i
  about V_i, on the side m_i = sign(W_i . (U_i x V_i)) (the working mode, +-1). With both link
  angles 90 deg (the paper's orthogonal shoulder, ``link_angles = None``) W_i = m_i unit(U_i x V_i).
* Each limb has a *frame link* (base side, driven: rotates about U_i, carries W_i) whose body
  frame has columns (U_i, n(W_i - (W_i . U_i) U_i), U_i x that), and a *connecting link* (platform
  side) whose body frame has columns (W_i, n(V_i - (V_i . W_i) W_i), W_i x that), n() normalising;
  at 90 deg these are (U_i, W_i, U_i x W_i) and (W_i, V_i, W_i x V_i). The platform's body frame is R.
* Every body is a :class:`RigidBody`: mass, mass centre and inertia about the mass centre, in
  its body frame, SI units (kg, m, kg*m^2).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import InputError


@dataclass(frozen=True)
class RigidBody:
    """A rigid body rotating about O.

    Parameters
    ----------
    name : str
    mass : float
        Mass, kg (> 0).
    com : ndarray, shape (3,)
        Mass centre in the body frame, m.
    inertia : ndarray, shape (3, 3)
        Inertia tensor about the mass centre in the body frame, kg*m^2 (symmetric positive
        semi-definite; thin rods lying on a line through their centre have a zero moment).
    """

    name: str
    mass: float
    com: np.ndarray
    inertia: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "com", np.asarray(self.com, float).reshape(3))
        object.__setattr__(self, "inertia", np.asarray(self.inertia, float).reshape(3, 3))
        if not self.mass > 0:
            raise InputError(f"body {self.name}: mass = {self.mass:g} kg: must be > 0")

    @property
    def inertia_about_origin(self) -> np.ndarray:
        """Inertia tensor about O in the body frame, shape (3, 3), kg*m^2 (parallel-axis theorem)."""
        c = self.com
        return self.inertia + self.mass * (c @ c * np.eye(3) - np.outer(c, c))

    @property
    def first_moment(self) -> np.ndarray:
        """Mass times mass centre, shape (3,), kg*m."""
        return self.mass * self.com


def rods_body(name: str, segments: list[tuple[np.ndarray, np.ndarray, float]], density: float) -> RigidBody:
    """A rigid body made of thin straight rods.

    Parameters
    ----------
    segments : list of (start, direction, length)
        Each rod runs from ``start`` along the unit vector ``direction`` for ``length`` m,
        all in the body frame.
    density : float
        Linear density, kg/m.
    """
    mass = 0.0
    first = np.zeros(3)
    second = np.zeros((3, 3))  # integral of rho r r^T over the rods
    for p, e, length in segments:
        p = np.asarray(p, float)
        e = np.asarray(e, float)
        mass += density * length
        first += density * (length * p + length**2 / 2 * e)
        second += density * (length * np.outer(p, p) + length**2 / 2 * (np.outer(p, e) + np.outer(e, p))
                             + length**3 / 3 * np.outer(e, e))
    com = first / mass
    inertia_o = np.trace(second) * np.eye(3) - second
    inertia_c = inertia_o - mass * (com @ com * np.eye(3) - np.outer(com, com))
    return RigidBody(name, mass, com, inertia_c)


def paper_rod_links(l1: float, l2: float, l3: float, rho: float) -> tuple[RigidBody, RigidBody]:
    """The paper's thin L-shaped rods (Eq. 5) as rigid bodies.

    Returns
    -------
    frame_link, connecting_link : RigidBody
        The frame link in its body frame (U, W, U x W): rod c-d from l1 W to l1 W + l3 U and rod
        d-e from l3 U to l3 U + l1 W, mass rho (l1 + l3). The connecting link in its body frame
        (W, V, W x V): rod a-b from l2 V to l2 V + l1 W and rod b-c from l1 W to l1 W + l2 V,
        mass rho (l1 + l2).
    """
    e1, e2 = np.eye(3)[0], np.eye(3)[1]
    frame = rods_body("frame_link", [(l1 * e2, e1, l3), (l3 * e1, e2, l1)], rho)
    connecting = rods_body("connecting_link", [(l2 * e2, e1, l1), (l1 * e1, e2, l2)], rho)
    return frame, connecting


def cube_body(name: str, side: float, density: float) -> RigidBody:
    """A solid cube centred on O (the paper's platform, Eq. 10)."""
    mass = density * side**3
    return RigidBody(name, mass, np.zeros(3), mass * side**2 / 6 * np.eye(3))


@dataclass(frozen=True)
class Actuators:
    """Actuator data of the three actuated joints, all referred to the joint (output) side.

    Parameters
    ----------
    max_torque : ndarray, shape (3,)
        Peak joint torque, N*m.
    max_speed : ndarray, shape (3,)
        Joint speed limit, rad/s.
    rotor_inertia : ndarray, shape (3,)
        Motor rotor (plus gearbox input) inertia on the motor side, kg*m^2; it is seen at the
        joint as ``rotor_inertia * gear_ratio**2``.
    gear_ratio : ndarray, shape (3,)
        Motor revolutions per joint revolution (>= 1 for a reducer).
    viscous_friction : ndarray, shape (3,)
        Viscous friction at the joint, N*m*s/rad.
    coulomb_friction : ndarray, shape (3,)
        Coulomb friction at the joint, N*m, smoothed as ``tanh(dtheta / coulomb_smoothing)``.
    coulomb_smoothing : float
        Speed scale of the Coulomb smoothing, rad/s.
    max_acceleration : ndarray or None, shape (3,)
        Optional joint acceleration limit, rad/s^2.
    no_load_speed : ndarray or None, shape (3,)
        Optional no-load speed referred to the joint, rad/s (np.inf: none for that joint). If
        given, the speed-torque envelope |tau_i| <= max_torque_i (1 - |dtheta_i| / no_load_speed_i)
        of a voltage-limited DC motor applies too (peak torque falling with speed).
    efficiency : ndarray or None, shape (3,)
        Gear efficiency per joint (None: 1, lossless). The simulated plant delivers the command
        while the motor drives the load and command / efficiency^2 while the load back-drives
        the gear (:func:`shoulder_ctrl.drives.delivered_torque`); the model's Functions ignore it.
    encoder_gear_ratio : ndarray or None, shape (3,)
        Encoder revolutions per joint revolution (None: ``gear_ratio``, an encoder on the motor;
        1 for an encoder on the joint).
    envelope_torque : ndarray or None, shape (3,)
        Torque at rest of the speed-torque envelope, N*m (None: ``max_torque``); the envelope is
        then ``min(max_torque, envelope_torque (1 - |dtheta| / no_load_speed))``.
    backlash : ndarray or None, shape (3,)
        Whole angular gap at the gear output, rad (None or zeros: none). The simulated plant then
        couples the motor side (the reflected inertia) and the joint through a dead-zone contact
        (:func:`shoulder_ctrl.simulation.plant.backlash_of`); the model's Functions ignore it.
    backlash_stiffness, backlash_damping : ndarray or None, shape (3,)
        The contact's stiffness, N*m/rad, and damping, N*m*s/rad (None: the documented defaults of
        :func:`~shoulder_ctrl.simulation.plant.backlash_of`, from a contact frequency).
    """

    max_torque: np.ndarray
    max_speed: np.ndarray
    rotor_inertia: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gear_ratio: np.ndarray = field(default_factory=lambda: np.ones(3))
    viscous_friction: np.ndarray = field(default_factory=lambda: np.zeros(3))
    coulomb_friction: np.ndarray = field(default_factory=lambda: np.zeros(3))
    coulomb_smoothing: float = 0.01
    max_acceleration: np.ndarray | None = None
    no_load_speed: np.ndarray | None = None
    efficiency: np.ndarray | None = None
    encoder_gear_ratio: np.ndarray | None = None
    envelope_torque: np.ndarray | None = None
    backlash: np.ndarray | None = None
    backlash_stiffness: np.ndarray | None = None
    backlash_damping: np.ndarray | None = None

    @property
    def has_backlash(self) -> bool:
        """True if a backlash above 0 is set on some joint."""
        return self.backlash is not None and bool(np.any(np.asarray(self.backlash) > 0))

    @property
    def encoder_ratio(self) -> np.ndarray:
        """Encoder revolutions per joint revolution, shape (3,)."""
        ratio = self.gear_ratio if self.encoder_gear_ratio is None else self.encoder_gear_ratio
        return np.broadcast_to(np.asarray(ratio, float), (3,))

    def encoder_resolution(self, counts_per_rev) -> np.ndarray:
        """One encoder count at the joint, rad, shape (3,): 2 pi / (counts_per_rev * encoder_ratio), 0 for
        ``counts_per_rev`` = 0 (unquantised)."""
        cpr = np.broadcast_to(np.asarray(counts_per_rev, float), (3,))
        with np.errstate(divide="ignore"):
            return np.where(cpr > 0, 2 * np.pi / (cpr * self.encoder_ratio), 0.0)

    @property
    def has_losses(self) -> bool:
        """True if a gear efficiency below 1 is set on some joint."""
        return self.efficiency is not None and bool(np.any(np.asarray(self.efficiency) != 1.0))

    @property
    def reflected_inertia(self) -> np.ndarray:
        """Rotor inertia seen at the joint, ``J N^2``, shape (3,), kg*m^2."""
        return np.asarray(self.rotor_inertia) * np.asarray(self.gear_ratio) ** 2

    @property
    def has_friction(self) -> bool:
        return bool(np.any(self.viscous_friction) or np.any(self.coulomb_friction))


@dataclass(frozen=True)
class Mechanism:
    """The shoulder: axes, bodies, gravity and actuators.

    Parameters
    ----------
    base_axes : ndarray, shape (3, 3)
        Row i is U_i, a unit vector in the fixed frame.
    platform_axes : ndarray, shape (3, 3)
        Row i is V_i0, a unit vector in the platform frame.
    working_mode : ndarray, shape (3,)
        +1 or -1 per limb: the sign of W_i along U_i x V_i.
    frame_links, connecting_links : tuple of 3 RigidBody
    platform : RigidBody
    payload : RigidBody or None
        Carried by the platform, in the platform frame.
    gravity : ndarray, shape (3,)
        Gravitational acceleration in the fixed frame, m/s^2.
    actuators : Actuators
    name : str
    link_angles : ndarray or None, shape (3, 2)
        Row i is (alpha1_i, alpha2_i), rad; None: 90 deg for every link (the paper's shoulder, whose
        closed forms the model then uses as they always were).
    """

    base_axes: np.ndarray
    platform_axes: np.ndarray
    working_mode: np.ndarray
    frame_links: tuple
    connecting_links: tuple
    platform: RigidBody
    payload: RigidBody | None
    gravity: np.ndarray
    actuators: Actuators
    name: str = "shoulder"
    link_angles: np.ndarray | None = None

    def __post_init__(self):
        if self.link_angles is not None:
            la = np.broadcast_to(np.asarray(self.link_angles, float), (3, 2)).copy()
            object.__setattr__(self, "link_angles", None if np.all(la == np.pi / 2) else la)

    @property
    def link_angle_pairs(self) -> np.ndarray:
        """(alpha1_i, alpha2_i) of every limb, shape (3, 2), rad (90 deg when ``link_angles`` is None)."""
        return np.full((3, 2), np.pi / 2) if self.link_angles is None else self.link_angles

    def with_payload(self, payload: RigidBody | None) -> "Mechanism":
        """A copy carrying another payload (e.g. a mismatched plant in simulation)."""
        from dataclasses import replace
        return replace(self, payload=payload)

    def with_actuators(self, actuators: Actuators) -> "Mechanism":
        from dataclasses import replace
        return replace(self, actuators=actuators)

    def fingerprint(self) -> str:
        """A short hash of every number of the mechanism (used to key compiled-code caches)."""
        import hashlib
        h = hashlib.sha256()
        arrays = [self.base_axes, self.platform_axes, self.working_mode, self.gravity]
        if self.link_angles is not None:     # the orthogonal shoulder keeps its fingerprint
            arrays += [np.array([-3.0]), self.link_angles]
        bodies = list(self.frame_links) + list(self.connecting_links) + [self.platform]
        if self.payload is not None:
            bodies.append(self.payload)
        for b in bodies:
            arrays += [np.array([b.mass]), b.com, b.inertia]
        a = self.actuators
        arrays += [a.rotor_inertia, a.gear_ratio, a.viscous_friction, a.coulomb_friction,
                   np.array([a.coulomb_smoothing])]
        if a.has_losses:            # the simulated plant's losses (a lossless drive keeps its old fingerprint)
            arrays += [np.array([-1.0]), a.efficiency]
        if a.has_backlash:          # likewise: a drive without backlash keeps its fingerprint
            arrays += [np.array([-2.0]), a.backlash]
            for extra in (a.backlash_stiffness, a.backlash_damping):
                arrays += [np.array([np.nan]) if extra is None else extra]
        for arr in arrays:
            h.update(np.ascontiguousarray(np.asarray(arr, float)).tobytes())
        return h.hexdigest()[:16]


def assembly_error(base_axes, platform_axes, link_angles) -> str | None:
    """Why the posture psi = 0 cannot be assembled, or None.

    Limb i assembles when the cones of half-angles alpha1_i about U_i and alpha2_i about V_i0 meet:
    |alpha1_i - alpha2_i| <= angle(U_i, V_i0) <= alpha1_i + alpha2_i (and U_i, V_i0 not parallel, where
    the working mode would not be defined). Returns a one-line reason naming the limb (1-based).
    """
    la = np.broadcast_to(np.asarray(link_angles, float), (3, 2))
    for i in range(3):
        U, V = np.asarray(base_axes[i], float), np.asarray(platform_axes[i], float)
        phi = float(np.arctan2(np.linalg.norm(np.cross(U, V)), U @ V))
        a1, a2 = la[i]
        if not (abs(a1 - a2) - 1e-12 <= phi <= a1 + a2 + 1e-12):
            return (f"limb {i + 1} cannot be assembled at psi = 0: angle(U_{i + 1}, V_{i + 1}0) = {phi:.6g} rad must lie "
                    f"in [|alpha1 - alpha2|, alpha1 + alpha2] = [{abs(a1 - a2):.6g}, {a1 + a2:.6g}] rad")
    return None

"""The shoulder as a MuJoCo model: an independent engine to cross-check ``shoulder_ctrl.model``.

Construction (MJCF, built from a :class:`~shoulder_ctrl.mechanism.Mechanism`):

* Each limb i is a serial chain of three hinges through O::

      world -> frame_link_i (hinge about U_i) -> connecting_link_i (hinge about W_i)
            -> platform_copy_i (hinge about V_i)

  Nine hinges in all. Every body's frame is the one of ``mechanism.py`` at the home posture
  (all hinge angles zero): frame link (U_i, n(W_i0 - (W_i0 . U_i) U_i), U_i x that), connecting
  link (W_i0, n(V_i0 - (V_i0 . W_i0) W_i0), W_i0 x that), platform copy = identity (the platform
  frame); at 90 deg link angles (U_i, W_i0, U_i x W_i0) and (W_i0, V_i0, W_i0 x V_i0). The middle
  axis W_i is found here in numpy by its own construction (:func:`middle_axis`: spherical
  coordinates about U_i), not by the model's closed form.
* The three platform copies are one rigid platform: copies 2 and 3 are welded to copy 1 by
  ``weld`` equalities. The platform's (and payload's) mass, mass centre and inertia are split
  in thirds over the three copies, so the welded copies carry exactly the platform.
* Rotor inertia ``J N^2`` is the ``armature`` of each base hinge; no friction, no contacts.

MuJoCo's equality constraints are soft, so :meth:`MujocoShoulder.constrained_acceleration`
does not use ``mj_forward``'s ``qacc``: it takes MuJoCo's joint-space mass matrix
(``mj_fullM``), bias forces (``qfrc_bias``: gravity, Coriolis, centrifugal), the closure
Jacobian (rotational body Jacobians of the copies, ``mj_jacBody``) and the closure's velocity
product ``Jdot qvel`` (MuJoCo's own recursive body accelerations at ``qacc = 0``,
``mj_rnePostConstraint``), and solves the hard-constraint KKT system

    [M  -J^T] [qacc  ]   [qfrc_applied - qfrc_bias]
    [J    0 ] [lambda] = [-Jdot qvel              ]

The platform's angular acceleration is then MuJoCo's ``mj_objectAcceleration`` of copy 1, and
ddpsi follows from omega_dot = E(psi) ddpsi + Edot(psi, dpsi) dpsi (ZYX rate map, coded here
in numpy, independently of ``kinematics.euler_rate_matrix``).

The joint state (qpos, qvel) is set from (psi, dpsi): base angles from the model's ``ik``, the
middle and platform hinge angles from the body frames (geometry below), and all nine rates by
solving omega_p = dtheta U + dphi W + dchi V.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from shoulder_ctrl.mechanism import Mechanism, RigidBody


# ---------------------------------------------------------------- rotations (numpy, independent)
def rotation_zyx(psi) -> np.ndarray:
    """R = Rz(alpha) Ry(beta) Rx(gamma), shape (3, 3)."""
    a, b, g = psi

    def rz(t):
        c, s = np.cos(t), np.sin(t)
        return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])

    def ry(t):
        c, s = np.cos(t), np.sin(t)
        return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])

    def rx(t):
        c, s = np.cos(t), np.sin(t)
        return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])

    return rz(a) @ ry(b) @ rx(g)


def euler_rate_matrix(psi) -> np.ndarray:
    """E(psi), omega = E dpsi in the fixed frame, shape (3, 3): columns Z, Rz Y, Rz Ry X."""
    a, b, _ = psi
    return np.array([[0.0, -np.sin(a), np.cos(a) * np.cos(b)],
                     [0.0, np.cos(a), np.sin(a) * np.cos(b)],
                     [1.0, 0.0, -np.sin(b)]])


def euler_rate_matrix_dot(psi, dpsi) -> np.ndarray:
    """dE/dt along dpsi, shape (3, 3)."""
    a, b, _ = psi
    da, db, _ = dpsi
    sa, ca, sb, cb = np.sin(a), np.cos(a), np.sin(b), np.cos(b)
    return np.array([[0.0, -ca * da, -sa * cb * da - ca * sb * db],
                     [0.0, -sa * da, ca * cb * da - sa * sb * db],
                     [0.0, 0.0, -cb * db]])


def axis_angle(Q: np.ndarray, axis: np.ndarray) -> tuple[float, float]:
    """Angle of a rotation Q about a known unit axis, and how far Q is from such a rotation.

    Returns
    -------
    angle : float
        rad, in (-pi, pi].
    residual : float
        |Q axis - axis|: 0 when Q is a rotation about ``axis``.
    """
    s = 0.5 * axis @ np.array([Q[2, 1] - Q[1, 2], Q[0, 2] - Q[2, 0], Q[1, 0] - Q[0, 1]])
    c = 0.5 * (np.trace(Q) - 1.0)
    return float(np.arctan2(s, c)), float(np.linalg.norm(Q @ axis - axis))


def _unit(v):
    return v / np.linalg.norm(v)


def _quat(Rm: np.ndarray) -> np.ndarray:
    out = np.empty(4)
    mujoco.mju_mat2Quat(out, np.ascontiguousarray(Rm).reshape(9))
    return out


def _fmt(v) -> str:
    return " ".join(repr(float(x)) for x in np.ravel(v))


def _inertial(body: RigidBody | list[tuple[RigidBody, float]]) -> str:
    """<inertial> of one body or of a weighted sum of bodies sharing one frame.

    The inertia is given in principal axes (``diaginertia`` and ``quat``). The paper's rods are
    planar bodies, whose principal moments satisfy A + B = C exactly; MuJoCo's compiler rejects
    A + B < C, so a C above A + B by round-off (at most 1e-9 relative) is set to A + B. Nothing
    else is changed (MuJoCo's ``balanceinertia`` would replace all three moments by their mean).
    """
    parts = body if isinstance(body, list) else [(body, 1.0)]
    mass = sum(w * b.mass for b, w in parts)
    first = sum(w * b.first_moment for b, w in parts)
    com = first / mass
    inertia_o = sum(w * b.inertia_about_origin for b, w in parts)
    inertia_c = inertia_o - mass * (com @ com * np.eye(3) - np.outer(com, com))
    moments, axes = np.linalg.eigh(0.5 * (inertia_c + inertia_c.T))   # ascending
    if np.linalg.det(axes) < 0:
        axes[:, 0] = -axes[:, 0]
    excess = moments[2] - (moments[0] + moments[1])
    if excess > 1e-9 * moments[2]:
        raise ValueError(f"inertia {inertia_c.tolist()} violates the triangle inequality by {excess:.3g}")
    moments[2] = min(moments[2], moments[0] + moments[1])
    return (f'<inertial pos="{_fmt(com)}" mass="{mass!r}" diaginertia="{_fmt(moments)}" '
            f'quat="{_fmt(_quat(axes))}"/>')


# ---------------------------------------------------------------- MJCF
def middle_axis(mech: Mechanism, i: int, U, V) -> np.ndarray:
    """W_i for base axis U and platform axis V: at angle alpha1 from U on the circle about U, placed so
    that W . V = cos alpha2, on the side sign(W . (U x V)) = m_i (numpy; spherical coordinates about U)."""
    a1, a2 = mech.link_angle_pairs[i]
    k = U @ V
    e = _unit(V - k * U)
    s = np.linalg.norm(np.cross(U, V))
    ct = (np.cos(a2) - k * np.cos(a1)) / (s * np.sin(a1))
    st = mech.working_mode[i] * np.sqrt(1.0 - ct * ct)
    return np.cos(a1) * U + np.sin(a1) * (ct * e + st * np.cross(U, e))


def limb_frames(U, W, V):
    """(frame link, connecting link) frames of one limb, columns as in ``mechanism.py``."""
    e = _unit(W - (W @ U) * U)
    f = _unit(V - (V @ W) * W)
    return np.column_stack([U, e, np.cross(U, e)]), np.column_stack([W, f, np.cross(W, f)])


def home_frames(mech: Mechanism):
    """Body frames at the home posture: lists of frame-link and connecting-link frames (3, 3)."""
    F0, C0 = [], []
    for i in range(3):
        U, V0 = mech.base_axes[i], mech.platform_axes[i]
        F, C = limb_frames(U, middle_axis(mech, i, U, V0), V0)
        F0.append(F)
        C0.append(C)
    return F0, C0


def mjcf(mech: Mechanism) -> str:
    """The MJCF text of ``mech`` (see the module docstring)."""
    F0, C0 = home_frames(mech)
    armature = mech.actuators.reflected_inertia
    share = [(mech.platform, 1.0 / 3.0)]
    if mech.payload is not None:
        share.append((mech.payload, 1.0 / 3.0))
    limbs = []
    for i in range(3):
        k = i + 1
        q_frame = _quat(F0[i])
        q_conn = _quat(F0[i].T @ C0[i])
        q_copy = _quat(C0[i].T)
        limbs.append(f"""
    <body name="frame_link{k}" pos="0 0 0" quat="{_fmt(q_frame)}">
      {_inertial(mech.frame_links[i])}
      <joint name="base{k}" type="hinge" pos="0 0 0" axis="1 0 0" armature="{float(armature[i])!r}"/>
      <body name="connecting_link{k}" pos="0 0 0" quat="{_fmt(q_conn)}">
        {_inertial(mech.connecting_links[i])}
        <joint name="middle{k}" type="hinge" pos="0 0 0" axis="1 0 0"/>
        <body name="platform_copy{k}" pos="0 0 0" quat="{_fmt(q_copy)}">
          {_inertial(share)}
          <joint name="platform{k}" type="hinge" pos="0 0 0" axis="{_fmt(mech.platform_axes[i])}"/>
        </body>
      </body>
    </body>""")
    return f"""<mujoco model="{mech.name}_mujoco_check">
  <compiler angle="radian" autolimits="true"/>
  <option gravity="{_fmt(mech.gravity)}" timestep="0.001">
    <flag contact="disable" energy="enable"/>
  </option>
  <worldbody>{''.join(limbs)}
  </worldbody>
  <equality>
    <weld name="close2" body1="platform_copy2" body2="platform_copy1" relpose="0 0 0 1 0 0 0"/>
    <weld name="close3" body1="platform_copy3" body2="platform_copy1" relpose="0 0 0 1 0 0 0"/>
  </equality>
</mujoco>
"""


# ---------------------------------------------------------------- the engine
@dataclass
class JointState:
    """MuJoCo joint state of one posture, and how well the geometry closed.

    Attributes
    ----------
    qpos, qvel : ndarray, shape (9,)
        Hinge angles (rad) and rates (rad/s), ordered base1, middle1, platform1, base2, ...
    axis_residual : float
        Largest |Q a - a| of the relative rotations the hinge angles were read from.
    """

    qpos: np.ndarray
    qvel: np.ndarray
    axis_residual: float


class MujocoShoulder:
    """A MuJoCo model of ``mech`` with hard-constraint forward dynamics.

    Parameters
    ----------
    mech : Mechanism
        Friction is ignored (MuJoCo gets none): compare with a friction-free model.
    """

    def __init__(self, mech: Mechanism):
        self.mechanism = mech
        self.xml = mjcf(mech)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        m = self.model
        jid = lambda name: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)  # noqa: E731
        bid = lambda name: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)  # noqa: E731
        # hinges have one qpos and one dof each
        self.qpos_index = np.array([[m.jnt_qposadr[jid(f"{kind}{k}")] for kind in ("base", "middle", "platform")]
                                    for k in (1, 2, 3)])
        self.dof_index = np.array([[m.jnt_dofadr[jid(f"{kind}{k}")] for kind in ("base", "middle", "platform")]
                                   for k in (1, 2, 3)])
        self.copy_ids = [bid(f"platform_copy{k}") for k in (1, 2, 3)]
        self.frame_ids = [bid(f"frame_link{k}") for k in (1, 2, 3)]
        self.conn_ids = [bid(f"connecting_link{k}") for k in (1, 2, 3)]
        self.F0, self.C0 = home_frames(mech)

    # ------------------------------------------------------------ state
    def joint_state(self, psi, dpsi, theta) -> JointState:
        """Hinge angles and rates of posture psi, rates dpsi, with base angles ``theta`` (from ik)."""
        mech = self.mechanism
        psi, dpsi, theta = (np.asarray(x, float) for x in (psi, dpsi, theta))
        R = rotation_zyx(psi)
        w_p = euler_rate_matrix(psi) @ dpsi
        qpos, qvel = np.zeros(self.model.nq), np.zeros(self.model.nv)
        worst = 0.0
        for i in range(3):
            U, V = mech.base_axes[i], R @ mech.platform_axes[i]
            W = middle_axis(mech, i, U, V)
            F, C = limb_frames(U, W, V)
            th, r0 = axis_angle(self.F0[i].T @ F, np.eye(3)[0])
            phi, r1 = axis_angle(self.C0[i].T @ self.F0[i] @ F.T @ C, np.eye(3)[0])
            chi, r2 = axis_angle(self.C0[i] @ C.T @ R, mech.platform_axes[i])
            # the base angle is the model's ik; it must be the geometric one
            worst = max(worst, r0, r1, r2, abs(np.angle(np.exp(1j * (th - theta[i])))))
            rates = np.linalg.solve(np.column_stack([U, W, V]), w_p)
            qpos[self.qpos_index[i]] = (theta[i], phi, chi)
            qvel[self.dof_index[i]] = rates
        return JointState(qpos, qvel, worst)

    def set_state(self, qpos, qvel) -> None:
        """Set the joint state and run ``mj_forward`` (positions, velocities, energies, bias)."""
        d = self.data
        d.qpos[:] = qpos
        d.qvel[:] = qvel
        d.qacc[:] = 0.0
        d.qfrc_applied[:] = 0.0
        mujoco.mj_forward(self.model, d)

    def equality_residual(self) -> np.ndarray:
        """``efc_pos`` of the equality rows after the last ``set_state``."""
        d = self.data
        rows = d.efc_type[: d.nefc] == mujoco.mjtConstraint.mjCNSTR_EQUALITY
        return np.asarray(d.efc_pos[: d.nefc][rows])

    def equality_jacobian(self) -> np.ndarray:
        """``efc_J`` of the equality rows (dense), shape (12, 9)."""
        d, m = self.data, self.model
        J = np.zeros((d.nefc, m.nv))
        if mujoco.mj_isSparse(m):
            mujoco.mju_sparse2dense(J, d.efc_J, d.efc_J_rownnz, d.efc_J_rowadr, d.efc_J_colind)
        else:
            J[:] = np.asarray(d.efc_J[: d.nefc * m.nv]).reshape(d.nefc, m.nv)
        rows = d.efc_type[: d.nefc] == mujoco.mjtConstraint.mjCNSTR_EQUALITY
        return J[rows]

    def body_angular_jacobian(self, body_id: int) -> np.ndarray:
        """Rotational Jacobian d omega / d qvel of a body, fixed frame, shape (3, 9)."""
        jacr = np.zeros((3, self.model.nv))
        mujoco.mj_jacBody(self.model, self.data, None, jacr, body_id)
        return jacr

    def closure_jacobian(self) -> np.ndarray:
        """J, shape (6, 9): omega_copy2 - omega_copy1 and omega_copy3 - omega_copy1 = J qvel."""
        J1, J2, J3 = (self.body_angular_jacobian(b) for b in self.copy_ids)
        return np.vstack([J2 - J1, J3 - J1])

    def body_angular_accelerations(self, qacc) -> np.ndarray:
        """MuJoCo's angular accelerations of the three copies at ``qacc``, fixed frame, (3, 3) rows."""
        d = self.data
        d.qacc[:] = qacc
        mujoco.mj_rnePostConstraint(self.model, d)
        out = np.zeros((3, 3))
        res = np.zeros(6)
        for k, b in enumerate(self.copy_ids):
            mujoco.mj_objectAcceleration(self.model, d, mujoco.mjtObj.mjOBJ_BODY, b, res, 0)
            out[k] = res[:3]
        return out

    def closure_bias(self) -> np.ndarray:
        """Jdot qvel, shape (6,): the closure's angular accelerations at qacc = 0."""
        a = self.body_angular_accelerations(np.zeros(self.model.nv))
        return np.concatenate([a[1] - a[0], a[2] - a[0]])

    def mass_matrix(self) -> np.ndarray:
        """MuJoCo's joint-space mass matrix (armature included), shape (9, 9)."""
        M = np.zeros((self.model.nv, self.model.nv))
        mujoco.mj_fullM(self.model, self.data, M)
        return M

    def constrained_acceleration(self, qfrc_applied) -> tuple[np.ndarray, np.ndarray]:
        """Hard-constraint joint accelerations at the current state (see the module docstring).

        Returns
        -------
        qacc : ndarray, shape (9,)
        lam : ndarray, shape (6,)
            Constraint moments, N*m.
        """
        nv = self.model.nv
        M = self.mass_matrix()
        J = self.closure_jacobian()
        bias = np.array(self.data.qfrc_bias)
        Jdv = self.closure_bias()
        nc = J.shape[0]
        kkt = np.block([[M, -J.T], [J, np.zeros((nc, nc))]])
        rhs = np.concatenate([np.asarray(qfrc_applied, float) - bias, -Jdv])
        sol = np.linalg.solve(kkt, rhs)
        return sol[:nv], sol[nv:]

    def forward_dynamics(self, psi, dpsi, tau, theta) -> np.ndarray:
        """ddpsi (3,) from MuJoCo, for actuated torques tau (3,) and base angles theta = ik(psi)."""
        st = self.joint_state(psi, dpsi, theta)
        self.set_state(st.qpos, st.qvel)
        qfrc = np.zeros(self.model.nv)
        qfrc[self.dof_index[:, 0]] = tau
        qacc, _ = self.constrained_acceleration(qfrc)
        omega_dot = self.body_angular_accelerations(qacc)[0]
        return np.linalg.solve(euler_rate_matrix(psi), omega_dot - euler_rate_matrix_dot(psi, dpsi) @ dpsi)

    def energies(self) -> tuple[float, float]:
        """(potential, kinetic) energy of the current state, J (``mj_forward`` with energy on)."""
        return float(self.data.energy[0]), float(self.data.energy[1])

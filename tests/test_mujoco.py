"""Independent cross-check of the model's dynamics against MuJoCo.

The shoulder is built as an MJCF model (three serial limbs whose platform copies are welded
together, see ``tests/mujoco_shoulder.py``); the constrained accelerations are solved with hard
constraints from MuJoCo's own mass matrix, bias forces and closure Jacobian, and mapped back to
ddpsi. The checks before the comparison make sure the MuJoCo model is the same mechanism
(inertias, closure, velocities, energies) and that the hard-constraint solve is right (closure
kept to second order; MuJoCo's own solver reproduced from the same pieces, and equal to the
hard solve in its hard limit at rest).

Observed on the development machine (seed 20240611, 24 states per mechanism, postures within
+-0.6 rad, rates +-3 rad/s, torques +-0.3 N*m): max relative error of ddpsi 1.2e-15 (paper
problem), 1.0e-15 (payload + rotor inertia), 9.3e-16 (payload + rotor, working modes -1, 1, -1).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from mujoco_shoulder import (MujocoShoulder, euler_rate_matrix, euler_rate_matrix_dot,  # noqa: E402
                             rotation_zyx)

from shoulder_ctrl import RigidBody, build_model, load_problem  # noqa: E402
from shoulder_ctrl.errors import SingularPostureError  # noqa: E402

PROBLEM = Path(__file__).resolve().parents[1] / "problems" / "zhang2015_shoulder.toml"
SEED = 20240611
N_STATES = 24
#: the issue's acceptance bound
REL_TOL = 1e-3
#: both sides are exact rigid-body dynamics, so they agree to round-off; this tighter bound
#: catches a small missing term that 1e-3 would let through
EXACT_TOL = 1e-10


def _payload_mechanism(mech, working_mode=None):
    payload = RigidBody("payload", 0.4, [0.01, -0.02, 0.06],
                        [[4e-4, 2e-5, -1e-5], [2e-5, 3e-4, 3e-5], [-1e-5, 3e-5, 2.5e-4]])
    actuators = replace(mech.actuators, rotor_inertia=np.array([3e-6, 5e-6, 4e-6]),
                        gear_ratio=np.array([16.0, 20.0, 12.0]))   # J N^2 = 7.7e-4, 2e-3, 5.8e-4 kg*m^2
    out = replace(mech, payload=payload, actuators=actuators)
    if working_mode is not None:
        out = replace(out, working_mode=np.asarray(working_mode, float))
    return out


@pytest.fixture(scope="module")
def paper():
    return load_problem(PROBLEM).mechanism


@pytest.fixture(scope="module", params=["paper", "payload_rotor", "payload_rotor_mode_-1+1-1"])
def case(request, paper):
    """(name, Mechanism, ShoulderModel, MujocoShoulder) of each checked mechanism."""
    if request.param == "paper":
        mech = paper
    elif request.param == "payload_rotor":
        mech = _payload_mechanism(paper)
    else:
        mech = _payload_mechanism(paper, working_mode=[-1, 1, -1])
    assert not mech.actuators.has_friction   # MuJoCo gets no friction
    return request.param, mech, build_model(mech), MujocoShoulder(mech)


def _states(model, n=N_STATES, seed=SEED):
    """n random (psi, dpsi, tau) away from singularities: rad, rad/s, N*m."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        psi = rng.uniform(-0.6, 0.6, 3)
        dpsi = rng.uniform(-3.0, 3.0, 3)
        tau = rng.uniform(-0.3, 0.3, 3)
        try:
            model.check_posture(psi)
        except SingularPostureError:
            continue
        out.append((psi, dpsi, tau))
    return out


def _set(mj, model, psi, dpsi):
    st = mj.joint_state(psi, dpsi, model.np.ik(psi))
    mj.set_state(st.qpos, st.qvel)
    return st


# ------------------------------------------------------------------ the helper's own maths
def test_numpy_rotations_are_zyx_euler_angles():
    Rotation = pytest.importorskip("scipy.spatial.transform").Rotation
    rng = np.random.default_rng(SEED)
    for _ in range(10):
        psi, dpsi = rng.uniform(-1.2, 1.2, 3), rng.uniform(-3, 3, 3)
        R = rotation_zyx(psi)
        # rotation matrices have unit scale (orthonormal): 1e-14 is ~50 eps of it
        np.testing.assert_allclose(R, Rotation.from_euler("ZYX", psi).as_matrix(), atol=1e-14 * np.abs(R).max())
        # omega = E dpsi from skew(omega) = Rdot R^T (central differences)
        h = 1e-6
        Rdot = (rotation_zyx(psi + h * dpsi) - rotation_zyx(psi - h * dpsi)) / (2 * h)
        W = Rdot @ R.T
        omega = np.array([W[2, 1], W[0, 2], W[1, 0]])
        np.testing.assert_allclose(euler_rate_matrix(psi) @ dpsi, omega, atol=1e-8)
        Edot = (euler_rate_matrix(psi + h * dpsi) - euler_rate_matrix(psi - h * dpsi)) / (2 * h)
        np.testing.assert_allclose(euler_rate_matrix_dot(psi, dpsi), Edot, atol=1e-8)


# ------------------------------------------------------------------ same mechanism
def test_compiled_bodies_carry_the_mechanism_inertia(case):
    """Mass, first moment and inertia about O of every MuJoCo body equal the mechanism's."""
    _, mech, _, mj = case
    m = mj.model

    def about_origin(b):
        Rq = np.zeros(9)
        mujoco.mju_quat2Mat(Rq, m.body_iquat[b])
        Rq = Rq.reshape(3, 3)
        c = m.body_ipos[b]
        mass = m.body_mass[b]
        inertia = Rq @ np.diag(m.body_inertia[b]) @ Rq.T + mass * (c @ c * np.eye(3) - np.outer(c, c))
        return mass, mass * c, inertia

    def check(got, body_list):
        want_m = sum(b.mass for b in body_list)
        want_c = sum(b.first_moment for b in body_list)
        want_i = sum(b.inertia_about_origin for b in body_list)
        assert got[0] == pytest.approx(want_m, rel=1e-14)
        np.testing.assert_allclose(got[1], want_c, rtol=0, atol=1e-14 * want_m)
        np.testing.assert_allclose(got[2], want_i, rtol=0, atol=1e-12 * np.abs(want_i).max())

    for i in range(3):
        check(about_origin(mj.frame_ids[i]), [mech.frame_links[i]])
        check(about_origin(mj.conn_ids[i]), [mech.connecting_links[i]])
    copies = [about_origin(b) for b in mj.copy_ids]     # all three in the platform frame
    total = tuple(sum(c[k] for c in copies) for k in range(3))
    check(total, [mech.platform] + ([mech.payload] if mech.payload is not None else []))
    np.testing.assert_allclose(m.dof_armature[mj.dof_index[:, 0]], mech.actuators.reflected_inertia, rtol=1e-15)
    np.testing.assert_allclose(m.dof_armature[mj.dof_index[:, 1:].ravel()], 0.0)
    np.testing.assert_allclose(m.opt.gravity, mech.gravity)


def test_joint_state_closes_the_loops(case):
    """The qpos set from psi closes every loop; qvel from dpsi satisfies the closure rates."""
    _, mech, model, mj = case
    for psi, dpsi, _ in _states(model):
        st = _set(mj, model, psi, dpsi)
        # the hinge angles read from the geometry are rotations about the hinge axes, and the
        # base angle equals the model's ik
        assert st.axis_residual < 1e-12
        # MuJoCo's weld residuals (efc_pos of the 12 equality rows)
        res = mj.equality_residual()
        assert res.shape == (12,)
        assert np.abs(res).max() < 1e-9
        # MuJoCo's kinematics puts every platform copy at R
        R = rotation_zyx(psi)
        for b in mj.copy_ids:
            np.testing.assert_allclose(mj.data.xmat[b].reshape(3, 3), R, atol=1e-12 * np.abs(R).max())   # unit scale
        # velocity closure, with MuJoCo's Jacobians: own closure Jacobian and the welds' efc_J
        rate_tol = 1e-12 * max(1.0, np.abs(st.qvel).max())      # rad/s: rounding of the rate scale
        assert np.abs(mj.closure_jacobian() @ st.qvel).max() < rate_tol
        assert np.abs(mj.equality_jacobian() @ st.qvel).max() < rate_tol
        # the platform turns at omega = E dpsi, and the base rates are the model's joint_rates
        vel = np.zeros(6)
        mujoco.mj_objectVelocity(mj.model, mj.data, mujoco.mjtObj.mjOBJ_BODY, mj.copy_ids[0], vel, 0)
        omega = euler_rate_matrix(psi) @ dpsi        # rad/s: compared relative to the rate scale |dpsi|
        np.testing.assert_allclose(vel[:3], omega, atol=1e-12 * max(1.0, np.abs(dpsi).max()))
        dtheta = model.np.joint_rates(psi, dpsi)                 # rad/s, compared at the joint-rate scale
        np.testing.assert_allclose(st.qvel[mj.dof_index[:, 0]], dtheta, atol=1e-12 * max(1.0, np.abs(dtheta).max()))


def test_closure_check_detects_an_open_loop(paper):
    """The residual check can fail: a base angle off by 1e-4 rad opens the welds."""
    model, mj = build_model(paper), MujocoShoulder(paper)
    psi = np.array([0.3, -0.2, 0.4])
    st = mj.joint_state(psi, np.zeros(3), model.np.ik(psi))
    qpos = st.qpos.copy()
    qpos[mj.qpos_index[1, 0]] += 1e-4
    mj.set_state(qpos, st.qvel)
    assert np.abs(mj.equality_residual()).max() > 1e-6
    bad = mj.joint_state(psi, np.zeros(3), model.np.ik(psi) + np.array([0, 1e-4, 0]))
    assert bad.axis_residual > 1e-5


def test_energies_equal_the_model(case):
    """MuJoCo's kinetic energy (armature included) and potential energy equal the model's."""
    _, mech, model, mj = case
    states = _states(model, n=12)
    pots = []
    # m g z summed over the bodies: near a zero level the rounding is that of the terms, not of the sum
    scale = max(abs(float(model.np.potential_energy(psi))) for psi, _, _ in states)
    for psi, dpsi, _ in states:
        _set(mj, model, psi, dpsi)
        potential, kinetic = mj.energies()
        assert kinetic == pytest.approx(model.np.kinetic_energy(psi, dpsi), rel=1e-12)
        assert potential == pytest.approx(model.np.potential_energy(psi), rel=1e-12, abs=1e-12 * scale)
        pots.append(potential)
    # differences between postures (the reference level cancels)
    model_pots = [model.np.potential_energy(psi) for psi, _, _ in states]
    # a difference keeps the rounding of the energies themselves: of max |E| (J, below 1 here; measured 2e-16)
    np.testing.assert_allclose(np.diff(pots), np.diff(model_pots), rtol=0,
                               atol=1e-13 * max(1.0, np.abs(model_pots).max()))
    assert np.ptp(pots) > 1e-3          # the postures really differ in potential energy


# ------------------------------------------------------------------ the hard-constraint solve
def test_closure_bias_equals_jacobian_derivative(case):
    """Jdot qvel from MuJoCo's recursive accelerations equals mj_jacDot(...) @ qvel."""
    _, _, model, mj = case
    for psi, dpsi, _ in _states(model, n=6):
        st = _set(mj, model, psi, dpsi)
        jd = []
        for b in mj.copy_ids:
            jr = np.zeros((3, mj.model.nv))
            mujoco.mj_jacDot(mj.model, mj.data, None, jr, mj.data.xpos[b].copy(), b)
            jd.append(jr @ st.qvel)
        want = np.concatenate([jd[1] - jd[0], jd[2] - jd[0]])
        got = mj.closure_bias()
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-10 * max(1.0, np.abs(want).max()))
        assert np.abs(want).max() > 0.1    # the term is not trivially zero at these rates


def _closure_error(mj, qpos):
    """Largest orientation mismatch between the platform copies at qpos (MuJoCo's kinematics)."""
    d = mj.data
    d.qpos[:] = qpos
    mujoco.mj_kinematics(mj.model, d)
    R1 = d.xmat[mj.copy_ids[0]].reshape(3, 3)
    return max(np.abs(d.xmat[b].reshape(3, 3) - R1).max() for b in mj.copy_ids[1:])


def test_constrained_acceleration_keeps_the_closure_to_second_order(case):
    """q + h qvel + h^2/2 qacc stays closed to O(h^3); without the constraint only to O(h^2)."""
    _, _, model, mj = case
    psi, dpsi, tau = _states(model, n=1, seed=SEED + 1)[0]
    st = _set(mj, model, psi, dpsi)
    qfrc = np.zeros(mj.model.nv)
    qfrc[mj.dof_index[:, 0]] = tau
    qacc, _ = mj.constrained_acceleration(qfrc)
    qacc_free = np.linalg.solve(mj.mass_matrix(), qfrc - mj.data.qfrc_bias)   # loops cut
    steps = [2e-3, 1e-3, 5e-4]
    hard = [_closure_error(mj, st.qpos + h * st.qvel + 0.5 * h**2 * qacc) for h in steps]
    free = [_closure_error(mj, st.qpos + h * st.qvel + 0.5 * h**2 * qacc_free) for h in steps]
    for k in range(2):
        assert 6.0 < hard[k] / hard[k + 1] < 10.0     # third order: halving h divides by 8
        assert 3.0 < free[k] / free[k + 1] < 5.0      # second order: divides by 4
    assert hard[-1] < 1e-3 * free[-1]


def _soft_and_hard_solutions(mj, qfrc):
    """MuJoCo's constraint formulation solved by hand, soft (its efc_R) and hard (R = 0).

    MuJoCo's solver minimises 1/2 |a - a0|_M^2 + 1/2 |J a - aref|_(R^-1)^2 over the equality
    rows (efc_J, efc_R, efc_aref), a0 = M^-1 (qfrc_applied - qfrc_bias). Its hard limit R -> 0
    keeps J a = aref exactly. The weld's three position rows have an identically zero Jacobian
    (the anchors are at O, which no hinge moves), so the hard limit uses the rotation rows only.
    """
    d = mj.data
    M = mj.mass_matrix()
    a0 = np.linalg.solve(M, qfrc - d.qfrc_bias)
    J = mj.equality_jacobian()
    rows = d.efc_type[: d.nefc] == mujoco.mjtConstraint.mjCNSTR_EQUALITY
    R, aref = d.efc_R[: d.nefc][rows], d.efc_aref[: d.nefc][rows]
    soft = a0 + np.linalg.solve(M, J.T @ -np.linalg.solve(J @ np.linalg.solve(M, J.T) + np.diag(R), J @ a0 - aref))
    moving = np.abs(J).sum(axis=1) > 0
    assert moving.sum() == 6 and np.abs(J[~moving]).max() == 0.0
    Jr, ar = J[moving], aref[moving]
    hard = a0 + np.linalg.solve(M, Jr.T @ -np.linalg.solve(Jr @ np.linalg.solve(M, Jr.T), Jr @ a0 - ar))
    return soft, hard, a0


def test_mujoco_solver_uses_the_same_mass_matrix_bias_and_jacobian(case):
    """mj_forward's (soft) qacc is reproduced from mj_fullM, qfrc_bias, qfrc_applied and efc_J.

    This ties the pieces the hard solve takes from MuJoCo to the dynamics MuJoCo itself runs.
    """
    _, _, model, mj = case
    d = mj.data
    try:
        for psi, dpsi, tau in _states(model, n=6):
            _set(mj, model, psi, dpsi)
            qfrc = np.zeros(mj.model.nv)
            qfrc[mj.dof_index[:, 0]] = tau
            d.qfrc_applied[:] = qfrc
            mujoco.mj_forward(mj.model, d)
            soft, _, a0 = _soft_and_hard_solutions(mj, qfrc)
            np.testing.assert_allclose(d.qacc_smooth, a0, rtol=1e-10, atol=1e-10 * np.abs(a0).max())
            np.testing.assert_allclose(d.qacc, soft, rtol=0, atol=1e-10 * np.abs(d.qacc).max())
    finally:
        d.qfrc_applied[:] = 0.0


def test_hard_solve_is_mujocos_constraint_in_its_hard_limit_at_rest(case):
    """At zero rates, the KKT solve equals MuJoCo's own constraint formulation with R = 0.

    (With rates the two differ by design: MuJoCo constrains J qacc and leaves out Jdot qvel,
    whose effect its position/velocity stabilisation corrects over time; the KKT solve keeps it,
    see the second-order test above.)
    """
    _, _, model, mj = case
    d = mj.data
    try:
        for psi, _, tau in _states(model, n=6):
            _set(mj, model, psi, np.zeros(3))
            qfrc = np.zeros(mj.model.nv)
            qfrc[mj.dof_index[:, 0]] = tau
            d.qfrc_applied[:] = qfrc
            mujoco.mj_forward(mj.model, d)
            soft, hard, _ = _soft_and_hard_solutions(mj, qfrc)
            qacc, _ = mj.constrained_acceleration(qfrc)
            np.testing.assert_allclose(hard, qacc, rtol=0, atol=1e-10 * np.abs(qacc).max())
            # MuJoCo's default constraints are soft: the gap is large (tens of percent)
            assert np.linalg.norm(soft - qacc) > 1e-2 * np.linalg.norm(qacc)
    finally:
        d.qfrc_applied[:] = 0.0


# ------------------------------------------------------------------ the cross-check itself
def test_forward_dynamics_matches_mujoco(case):
    """ddpsi of model.forward_dynamics equals MuJoCo's for random states and torques."""
    name, mech, model, mj = case
    errs = []
    for psi, dpsi, tau in _states(model):
        ddpsi_mj = mj.forward_dynamics(psi, dpsi, tau, model.np.ik(psi))
        ddpsi_model = model.np.forward_dynamics(psi, dpsi, tau)
        errs.append(np.linalg.norm(ddpsi_mj - ddpsi_model) / np.linalg.norm(ddpsi_model))
    worst = max(errs)
    # observed max: 1.2e-15 (paper), 1.0e-15 (payload_rotor), 9.3e-16 (mode -1, 1, -1)
    assert worst <= REL_TOL, f"{name}: max relative error {worst:.3g}"
    assert worst <= EXACT_TOL, f"{name}: max relative error {worst:.3g}"


def test_forward_dynamics_matches_mujoco_in_a_batch(case):
    """The batched numpy adapter of the model gives the same ddpsi as MuJoCo."""
    _, _, model, mj = case
    states = _states(model, n=8, seed=SEED + 2)
    psi, dpsi, tau = (np.array([s[k] for s in states]) for k in range(3))
    ddpsi_model = model.np.forward_dynamics(psi, dpsi, tau)
    theta = model.np.ik(psi)
    for k in range(len(states)):
        ddpsi_mj = mj.forward_dynamics(psi[k], dpsi[k], tau[k], theta[k])
        assert np.linalg.norm(ddpsi_mj - ddpsi_model[k]) <= REL_TOL * np.linalg.norm(ddpsi_model[k])


def test_zero_gravity_rest_without_torque_gives_zero_acceleration(paper):
    mech = _payload_mechanism(replace(paper, gravity=np.zeros(3)))
    model, mj = build_model(mech), MujocoShoulder(mech)
    for psi, _, _ in _states(model, n=5):
        zero = np.zeros(3)
        ddpsi_mj = mj.forward_dynamics(psi, zero, zero, model.np.ik(psi))
        assert np.abs(ddpsi_mj).max() < 1e-12
        assert np.abs(model.np.forward_dynamics(psi, zero, zero)).max() < 1e-12
        # ... and a torque does move it (the check above is not vacuous)
        tau = np.array([0.1, -0.2, 0.05])
        ddpsi_mj = mj.forward_dynamics(psi, zero, tau, model.np.ik(psi))
        assert np.abs(ddpsi_mj).max() > 1.0
        np.testing.assert_allclose(ddpsi_mj, model.np.forward_dynamics(psi, zero, tau),
                                   rtol=EXACT_TOL, atol=EXACT_TOL)


def test_cross_check_detects_a_one_percent_payload_error(paper):
    """The comparison has teeth: a model whose payload is 1 % too heavy fails the 1e-3 bound."""
    mech = _payload_mechanism(paper)
    wrong = replace(mech, payload=replace(mech.payload, mass=1.01 * mech.payload.mass))
    model, mj = build_model(wrong), MujocoShoulder(mech)
    errs = []
    for psi, dpsi, tau in _states(model):
        ddpsi_model = model.np.forward_dynamics(psi, dpsi, tau)
        ddpsi_mj = mj.forward_dynamics(psi, dpsi, tau, model.np.ik(psi))
        errs.append(np.linalg.norm(ddpsi_mj - ddpsi_model) / np.linalg.norm(ddpsi_model))
    assert max(errs) > 10 * REL_TOL      # observed 1.9e-2


@pytest.mark.parametrize("path", sorted(PROBLEM.parent.glob("*.toml")), ids=lambda p: p.stem)
def test_every_problem_file_matches_mujoco(path):
    """Each problem's mechanism (friction switched off: MuJoCo gets none) agrees with MuJoCo."""
    mech = load_problem(path).mechanism
    act = mech.actuators
    if act.has_friction:
        mech = mech.with_actuators(replace(act, viscous_friction=np.zeros(3), coulomb_friction=np.zeros(3)))
    model, mj = build_model(mech), MujocoShoulder(mech)
    for psi, dpsi, tau in _states(model, n=8, seed=SEED + 3):
        ddpsi_model = model.np.forward_dynamics(psi, dpsi, tau)
        ddpsi_mj = mj.forward_dynamics(psi, dpsi, tau, model.np.ik(psi))
        assert np.linalg.norm(ddpsi_mj - ddpsi_model) <= EXACT_TOL * np.linalg.norm(ddpsi_model)

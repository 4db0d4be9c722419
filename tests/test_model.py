"""Validation of the model against independent checks (tolerances stated in each test)."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from hypothesis.extra.numpy import arrays

from shoulder_ctrl.errors import ConvergenceError, SingularPostureError
from shoulder_ctrl.lagrange import lagrange_functions
from shoulder_ctrl.mechanism import paper_rod_links

# postures well inside the workspace: within 0.7 rad of home on every Euler angle
posture = arrays(np.float64, 3, elements=st.floats(-0.7, 0.7))
rate = arrays(np.float64, 3, elements=st.floats(-4.0, 4.0))
accel = arrays(np.float64, 3, elements=st.floats(-40.0, 40.0))
fast = settings(max_examples=60, deadline=None)


def random_states(n, seed=0, spread=0.7):
    rng = np.random.default_rng(seed)
    return (rng.uniform(-spread, spread, (n, 3)), rng.uniform(-4, 4, (n, 3)), rng.uniform(-40, 40, (n, 3)))


# ----------------------------------------------------------------------------- kinematics
@fast
@given(posture, arrays(np.float64, 3, elements=st.floats(-0.05, 0.05)))
def test_fk_inverts_ik(paper_model, psi, offset):
    """FK(IK(psi)) = psi from a guess up to 0.05 rad away; tolerance 1e-10 rad."""
    theta = paper_model.np.ik(psi)
    psi_back = paper_model.forward_kinematics(theta, psi + offset)
    assert np.max(np.abs(psi_back - psi)) < 1e-10


def test_fk_batch_and_convergence_error(paper_model):
    psi, _, _ = random_states(50, seed=1)
    theta = paper_model.np.ik(psi)
    assert np.max(np.abs(paper_model.forward_kinematics(theta, psi + 0.03) - psi)) < 1e-10
    # a guess far from every assembly mode (found by search): Newton stalls, and says so
    theta = paper_model.np.ik(np.array([0.3, 0.2, 0.1]))
    with pytest.raises(ConvergenceError, match="forward kinematics did not converge"):
        paper_model.forward_kinematics(theta, np.array([1.5747213082287113, 1.1694253818939933, -2.4697748800635067]))


@fast
@given(posture)
def test_velocity_map_against_finite_differences(paper_model, psi):
    """K(psi) = d theta / d psi against central differences, h = 1e-6: tolerance 1e-7."""
    K = paper_model.np.velocity_map(psi)
    h = 1e-6
    K_fd = np.column_stack([(paper_model.np.ik(psi + h * e) - paper_model.np.ik(psi - h * e)) / (2 * h)
                            for e in np.eye(3)])
    assert np.max(np.abs(K - K_fd)) < 1e-7 * max(1.0, np.abs(K).max())


def test_joint_rates_and_accelerations_against_finite_differences(paper_problem, paper_model):
    """dtheta, ddtheta from the model against time differences of IK along Eq. 27: 1e-6 rel."""
    t = np.linspace(0.1, 1.0, 40)
    h = 1e-4
    psi, dpsi, ddpsi = paper_problem.motion.sample(t)
    th = [np.unwrap(paper_model.np.ik(paper_problem.motion.sample(t + k * h)[0]), axis=0) for k in (-1, 0, 1)]
    dth_fd = (th[2] - th[0]) / (2 * h)
    ddth_fd = (th[2] - 2 * th[1] + th[0]) / h**2
    dth = paper_model.np.joint_rates(psi, dpsi)
    ddth = paper_model.np.joint_accelerations(psi, dpsi, ddpsi)
    assert np.max(np.abs(dth - dth_fd)) < 1e-6 * np.abs(dth).max()
    assert np.max(np.abs(ddth - ddth_fd)) < 1e-4 * np.abs(ddth).max()


def test_ik_home_and_working_mode(paper_model):
    # joint angles (scale pi rad) at the symmetric home posture: zero up to a few eps of that scale
    assert np.allclose(paper_model.np.ik(np.zeros(3)), 0.0, rtol=0, atol=4 * np.finfo(float).eps * np.pi)
    # the home posture of the orthogonal design is perfectly conditioned
    serial, parallel, euler = paper_model.np.singularity_measures(np.zeros(3))
    assert np.allclose(serial, 1.0) and np.isclose(parallel[0], 1.0) and np.isclose(euler[0], 1.0)


def test_posture_check_names_limb_and_kind(paper_model):
    # V_1 = R z = -X when alpha = pi/2, gamma = -pi/2 (any beta): limb 1 is serial-singular;
    # with beta = 0.5 limb 2 stays clear (|U_2 x V_2| = sin 0.5)
    with pytest.raises(SingularPostureError, match=r"serial singularity of limb 1") as err:
        paper_model.check_posture(np.array([[0.0, 0.0, 0.0], [np.pi / 2, 0.5, -np.pi / 2]]))
    assert err.value.limb == 1 and err.value.kind == "serial"
    with pytest.raises(SingularPostureError, match="representation singularity"):
        paper_model.check_posture([0.2, np.pi / 2, 0.1])
    paper_model.check_posture(random_states(100)[0])  # ordinary postures pass


def test_parallel_singularities_lie_on_serial_ones(paper_model):
    """For this orthogonal (Agile Eye) design, minimising the parallel measure from random
    starts always ends on a posture where some limb is also serial-singular (U_i || V_i)."""
    from scipy.optimize import minimize

    def parallel(psi):
        return paper_model.np.singularity_measures(psi)[1][0]

    for x0 in np.random.default_rng(1).uniform(-3, 3, (6, 3)):
        r = minimize(parallel, x0, method="Nelder-Mead", options={"xatol": 1e-10, "fatol": 1e-14, "maxiter": 4000})
        serial, par, _ = paper_model.np.singularity_measures(r.x)
        assert par[0] < 1e-8
        assert serial.min() < 1e-4
        with pytest.raises(SingularPostureError):
            paper_model.check_posture(r.x, euler_tol=0.0)


def test_parallel_check_message(paper_model):
    with pytest.raises(SingularPostureError, match="parallel singularity at posture") as err:
        paper_model.check_posture(np.zeros(3), parallel_tol=1.01)   # home measure is exactly 1
    assert err.value.kind == "parallel"


# ----------------------------------------------------------------------------- dynamics
@fast
@given(posture)
def test_mass_matrix_symmetric_positive_definite(loaded_model, psi):
    M = loaded_model.np.mass_matrix(psi)
    # |M| ~ 2e-2 kg*m^2: rounding of the J^T I J sums is a few tens of eps of |M| (measured: exact)
    assert np.allclose(M, M.T, rtol=0, atol=1e-14 * np.abs(M).max())
    assert np.linalg.eigvalsh(M).min() > 0


@fast
@given(posture, rate, accel)
def test_forward_dynamics_inverts_inverse_dynamics(loaded_model, psi, dpsi, ddpsi):
    """FD(ID(ddpsi)) = ddpsi with rotors, friction and payload: tolerance 1e-9 relative."""
    tau = loaded_model.np.inverse_dynamics(psi, dpsi, ddpsi)
    back = loaded_model.np.forward_dynamics(psi, dpsi, tau)
    assert np.max(np.abs(back - ddpsi)) < 1e-9 * max(1.0, np.abs(ddpsi).max())


def test_newton_euler_agrees_with_lagrange(loaded_model):
    """The model (Newton-Euler + virtual work) against an independent Lagrangian derivation."""
    ref = lagrange_functions(loaded_model.mechanism)
    psi, dpsi, ddpsi = random_states(200, seed=4)
    M_ref = np.stack([np.array(ref["mass_matrix"](p)) for p in psi])
    f_ref = np.stack([np.array(ref["task_forces"](p, v, a)).ravel() for p, v, a in zip(psi, dpsi, ddpsi)])
    M = loaded_model.np.mass_matrix(psi)
    f = loaded_model.np.task_forces(psi, dpsi, ddpsi)
    assert np.max(np.abs(M - M_ref)) < 1e-12 * np.abs(M_ref).max()
    assert np.max(np.abs(f - f_ref)) < 1e-11 * np.abs(f_ref).max()


def test_power_balance_along_random_smooth_motions(loaded_model):
    """tau . dtheta = d(T + E)/dt + friction power along random smooth motions.

    d(T + E)/dt by central differences in time (h = 1e-5 s); tolerance 1e-6 of the power scale.
    A model that mapped forces with tau = J f (the paper's Eq. 25) instead of K^-T f fails this.
    """
    rng = np.random.default_rng(5)
    m = loaded_model
    act = m.mechanism.actuators
    for trial in range(5):
        amp, freq, phase = rng.uniform(0.1, 0.6, 3), rng.uniform(0.5, 3.0, 3), rng.uniform(0, 2 * np.pi, 3)

        def motion(t):
            t = np.asarray(t)[:, None]
            w = 2 * np.pi * freq
            return (amp * np.sin(w * t + phase), amp * w * np.cos(w * t + phase), -amp * w**2 * np.sin(w * t + phase))

        t = np.linspace(0, 1, 50)
        h = 1e-5
        energy = []
        for k in (-1, 1):
            p, v, _ = motion(t + k * h)
            energy.append(m.np.kinetic_energy(p, v) + m.np.potential_energy(p))
        dEdt = (energy[1] - energy[0]) / (2 * h)
        psi, dpsi, ddpsi = motion(t)
        tau = m.np.inverse_dynamics(psi, dpsi, ddpsi)
        dtheta = m.np.joint_rates(psi, dpsi)
        fric = act.viscous_friction * dtheta + act.coulomb_friction * np.tanh(dtheta / act.coulomb_smoothing)
        power = np.sum(tau * dtheta, axis=1)
        scale = np.abs(power).max()
        assert np.max(np.abs(power - np.sum(fric * dtheta, axis=1) - dEdt)) < 1e-6 * scale
        # the paper's mapping tau = J f with J = d psi / d theta = K^-1 breaks the balance
        K = m.np.velocity_map(psi)
        f = m.np.task_forces(psi, dpsi, ddpsi)
        tau_paper = np.einsum("nij,nj->ni", np.linalg.inv(K), f)
        assert np.max(np.abs(np.sum(tau_paper * dtheta, axis=1) - dEdt)) > 1e-2 * scale


def test_energy_conserved_without_torque_or_friction(paper_problem):
    """RK4 of the forward dynamics, tau = 0, no friction, 2 s at dt = 1 ms: |drift| < 1e-7 of max T."""
    import shoulder_ctrl
    from dataclasses import replace
    mech = paper_problem.mechanism
    arm = shoulder_ctrl.RigidBody("arm", 0.5, [0.0, 0.01, -0.08], np.diag([2e-3, 2e-3, 5e-4]))
    m = shoulder_ctrl.build_model(mech.with_payload(arm).with_actuators(
        replace(mech.actuators, rotor_inertia=np.full(3, 1e-6), gear_ratio=np.full(3, 10.0))))
    fd = m.forward_dynamics
    import casadi as ca
    x = ca.SX.sym("x", 6)
    dt = 1e-3

    def f(x):
        return ca.vertcat(x[3:], fd(x[:3], x[3:], ca.DM.zeros(3)))

    k1 = f(x); k2 = f(x + dt / 2 * k1); k3 = f(x + dt / 2 * k2); k4 = f(x + dt * k3)
    step = ca.Function("step", [x], [x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)]).mapaccum(2000)
    x0 = np.array([0.2, -0.1, 0.3, 1.0, -0.5, 0.8])
    traj = np.array(step(x0)).T
    kinetic = m.np.kinetic_energy(traj[:, :3], traj[:, 3:])
    energy = kinetic + m.np.potential_energy(traj[:, :3])
    e0 = m.np.kinetic_energy(x0[:3], x0[3:]) + m.np.potential_energy(x0[:3])
    # drift against the kinetic energy exchanged (E's zero is arbitrary): RK4's h^4 truncation,
    # measured 1.8e-12 J of max T = 9.4e-3 J (x16 per doubling of dt); a wrong force is O(max T)
    assert np.max(np.abs(energy - e0)) < 1e-7 * kinetic.max()
    assert np.ptp(traj[:, 0]) > 0.1  # it really moved


def test_paper_rod_energies_against_model(paper_model):
    """The paper's Eq. 7 kinetic energy of the rods (k1, k2, k3) and Eq. 13-14 potential energy,
    coded here in numpy from the paper with velocities by central differences, against the model.

    The platform term uses 1/2 omega^T I omega (the corrected Eq. 9-11). Tolerance 1e-8 relative.
    """
    l1, l2, l3, rho, rho0, g = 0.08, 0.05, 0.15, 0.63, 2800.0, 9.8
    k1 = 0.5 * rho * (l1 * l2**2 + l2**3 / 3)
    k2 = 0.5 * rho * (2 / 3 * l1**3 + l1**2 * l2 + l1**2 * l3)
    k3 = 0.5 * rho * (l1**2 * l2 + l1 * l2**2)
    m_ac, m_ce = rho * (l1 + l2), rho * (l1 + l3)
    x_ac, y_ac = (l1**2 / 2 + l1 * l2) / (l1 + l2), (l1 * l2 + l2**2 / 2) / (l1 + l2)
    x_ce, y_ce = (l3 * l1 + l1**2 / 2) / (l1 + l3), (l3**2 / 2 + l3 * l1) / (l1 + l3)
    I_p = rho0 * l2**5 / 6
    U = np.eye(3)
    V0 = np.array([[0, 0, 1.0], [1.0, 0, 0], [0, 1.0, 0]])

    def rot(p):
        a, b, c = p
        Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        Ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
        Rx = np.array([[1, 0, 0], [0, np.cos(c), -np.sin(c)], [0, np.sin(c), np.cos(c)]])
        return Rz @ Ry @ Rx

    def axes(p):
        R = rot(p)
        V = (R @ V0.T).T
        W = np.cross(U, V)
        return R, V, W / np.linalg.norm(W, axis=1, keepdims=True)

    psi, dpsi, _ = random_states(30, seed=6)
    h = 1e-6
    for p, v in zip(psi, dpsi):
        (Rm, Vm, Wm), (Rp, Vp, Wp) = axes(p - h * v), axes(p + h * v)
        dV, dW = (Vp - Vm) / (2 * h), (Wp - Wm) / (2 * h)
        omega_hat = (Rp - Rm) / (2 * h) @ rot(p).T
        omega = np.array([omega_hat[2, 1], omega_hat[0, 2], omega_hat[1, 0]])
        T = np.sum(k1 * np.sum(dV * dV, 1) + k2 * np.sum(dW * dW, 1) + k3 * np.sum(dV * dW, 1)) + 0.5 * I_p * omega @ omega
        _, V, W = axes(p)
        E = g * np.sum(m_ac * (x_ac * W[:, 2] + y_ac * V[:, 2]) + m_ce * (x_ce * W[:, 2] + y_ce * U[:, 2]))
        assert abs(paper_model.np.kinetic_energy(p, v) - T) < 1e-8 * T
        assert abs(paper_model.np.potential_energy(p) - E) < 1e-8 * max(abs(E), 1e-3)


def test_rods_equal_rigid_bodies(paper_problem):
    """problems/zhang2015_rigid.toml (links as rigid bodies) reproduces the rod model."""
    from conftest import PROBLEMS
    import shoulder_ctrl
    rigid = shoulder_ctrl.load_problem(PROBLEMS / "zhang2015_rigid.toml").model
    psi, dpsi, ddpsi = random_states(100, seed=7)
    a = paper_problem.model.np.inverse_dynamics(psi, dpsi, ddpsi)
    b = rigid.np.inverse_dynamics(psi, dpsi, ddpsi)
    assert np.max(np.abs(a - b)) < 1e-12 * np.abs(a).max()
    # and the rod bodies have the paper's masses
    frame, conn = paper_rod_links(0.08, 0.05, 0.15, 0.63)
    assert np.isclose(frame.mass, 0.63 * 0.23) and np.isclose(conn.mass, 0.63 * 0.13)


def test_batched_adapters_match_single_calls(loaded_model):
    psi, dpsi, ddpsi = random_states(5, seed=8)
    batch = loaded_model.np.inverse_dynamics(psi, dpsi, ddpsi)
    single = np.stack([loaded_model.np.inverse_dynamics(p, v, a) for p, v, a in zip(psi, dpsi, ddpsi)])
    assert batch.shape == (5, 3) and np.array_equal(batch, single)
    assert loaded_model.np.mass_matrix(psi).shape == (5, 3, 3)
    assert loaded_model.np.kinetic_energy(psi, dpsi).shape == (5,)


def test_compiled_code_matches_virtual_machine(paper_problem, tmp_path, monkeypatch):
    from shoulder_ctrl import build_model
    from shoulder_ctrl.codegen import compiler
    if compiler() is None:
        pytest.skip("no C compiler on this machine")
    monkeypatch.setenv("SHOULDER_CTRL_CACHE", str(tmp_path))
    m = build_model(paper_problem.mechanism)
    psi, dpsi, ddpsi = random_states(300, seed=9)
    vm = m.np.inverse_dynamics(psi, dpsi, ddpsi)
    m.compile(["inverse_dynamics", "mass_matrix"])
    assert m.np._compiled["inverse_dynamics"].class_name() != "SXFunction"
    assert np.max(np.abs(m.np.inverse_dynamics(psi, dpsi, ddpsi) - vm)) < 1e-13 * np.abs(vm).max()
    assert list(tmp_path.glob("inverse_dynamics_*.so"))


def test_public_function_signatures(paper_model):
    expected = {
        "inverse_dynamics": (["psi", "dpsi", "ddpsi"], ["tau"]),
        "forward_dynamics": (["psi", "dpsi", "tau"], ["ddpsi"]),
        "ik": (["psi"], ["theta"]),
        "fk": (["theta", "psi_guess"], ["psi"]),
        "mass_matrix": (["psi"], ["M"]),
        "joint_inertia": (["psi"], ["M_theta"]),
    }
    import casadi as ca
    for name, (ins, outs) in expected.items():
        fn = getattr(paper_model, name)
        assert isinstance(fn, ca.Function)
        assert fn.name_in() == ins and fn.name_out() == outs


def test_joint_inertia_is_kinetic_energy_in_joint_rates(loaded_model):
    """1/2 dtheta^T M_theta dtheta = T: M_theta = K^-T M K^-1 seen from the motors."""
    psi, dpsi, _ = random_states(50, seed=10)
    Mth = loaded_model.np.joint_inertia(psi)
    dth = loaded_model.np.joint_rates(psi, dpsi)
    T = 0.5 * np.einsum("ni,nij,nj->n", dth, Mth, dth)
    assert np.max(np.abs(T - loaded_model.np.kinetic_energy(psi, dpsi))) < 1e-12 * T.max()


# ----------------------------------------------------------------------------- the paper
def test_paper_fig4_rates_reproduced_on_its_grid(paper_problem):
    """Fig. 4 maxima (5.371, 3.628, 4.689 rad/s) come from sampling t = 0:0.05:5 s; the
    continuous maxima are 5.4414, 3.6276 and 3*pi/2 = 4.7124 rad/s."""
    from shoulder_ctrl.analysis import analyze
    coarse = analyze(paper_problem, dt=0.05, duration=5.0).summary()["max_abs_joint_rate"]
    assert np.allclose(np.round(coarse, 3), [5.371, 3.628, 4.689], atol=0, rtol=0)
    fine = analyze(paper_problem, dt=1e-4, duration=2 * np.pi / 6).summary()["max_abs_joint_rate"]
    assert np.allclose(fine, [5.44140, 3.62760, 1.5 * np.pi], atol=2e-5)

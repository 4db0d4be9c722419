"""The general spherical 3-RRR validated on a non-orthogonal design (issue 22 item 4).

``problems/spm_symmetric.toml``: base axes on a 54.74 deg cone, link angles alpha1 = 65 deg and
alpha2 = 80 deg (neither 90 deg, nor equal), working mode -1, links as rigid circular arcs. Each check
below is independent of the model's own derivation:

* the Newton-Euler + virtual-work model against the Lagrangian derivation of ``shoulder_ctrl.lagrange``
  (energies from the body frames as functions of psi alone, Lagrange's equations by AD);
* energy balance along a forward-dynamics integration driven by a torque: the work of tau on dtheta
  equals the change of T + V (the Lagrangian reference's energies), to RK4's truncation error;
* FK o IK = identity over a grid of regular postures, and K = d theta / d psi against central differences;
* MuJoCo's closed chain (``tests/mujoco_shoulder.py``: nine hinges, welded platform copies, the middle
  axis built by its own numpy construction): inverse dynamics solved from MuJoCo's mass matrix, bias
  forces and closure Jacobians against the model's, and forward dynamics likewise;
* the assembly error for a limb that cannot be assembled, and the paper's shoulder with explicit
  90 deg link angles giving the same fingerprint and numbers (and the general formulas, forced at
  90 deg, its closed forms to rounding);
* the workspace command's dexterity on this design.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import shoulder_ctrl
from shoulder_ctrl import build_model, load_problem
from shoulder_ctrl.errors import ProblemFileError
from shoulder_ctrl.lagrange import lagrange_functions
from shoulder_ctrl.model import EULER_TOL, PARALLEL_TOL, SERIAL_TOL

ROOT = Path(__file__).resolve().parents[1]
SPM = ROOT / "problems" / "spm_symmetric.toml"
PAPER = ROOT / "problems" / "zhang2015_shoulder.toml"
#: postures drawn within +-EXTENT rad per Euler angle (the path reaches 0.3 rad); those near a
#: singularity or out of reach (the model's measures below their check_posture tolerances, or NaN) dropped
EXTENT = 0.4


@pytest.fixture(scope="module")
def spm():
    problem = load_problem(SPM)
    problem.model.compile()
    return problem


@pytest.fixture(scope="module")
def loaded(spm):
    """The design with a payload and rotor inertia, so that every body and the rotors act."""
    mech = spm.mechanism
    payload = shoulder_ctrl.RigidBody("payload", 0.3, [0.01, -0.015, 0.04],
                                      [[3e-4, 2e-5, -1e-5], [2e-5, 2.5e-4, 3e-5], [-1e-5, 3e-5, 2e-4]])
    act = replace(mech.actuators, rotor_inertia=np.array([3e-6, 5e-6, 4e-6]), gear_ratio=np.array([8.0, 6.0, 10.0]))
    mech = replace(mech, payload=payload, actuators=act)
    assert mech.link_angles is not None and not mech.actuators.has_friction
    return mech, build_model(mech)


def regular(model, psi):
    """The rows of psi (N, 3) the model would not refuse: reachable and clear of every singularity."""
    serial, parallel, euler = model.np.singularity_measures(psi)
    with np.errstate(invalid="ignore"):
        ok = (serial.min(axis=1) >= SERIAL_TOL) & (parallel >= PARALLEL_TOL) & (euler >= EULER_TOL)
    return psi[ok]


def random_states(model, n, seed):
    rng = np.random.default_rng(seed)
    psi = regular(model, rng.uniform(-EXTENT, EXTENT, (3 * n, 3)))[:n]
    assert len(psi) == n
    return psi, rng.uniform(-3.0, 3.0, (n, 3)), rng.uniform(-30.0, 30.0, (n, 3))


def test_the_design_is_general():
    """The checks below exercise the general formulas: link angles not 90 deg and unequal, axes not orthogonal
    to their platform partners."""
    mech = load_problem(SPM).mechanism
    la = np.degrees(mech.link_angle_pairs)
    np.testing.assert_allclose(la, [[65.0, 80.0]] * 3, rtol=1e-12)
    angle_uv = np.degrees(np.arccos(np.sum(mech.base_axes * mech.platform_axes, axis=1)))
    assert np.all(np.abs(angle_uv - 90.0) > 30.0)              # 48.19 deg


# ------------------------------------------------------------------ second derivation
def test_newton_euler_agrees_with_lagrange(loaded):
    """M and the task forces f of the model against Lagrange's equations on the energies.

    Both are exact for the same rigid bodies, so they differ by rounding: 1e-12 of max |M| and
    1e-11 of max |f| (as tests/test_model.py for the paper's shoulder; f sums products of rates, so one
    decade more)."""
    mech, model = loaded
    ref = lagrange_functions(mech)
    psi, dpsi, ddpsi = random_states(model, 60, seed=4)
    M_ref = np.stack([np.array(ref["mass_matrix"](p)) for p in psi])
    f_ref = np.stack([np.array(ref["task_forces"](p, v, a)).ravel() for p, v, a in zip(psi, dpsi, ddpsi)])
    M = model.np.mass_matrix(psi)
    f = model.np.task_forces(psi, dpsi, ddpsi)
    assert np.max(np.abs(M - M_ref)) < 1e-12 * np.abs(M_ref).max()
    assert np.max(np.abs(f - f_ref)) < 1e-11 * np.abs(f_ref).max()
    # and the energies themselves
    T = model.np.kinetic_energy(psi, dpsi)
    T_ref = np.array([float(ref["kinetic_energy"](p, v)) for p, v in zip(psi, dpsi)])
    np.testing.assert_allclose(T, T_ref, rtol=1e-12)


# ------------------------------------------------------------------ energy balance
def _integrate(model, torque, h, duration):
    """RK4 from rest at home on (psi, dpsi, W): ddpsi = forward_dynamics(psi, dpsi, tau), dW/dt = tau . dtheta,
    tau = torque(t, psi, dpsi). Returns the times, postures, rates and the work W(t) of the torques, J."""
    def rhs(t, x):
        psi, dpsi = x[0:3], x[3:6]
        tau = torque(t, psi, dpsi)
        return np.concatenate([dpsi, model.np.forward_dynamics(psi, dpsi, tau),
                               [tau @ model.np.joint_rates(psi, dpsi)]])

    x = np.zeros(7)
    n = int(round(duration / h))
    out = [x]
    for k in range(n):
        t = k * h
        k1 = rhs(t, x)
        k2 = rhs(t + h / 2, x + h / 2 * k1)
        k3 = rhs(t + h / 2, x + h / 2 * k2)
        k4 = rhs(t + h, x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append(x)
    X = np.array(out)
    return np.arange(n + 1) * h, X[:, 0:3], X[:, 3:6], X[:, 6]


def test_energy_balance_along_a_forward_dynamics_integration(loaded):
    """d/dt (T + V) = tau . dtheta, integrated: the change of T + V (from the Lagrangian reference, which shares
    no dynamics code with the forward dynamics) equals the work of the torques along a zero-friction
    simulated motion. The torque input: the gravity torque of the current posture, a weak joint PD about
    home and three sines (any torque will do; this one keeps the motion regular for the whole second).

    The residual is RK4's truncation error: below 1e-7 of the energy exchanged (the integral of
    |tau . dtheta|) at h = 2 ms, and it falls about 16-fold (fourth order) when h is halved; a model error
    would not fall with h."""
    mech, model = loaded
    ref = lagrange_functions(mech)
    amp, freq, phase = np.array([0.006, -0.004, 0.005]), np.array([1.3, 2.1, 1.7]), np.array([0.2, 1.1, 2.0])
    zero = np.zeros(3)

    def torque(t, psi, dpsi):
        theta, dtheta = model.np.ik(psi), model.np.joint_rates(psi, dpsi)
        return (model.np.inverse_dynamics(psi, zero, zero) - 0.3 * theta - 0.01 * dtheta
                + amp * np.sin(2 * np.pi * freq * t + phase))

    def energy(p, v):
        return float(ref["kinetic_energy"](p, v)) + float(ref["potential_energy"](p))

    errors = []
    for h in (2e-3, 1e-3):
        t, psi, dpsi, work = _integrate(model, torque, h, 1.0)
        model.check_posture(psi)                     # the motion stays regular
        E = np.array([energy(p, v) for p, v in zip(psi, dpsi)])
        power = np.array([torque(tk, p, v) @ model.np.joint_rates(p, v) for tk, p, v in zip(t, psi, dpsi)])
        exchanged = np.sum(np.abs(power[1:] + power[:-1]) / 2) * h
        errors.append(np.max(np.abs((E - E[0]) - work)) / exchanged)
    assert np.ptp(psi, axis=0).max() > 0.05          # it really moved (rad)
    assert errors[0] < 1e-7, errors
    assert 8.0 < errors[0] / errors[1] < 32.0, errors


def test_power_balance_pointwise(loaded):
    """tau . dtheta = d(T + V)/dt at random states, d/dt by central differences along (dpsi, ddpsi) with
    h = 1e-5 s: truncation h^2 |d^3 E / dt^3| and rounding eps |E| / h leave about 1e-9 of the power scale;
    1e-6 as in tests/test_model.py."""
    mech, model = loaded
    ref = lagrange_functions(mech)
    psi, dpsi, ddpsi = random_states(model, 20, seed=7)
    h = 1e-5
    tau = model.np.inverse_dynamics(psi, dpsi, ddpsi)
    power = np.sum(tau * model.np.joint_rates(psi, dpsi), axis=1)

    def energy(p, v):
        return float(ref["kinetic_energy"](p, v)) + float(ref["potential_energy"](p))

    dE = np.array([(energy(p + h * v + h * h / 2 * a, v + h * a) - energy(p - h * v + h * h / 2 * a, v - h * a))
                   / (2 * h) for p, v, a in zip(psi, dpsi, ddpsi)])
    assert np.max(np.abs(power - dE)) < 1e-6 * np.abs(power).max()


# ------------------------------------------------------------------ kinematics
def test_fk_inverts_ik_over_a_grid_of_reachable_postures(spm):
    """FK(IK(psi)) = psi over a 9^3 grid in +-0.4 rad (the regular, reachable points), Newton warm-started
    0.03 rad off; 1e-10 rad (the Newton iteration converges quadratically to rounding)."""
    model = spm.model
    axis = np.linspace(-EXTENT, EXTENT, 9)
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    psi = regular(model, grid)
    assert 0.5 * len(grid) < len(psi) < len(grid)      # some of the box is out of reach or near-singular
    guess = psi + np.random.default_rng(3).uniform(-0.03, 0.03, psi.shape)
    back = model.forward_kinematics(model.np.ik(psi), guess, tol=1e-12)
    assert np.max(np.abs(back - psi)) < 1e-10


def test_velocity_map_against_central_differences(spm):
    """K = d theta / d psi (CasADi AD of the general inverse kinematics) against central differences of ik,
    h = 1e-6 rad: rounding eps pi / h ~ 7e-10 and truncation h^2 |theta'''| / 6 ~ 1e-12 of |K|; 1e-7 of
    max |K| per posture (as tests/test_model.py)."""
    model = spm.model
    psi = random_states(model, 40, seed=11)[0]
    K = model.np.velocity_map(psi)
    h = 1e-6
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        fd = np.angle(np.exp(1j * (model.np.ik(psi + e) - model.np.ik(psi - e)))) / (2 * h)
        err = np.abs(fd - K[:, :, j]).max(axis=1) / np.abs(K).max(axis=(1, 2))
        assert err.max() < 1e-7, (j, err.max())
    # the rates the model uses are K dpsi
    dpsi = np.random.default_rng(12).uniform(-2, 2, psi.shape)
    np.testing.assert_allclose(model.np.joint_rates(psi, dpsi), np.einsum("nij,nj->ni", K, dpsi),
                               rtol=0, atol=1e-13 * np.abs(K).max() * 2)


# ------------------------------------------------------------------ MuJoCo's closed chain
def _mujoco_inverse_dynamics(mj, model, psi, dpsi, ddpsi):
    """tau from MuJoCo: the nine hinge accelerations that give the platform copy 1 the angular acceleration
    E ddpsi + Edot dpsi and keep the loops closed (J qacc = -Jdot qvel), then M qacc + bias = S tau + J^T lambda
    solved for the three base torques and the six constraint moments."""
    from mujoco_shoulder import euler_rate_matrix, euler_rate_matrix_dot
    st = mj.joint_state(psi, dpsi, model.np.ik(psi))
    mj.set_state(st.qpos, st.qvel)
    M = mj.mass_matrix()
    bias = np.array(mj.data.qfrc_bias)
    J = mj.closure_jacobian()
    J1 = mj.body_angular_jacobian(mj.copy_ids[0])
    a0 = mj.body_angular_accelerations(np.zeros(mj.model.nv))         # the copies' Jdot qvel
    omega_dot = euler_rate_matrix(psi) @ ddpsi + euler_rate_matrix_dot(psi, dpsi) @ dpsi
    qacc = np.linalg.solve(np.vstack([J1, J]),
                           np.concatenate([omega_dot - a0[0], -np.concatenate([a0[1] - a0[0], a0[2] - a0[0]])]))
    S = np.zeros((mj.model.nv, 3))
    S[mj.dof_index[:, 0], [0, 1, 2]] = 1.0
    sol = np.linalg.solve(np.hstack([S, J.T]), M @ qacc + bias)
    # the solved accelerations do give the platform the asked angular acceleration
    np.testing.assert_allclose(mj.body_angular_accelerations(qacc)[0], omega_dot, rtol=0,
                               atol=1e-10 * max(1.0, np.abs(omega_dot).max()))
    return sol[:3]


def test_mujoco_closed_chain_inverse_and_forward_dynamics(loaded):
    """The model's inverse and forward dynamics against MuJoCo's closed chain of the same design.

    Both sides are exact rigid-body dynamics (MuJoCo's recursive algorithms on nine hinges; the model's
    Newton-Euler on five bodies), so they agree to rounding: 1e-10 relative (as tests/test_mujoco.py, whose
    observed errors are 1e-15), far below the issue's 1e-3."""
    pytest.importorskip("mujoco")
    from mujoco_shoulder import MujocoShoulder
    mech, model = loaded
    mj = MujocoShoulder(mech)
    psi, dpsi, ddpsi = random_states(model, 16, seed=20240611)
    tau_model = model.np.inverse_dynamics(psi, dpsi, ddpsi)
    id_err, fd_err = [], []
    for k in range(len(psi)):
        tau_mj = _mujoco_inverse_dynamics(mj, model, psi[k], dpsi[k], ddpsi[k])
        id_err.append(np.linalg.norm(tau_mj - tau_model[k]) / np.linalg.norm(tau_model[k]))
        dd_mj = mj.forward_dynamics(psi[k], dpsi[k], tau_model[k], model.np.ik(psi[k]))
        fd_err.append(np.linalg.norm(dd_mj - ddpsi[k]) / np.linalg.norm(ddpsi[k]))
    assert max(id_err) < 1e-10, max(id_err)
    assert max(fd_err) < 1e-10, max(fd_err)


def test_mujoco_check_detects_wrong_link_angles(loaded):
    """The comparison has teeth: MuJoCo built with alpha2 one degree off disagrees far beyond 1e-10."""
    pytest.importorskip("mujoco")
    from mujoco_shoulder import MujocoShoulder
    mech, model = loaded
    la = mech.link_angle_pairs.copy()
    la[:, 1] += np.radians(1.0)
    mj = MujocoShoulder(replace(mech, link_angles=la))
    psi, dpsi, ddpsi = random_states(model, 4, seed=5)
    tau_model = model.np.inverse_dynamics(psi, dpsi, ddpsi)
    errs = []
    for k in range(4):
        try:
            tau_mj = _mujoco_inverse_dynamics(mj, model, psi[k], dpsi[k], ddpsi[k])
        except AssertionError:          # its platform cannot follow the model's: the kinematics disagree
            errs.append(np.inf)
            continue
        errs.append(np.linalg.norm(tau_mj - tau_model[k]) / np.linalg.norm(tau_model[k]))
    assert min(errs) > 1e-4, errs


# ------------------------------------------------------------------ inputs
def _with_mechanism_line(src: Path, tmp_path: Path, line: str, replace_line: str | None = None) -> Path:
    text = src.read_text()
    if replace_line is not None:
        assert replace_line in text
        text = text.replace(replace_line, line)
    else:
        text = text.replace("[mechanism]\n", "[mechanism]\n" + line + "\n", 1)
    out = tmp_path / src.name
    out.write_text(text)
    return out


def test_assembly_error_names_the_limb(tmp_path):
    """Limb 2 given (0.3, 0.3) rad: its cones about U_2 and V_20 (48.19 deg = 0.841 rad apart) cannot meet."""
    bad = _with_mechanism_line(SPM, tmp_path, "link_angles = [[1.1344640137963142, 1.3962634015954636], [0.3, 0.3], "
                               "[1.1344640137963142, 1.3962634015954636]]",
                               replace_line="link_angles = [1.1344640137963142, 1.3962634015954636]")
    with pytest.raises(ProblemFileError) as info:
        load_problem(bad)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(str(bad)) and "mechanism.link_angles" in msg
    assert "limb 2 cannot be assembled at psi = 0" in msg and "[0, 0.6] rad" in msg and "0.841069" in msg


def test_paper_shoulder_with_explicit_right_link_angles_is_the_paper_shoulder(tmp_path):
    """link_angles = [pi/2, pi/2] (one pair or three) is the paper's shoulder: the same fingerprint (so the
    same compiled code) and the same numbers; and the general formulas, forced at 90 deg, give the
    orthogonal closed forms to rounding (1e-12 of scale)."""
    paper = load_problem(PAPER)
    half_pi = repr(float(np.pi / 2))
    states = random_states(paper.model, 20, seed=2)
    want = paper.model.np.inverse_dynamics(*states)
    for line in (f"link_angles = [{half_pi}, {half_pi}]", f"link_angles = [[{half_pi}, {half_pi}]] * 3"):
        if "* 3" in line:
            line = f"link_angles = [[{half_pi}, {half_pi}], [{half_pi}, {half_pi}], [{half_pi}, {half_pi}]]"
        explicit = load_problem(_with_mechanism_line(PAPER, tmp_path, line))
        assert explicit.mechanism.link_angles is None
        assert explicit.mechanism.fingerprint() == paper.mechanism.fingerprint()
        np.testing.assert_array_equal(explicit.model.np.inverse_dynamics(*states), want)
    general = replace(paper.mechanism)
    object.__setattr__(general, "link_angles", np.full((3, 2), np.pi / 2))   # past the normalisation
    g = build_model(general)
    assert general.fingerprint() != paper.mechanism.fingerprint()
    psi = states[0]
    for name, args in (("ik", (psi,)), ("velocity_map", (psi,)), ("mass_matrix", (psi,)),
                       ("inverse_dynamics", states)):
        a, b = getattr(g.np, name)(*args), getattr(paper.model.np, name)(*args)
        assert np.max(np.abs(a - b)) <= 1e-12 * np.abs(b).max(), name


# ------------------------------------------------------------------ workspace
def test_workspace_dexterity_on_the_spm(spm):
    """The workspace command's dexterity on this design: finite and in (0, 1] at every reachable cell of its
    [workspace] cone and along its path and motion; the GCI in (0, 1]; at home below 1 (the design is not
    isotropic there, unlike the orthogonal one)."""
    from shoulder_ctrl.workspace import workspace
    res = workspace(spm)
    assert res.success, res.message
    for m in [res.cone] + [c.measures for c in res.curves]:
        d = m.dexterity[m.reachable]
        assert d.size and np.all(np.isfinite(d)) and np.all((d > 0) & (d <= 1 + 1e-12))
    summary = res.summary()
    assert 0 < summary["cone"]["gci"] <= 1
    assert 0.5 < res.home["dexterity"] < 1 - 1e-3


def test_dexterity_is_the_condition_of_the_omega_to_theta_map(spm):
    """The dexterity the workspace analysis reports is 1 / kappa of d theta / d omega, here built without the
    model's velocity map or the Euler-rate matrix: central differences of ik along small rotations of the
    platform about the fixed axes (R -> Rot(e_j, +-h) R, h = 1e-6 rad; 1e-7 as the K check above)."""
    from shoulder_ctrl.paths import rotation_matrix
    from shoulder_ctrl.workspace import evaluate_orientations, zyx_angles
    from shoulder_ctrl.workspace.geometry import axis_angle
    model = spm.model
    psi = random_states(model, 12, seed=21)[0]
    got = evaluate_orientations(model, psi, links=False).dexterity
    h = 1e-6
    for k, p in enumerate(psi):
        R = rotation_matrix(p)
        J = np.empty((3, 3))
        for j in range(3):
            turn = [axis_angle(np.eye(3)[j][None], np.array([s * h]))[0] for s in (1.0, -1.0)]
            th = [model.np.ik(zyx_angles(q @ R)[0]) for q in turn]
            J[:, j] = np.angle(np.exp(1j * (th[0] - th[1]))) / (2 * h)
        sv = np.linalg.svd(J, compute_uv=False)
        assert got[k] == pytest.approx(sv[-1] / sv[0], rel=1e-7, abs=1e-7)


# ------------------------------------------------------------------ the tuning's survey
def test_tuning_checks_the_gains_over_the_problems_workspace_cone(spm):
    """With a [workspace] table the tuning surveys that cone (its grid, Haar-random orientations, home and the
    motion), not the +-45 deg Euler box chosen for the paper's shoulder. The box reaches this design's
    near-parallel-singular postures, where the joint-space gravity stiffness exceeds the PD's kp by two
    decades and the same gains are unstable: there the check would judge the mechanism, not the gains."""
    import shoulder_ctrl.tuning as T
    from shoulder_ctrl.paths import rotation_matrix
    from shoulder_ctrl.workspace import evaluate_orientations, tilt_torsion_angles
    model = spm.model
    r = T.tune(spm, T.DesignTarget(bandwidth_hz=8.0))
    assert r.design_success, r.design_message
    region = r.survey.region
    assert region is not None and region["kind"] == "cone" and region["max_tilt"] == 0.45
    R = np.array([rotation_matrix(p) for p in r.survey.psi])
    tilt, _, torsion = tilt_torsion_angles(R, region["torsion_axis"])
    assert tilt.max() <= region["max_tilt"] + 1e-9
    lo, hi = region["torsion"]
    assert np.all((torsion >= lo - 1e-9) & (torsion <= hi + 1e-9))
    assert len(r.survey.psi) > 1500 and set(r.survey.source) == {"home", "grid", "random", "trajectory"}
    cone = evaluate_orientations(model, r.survey.psi, links=False)
    assert cone.parallel.min() > 0.15          # relative to home (measured 0.21)

    box = T.workspace_inertia(model, trajectory=spm.motion)                        # the +-45 deg box
    assert box.region is None and box.skipped > 0                                   # some of it out of reach
    rho = np.abs(T.coupled_poles(box.M_theta, box.G_theta, r.friction, r.kp, r.kd, r.target)).max(axis=1)
    bad = rho >= 1
    assert bad.sum() > 10                                                           # measured 76 of 1572
    near = evaluate_orientations(model, box.psi[bad], links=False)
    G_min = np.linalg.eigvalsh(0.5 * (box.G_theta + np.swapaxes(box.G_theta, 1, 2))).min(axis=1)
    assert near.parallel.min() < 0.05 and G_min[bad].min() < -30 * r.kp.max()      # measured 0.023, -255 N*m/rad

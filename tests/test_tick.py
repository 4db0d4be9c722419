"""The composed tick (simulation/tick.py) and the backlash contact (simulation/backlash.py).

* the compiled tick equals the Python reference loop tick by tick, rigid and with backlash, with
  exact state and with encoders;
* one dispatch: ``prepare`` compiles the chunk that ``simulate`` then runs;
* backlash off is exactly the rigid plant (no extra state, the same Functions);
* the backlash model against independent estimates: the static deflection of the dead-zone spring
  (b / 2 + |tau| / k, tau the model's gravity torque), the error floor a motor-side encoder leaves
  (the static equilibrium solved by Newton on the law and the model's gravity alone), and the
  energy balance through the contact (conserved without damping, never rising with it).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from shoulder_ctrl import InputError, codegen, load_problem
from shoulder_ctrl.controllers import ComputedTorque, PDFeedforward, ZeroTorque, default_gains
from shoulder_ctrl.model import build_model
from shoulder_ctrl.simulation import CHUNK, SensorSettings, SimulationSettings, simulate
from shoulder_ctrl.simulation import cache
from shoulder_ctrl.simulation.backlash import CONTACT_HZ, H_OMEGA, backlash_of, contact_substeps
from shoulder_ctrl.simulation.loop import prepare
from shoulder_ctrl.simulation.plant import state_size, substep_function
from shoulder_ctrl.simulation.tick import chunk_entry, dispatch

ROOT = Path(__file__).resolve().parents[1]
GAP = np.radians(0.8)          # the catalogue's GP 32 C backlash at the output
N, J_REFLECTED = 23.04, 0.0072  # its ratio and the reflected rotor + gear inertia, kg*m^2 (issue 20)


@pytest.fixture(scope="module")
def problem():
    return load_problem(ROOT / "problems" / "zhang2015_shoulder.toml")


def _geared(problem, **extra):
    act = replace(problem.mechanism.actuators, rotor_inertia=np.full(3, J_REFLECTED / N ** 2),
                  gear_ratio=np.full(3, N), max_torque=np.full(3, 1.0), **extra)
    return build_model(problem.mechanism.with_actuators(act)).compile()


@pytest.fixture(scope="module")
def rigid(problem):
    return _geared(problem)


@pytest.fixture(scope="module")
def loose(problem):
    return _geared(problem, backlash=np.full(3, GAP))


class _Hold:
    """A reference at rest at one posture."""

    def __init__(self, psi, duration):
        self.psi, self.duration = np.asarray(psi, float), duration

    def sample(self, t):
        n = len(np.atleast_1d(t))
        return np.tile(self.psi, (n, 1)), np.zeros((n, 3)), np.zeros((n, 3))


ENCODERS = SensorSettings("encoders", counts_per_rev=4096, noise_std=2e-5, delay_ticks=1, velocity_cutoff=150.0,
                          seed=3)


@pytest.mark.parametrize("plant_name", ["rigid", "loose"])
@pytest.mark.parametrize("sensors", [SensorSettings(), ENCODERS], ids=["exact", "encoders"])
def test_compiled_tick_equals_the_python_reference_tick_by_tick(problem, rigid, loose, plant_name, sensors):
    """The compiled chunk of the composed tick and the Python loop (Python sensors, controller.torque,
    the compiled RK4 substep) give the same ticks. Both run the same operations on the same numbers
    (the estimator's Newton FK in numpy against its generated rootfinder, the law through CSE), so
    they agree to rounding: allowed 1e-12 of each signal's scale. The estimator's rates differ by a
    few ulp between the two (the velocity map's products in another order), which the rigid loop
    keeps at that size; the backlash contact amplifies any such difference (whether a tick's substep
    lands before or after an impact): there each signal may also differ by 10 x what a 1 ulp change of
    the initial offset alone makes the Python loop itself differ (measured 1.1e-10 rad in psi and
    7e-8 rad/s in dpsi for 0.4 s; compiled against Python 4.2e-11 rad and 2.7e-8 rad/s)."""
    plant = {"rigid": rigid, "loose": loose}[plant_name]
    pd = PDFeedforward(rigid, *default_gains(rigid, "pd_feedforward"))

    def run(method, offset=(0.02, -0.01, 0.01)):
        return simulate(rigid, pd, problem.motion, SimulationSettings(duration=0.4, method=method, sensors=sensors,
                                                                      initial_offset=offset), plant_model=plant)

    a, b = run("compiled"), run("python")
    assert a.success and b.success and (a.method, b.method) == ("compiled", "python")
    names = ["psi", "dpsi", "psi_est", "dpsi_est", "tau_cmd", "tau"] + (["motor"] if plant is loose else [])
    ulp = run("python", (np.nextafter(0.02, 1.0), -0.01, 0.01)) if plant is loose else None
    for name in names:
        x, y = getattr(a, name), getattr(b, name)
        atol = 1e-12 * np.abs(y).max()
        if ulp is not None:
            atol = max(atol, 10 * np.abs(getattr(ulp, name) - y).max())
        np.testing.assert_allclose(x, y, rtol=0, atol=atol, err_msg=name)
    assert (a.motor is None) == (plant is rigid)
    if plant is loose:              # the gap matters: it moves the trajectory
        r = simulate(rigid, pd, problem.motion, SimulationSettings(duration=0.4, sensors=sensors,
                                                                   initial_offset=(0.02, -0.01, 0.01)),
                     plant_model=rigid)
        assert np.abs(r.psi - a.psi).max() > 1e-3


def test_backlash_off_is_the_rigid_plant(problem, rigid):
    """A zero gap is no backlash: 9 states, the same RK4 substep, the same fingerprint."""
    zero = _geared(problem, backlash=np.zeros(3))
    assert backlash_of(zero) is None and state_size(zero) == state_size(rigid) == 9
    assert substep_function(zero).serialize() == substep_function(rigid).serialize()
    assert zero.mechanism.fingerprint() == rigid.mechanism.fingerprint()


def test_one_dispatch_prepare_compiles_what_simulate_runs(problem, loose):
    """``prepare`` and ``simulate`` ask one dispatch: the substeps raised for the contact, and the chunk
    prepare compiled is the one simulate finds (no second build)."""
    ct = ComputedTorque(loose, 900.0, 60.0)
    s = SimulationSettings(duration=0.2)
    path = dispatch(loose, ct, s, loose.mechanism.actuators.max_torque)
    S = contact_substeps(loose, s.dt)
    bl = backlash_of(loose)
    assert path.method == "compiled" and path.settings.substeps == path.shape.substeps == S
    assert bl.omega_max * s.dt / S <= H_OMEGA < bl.omega_max * s.dt / (S - 1)
    key = chunk_entry(loose, loose, ct, path.shape, CHUNK)[0]
    prepare(loose, [(ct, s, None)])
    entry = cache._FUN_CACHE[loose][key]
    r = simulate(loose, ct, problem.motion, s)
    assert r.success and r.settings["substeps"] == S
    assert cache._FUN_CACHE[loose][key] is entry
    with pytest.raises(InputError, match="sampling = 'continuous' needs a plant without backlash"):
        dispatch(loose, ct, SimulationSettings(sampling="continuous"), loose.mechanism.actuators.max_torque)
    with pytest.raises(InputError, match=r"substeps = \d+ \(raised from 1 to resolve the backlash contact\)"):
        s.integration_steps(1e6, substeps=S)


def test_default_contact_is_the_documented_frequency(loose):
    """k = J_eff (2 pi f_c)^2 with J_eff the reduced inertia at psi = 0, c = 2 zeta sqrt(k J_eff)."""
    bl = backlash_of(loose)
    J_link = np.diag(loose.np.joint_inertia(np.zeros(3)).reshape(3, 3)) - J_REFLECTED
    J_eff = J_REFLECTED * J_link / (J_REFLECTED + J_link)
    np.testing.assert_allclose(np.sqrt(bl.stiffness / J_eff) / (2 * np.pi), CONTACT_HZ, rtol=1e-12)
    np.testing.assert_allclose(bl.damping / (2 * np.sqrt(bl.stiffness * J_eff)), 0.2, rtol=1e-12)
    np.testing.assert_array_equal(bl.gap, GAP)


def test_backlash_needs_a_motor_side_inertia(problem):
    act = replace(problem.mechanism.actuators, backlash=np.full(3, GAP))
    plant = build_model(problem.mechanism.with_actuators(act))
    with pytest.raises(InputError, match=r"actuators.backlash\[0\] = 0.0139626 rad needs a motor-side inertia: "
                       r"rotor_inertia\[0\] x gear_ratio\[0\]\^2 = 0 kg\*m\^2: must be > 0"):
        backlash_of(plant)


PSI_HOLD = (0.3, -0.2, 0.15)


def test_static_deflection_of_the_gap_is_half_the_gap_plus_torque_over_stiffness(rigid, loose):
    """Held at rest with exact state, the motor side sits where the dead-zone spring transmits the
    gravity torque: theta_m - theta = sign(tau) (b / 2 + |tau| / k), tau = ID(psi, 0, 0) (the model's
    gravity at the joints; the damper carries nothing at rest). Independent of the simulator's
    contact code: only the model's inverse dynamics and the gap's two numbers."""
    pd = PDFeedforward(rigid, *default_gains(rigid, "pd_feedforward"))
    r = simulate(rigid, pd, _Hold(PSI_HOLD, 2.0), SimulationSettings(initial_offset=(0.01, 0.0, -0.01)),
                 plant_model=loose)
    assert r.success
    bl = backlash_of(loose)
    psi, theta = r.psi[-1], rigid.np.ik(r.psi[-1])
    tau = rigid.np.inverse_dynamics(psi, np.zeros(3), np.zeros(3))
    want = np.sign(tau) * (bl.gap / 2 + np.abs(tau) / bl.stiffness)
    got = np.angle(np.exp(1j * (r.motor[-1, 0:3] - theta)))
    assert np.all(np.abs(tau) > 1e-3)         # every joint loaded: each contact closed on its side
    np.testing.assert_allclose(got, want, rtol=1e-6)
    np.testing.assert_allclose(r.tau[-1], tau, rtol=1e-6)
    np.testing.assert_allclose(psi, PSI_HOLD, atol=1e-9)   # the joint-side PD holds the joint itself


def test_error_floor_with_the_encoder_on_the_motor_is_the_static_equilibrium(rigid, loose):
    """With the encoder on the motor the PD servoes the motor side, and the joint settles off the
    reference by the gap's deflection and the gravity change it causes. The prediction solves the
    statics alone by Newton (law(theta_m) = tau_g(fk(theta)), theta = theta_m - sign(tau)(b/2 + |tau|/k),
    the law and the model's gravity, no dynamics); the simulated floor agrees to 1e-6 of itself."""
    kp, kd = default_gains(rigid, "pd_feedforward")
    pd = PDFeedforward(rigid, kp, kd)
    s = SimulationSettings(sensors=SensorSettings("encoders", counts_per_rev=0), initial_offset=(0.01, 0.0, -0.01))
    r = simulate(rigid, pd, _Hold(PSI_HOLD, 2.0), s, plant_model=loose)
    assert r.success
    bl = backlash_of(loose)
    theta_ref = rigid.np.ik(np.asarray(PSI_HOLD))
    tau_ff = rigid.np.inverse_dynamics(np.asarray(PSI_HOLD), np.zeros(3), np.zeros(3))

    def residual(theta):          # the joint side at rest: law at theta_m(theta) = gravity at theta
        psi = rigid.forward_kinematics(theta, np.asarray(PSI_HOLD))
        tau_g = rigid.np.inverse_dynamics(psi, np.zeros(3), np.zeros(3))
        theta_m = theta + np.sign(tau_g) * (bl.gap / 2 + np.abs(tau_g) / bl.stiffness)
        return tau_ff + kp * (theta_ref - theta_m) - tau_g
    theta = theta_ref.copy()
    for _ in range(20):           # Newton with a finite-difference Jacobian (smooth: no contact opens)
        f = residual(theta)
        Jf = np.column_stack([(residual(theta + 1e-7 * e) - f) / 1e-7 for e in np.eye(3)])
        theta = theta - np.linalg.solve(Jf, f)
    assert np.abs(residual(theta)).max() < 1e-12
    floor = theta - theta_ref
    got = rigid.np.ik(r.psi[-1]) - theta_ref
    assert np.abs(floor).min() > 0.5 * GAP / 2          # the floor is the gap's size, not rounding
    np.testing.assert_allclose(got, floor, rtol=1e-6)


def _energy(plant, r):
    """The two-inertia system's energy: link + gravity (the model's minus its rotors at the joint
    rates), the rotors at the motor rates, the contact springs."""
    bl = backlash_of(plant)
    theta, dtheta = plant.np.ik(r.psi), plant.np.joint_rates(r.psi, r.dpsi)
    link = (plant.np.kinetic_energy(r.psi, r.dpsi) + plant.np.potential_energy(r.psi)
            - 0.5 * (bl.inertia * dtheta ** 2).sum(1))
    delta = np.angle(np.exp(1j * (r.motor[:, 0:3] - theta)))
    e = delta - np.clip(delta, -bl.gap / 2, bl.gap / 2)
    return link + 0.5 * (bl.inertia * r.motor[:, 3:6] ** 2).sum(1) + 0.5 * (bl.stiffness * e ** 2).sum(1), e


def test_energy_through_the_contact(problem, rigid, loose):
    """The energy balance of the two-inertia system through the contact.

    Without drive torque, friction or damping the energy is conserved through the impacts of a free
    fall (0.3 s, before the mechanism falls through a singular posture), to the RK4 error at the
    contact's kinks: 1.0e-4 of it at the default substeps, 1e-5 at four times as many. With the
    damper, under a PD holding a posture (the torque is held over each tick, so the drive's work in a
    tick is exactly tau . (theta_m(k+1) - theta_m(k))), the dissipated energy work - change of energy
    is >= 0 at every tick to rounding (the contact pushes, never pulls) and takes most of the work."""
    free = _geared(problem, backlash=np.full(3, GAP), backlash_damping=np.zeros(3))
    spread = []
    for S in (None, 4 * contact_substeps(free, 1e-3)):
        s = SimulationSettings(duration=0.3, initial_rate_offset=(0.5, -0.3, 0.2), **({} if S is None else
                                                                                       {"substeps": S}))
        r = simulate(rigid, ZeroTorque(rigid), problem.motion, s, plant_model=free)
        E, e = _energy(free, r)
        assert r.success and (np.abs(e) > 0).mean() > 0.01       # the contacts close
        spread.append((E.max() - E.min()) / E[0])
    assert spread[0] < 2e-4 and spread[1] < 0.3 * spread[0]
    pd = PDFeedforward(rigid, *default_gains(rigid, "pd_feedforward"))
    r = simulate(rigid, pd, _Hold(PSI_HOLD, 1.0), SimulationSettings(initial_offset=(0.05, -0.04, 0.03)),
                 plant_model=loose)
    assert r.success
    E, e = _energy(loose, r)
    work = (r.tau[:-1] * np.diff(r.motor[:, 0:3], axis=0)).sum(1)
    dissipated = work - np.diff(E)
    assert (e == 0).mean() > 0.1 and (np.abs(e) > 0).mean() > 0.1     # the gaps open and close
    assert dissipated.min() > -1e-12 * np.abs(work).max()
    assert dissipated.sum() > 0.5 * np.abs(work).sum()


@pytest.mark.skipif(codegen.compiler() is None, reason="no C compiler: the QP loop cannot be compiled")
def test_qp_c_loop_runs_the_same_backlash_plant(problem, rigid, loose):
    """The QP law's C loop generates the same actuation (plant_step_function of the 15-state plant):
    it equals the Python loop to the QP test's tolerances (OSQP solves to 1e-7; 1e-8 N*m, 1e-9 rad)."""
    from shoulder_ctrl.controllers import QPComputedTorque
    qp = QPComputedTorque(rigid, 900.0, 60.0)
    s = SimulationSettings(duration=0.3, initial_offset=(0.02, -0.01, 0.01))
    c = simulate(rigid, qp, problem.motion, s, plant_model=loose)
    py = simulate(rigid, qp, problem.motion, replace(s, method="python"), plant_model=loose)
    assert (c.method, py.method) == ("compiled_qp", "python") and c.success and py.success
    assert c.motor.shape == py.motor.shape == (300, 6)
    assert np.abs(c.tau_cmd - py.tau_cmd).max() <= 1e-8
    assert np.abs(c.psi - py.psi).max() <= 1e-9 and np.abs(c.motor - py.motor).max() <= 1e-9

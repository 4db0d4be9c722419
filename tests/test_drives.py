"""Drives (issue 20): the drive model, [drives] in problem files, and the drive in the plan, the tuning
plant and the simulated plant; the direct drive reproduces the problem's [actuators] exactly."""

import dataclasses
import math
import re
from pathlib import Path

from dataclasses import replace

import numpy as np
import pytest

from shoulder_ctrl.drives import (Drive, delivered_torque, drive_from_catalog, drives_actuators,
                                  drives_from_actuators)
from shoulder_ctrl.errors import InputError, ProblemFileError
from shoulder_ctrl.mechanism import Actuators
from shoulder_ctrl.motors.catalog import load_catalog
from shoulder_ctrl.problem import load_problem
from conftest import PAPER_PROBLEM

MOTOR = "maxon-EC45flat-50W-18V-651606"
GEAR = "maxon-GP32C-166936"


def problem_text(drives: str, *, gravity: bool = True, actuators: bool = False, timing: bool = True,
                 counts: bool = True) -> str:
    """The paper's problem file with its [actuators] replaced by ``drives`` (a [drives] text); without
    ``counts`` its [sensors] counts_per_rev is dropped."""
    text = PAPER_PROBLEM.read_text()
    if not counts:
        text = re.sub(r"(?m)^counts_per_rev = .*$", "", text)
    sections = re.split(r"(?m)^(?=\[)", text)
    keep = [s for s in sections if not (s.startswith("[actuators]") and not actuators)
            and not (s.startswith("[timing]") and not timing)]
    text = "".join(keep)
    if not gravity:
        text = re.sub(r"(?m)^gravity = .*$", "gravity = [0.0, 0.0, 0.0]", text)
    return text + "\n" + drives + "\n"


def write(tmp_path: Path, text: str, name: str = "p.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.fixture(scope="module")
def catalog():
    return load_catalog()


# ------------------------------------------------------------------------------------- the model
def test_direct_drive_is_the_actuators_exactly():
    d = Drive.direct(0.3, 6.0)
    assert (d.ratio, d.efficiency, d.reflected_inertia, d.backlash) == (1.0, 1.0, 0.0, 0.0)
    act = drives_actuators([d] * 3)
    ref = Actuators(np.full(3, 0.3), np.full(3, 6.0))
    for f in dataclasses.fields(Actuators):
        a, b = getattr(act, f.name), getattr(ref, f.name)
        assert (a is None and b is None) or np.array_equal(a, b), f.name


def test_a_problem_without_drives_keeps_its_actuators_and_its_fingerprint(tmp_path):
    paper = load_problem(PAPER_PROBLEM)
    assert not paper.drives_given
    act = paper.actuators
    assert act.efficiency is None and act.encoder_gear_ratio is None and act.envelope_torque is None
    # the fingerprint of the same mechanism with a plain Actuators (as before drives existed)
    plain = Actuators(np.full(3, 0.3), np.full(3, 6.0))
    assert paper.mechanism.fingerprint() == paper.mechanism.with_actuators(plain).fingerprint()
    assert [d.joint_peak_torque for d in paper.drives] == [0.3] * 3
    assert [d.joint_max_speed for d in paper.drives] == [6.0] * 3
    # the same problem given as three direct drives by numbers plans, tunes and simulates the same plant
    same = load_problem(write(tmp_path, problem_text("[drives]\nmotor_peak_torque = 0.3\nmotor_max_speed = 6.0")))
    assert same.drives_given
    assert same.mechanism.fingerprint() == paper.mechanism.fingerprint()
    for f in dataclasses.fields(Actuators):
        a, b = getattr(same.actuators, f.name), getattr(act, f.name)
        assert (a is None and b is None) or np.array_equal(a, b), f.name


def test_drives_from_actuators_reproduce_geared_actuators():
    act = Actuators(np.array([0.5, 1.0, 2.0]), np.array([3.0, 4.0, 5.0]), rotor_inertia=np.array([1e-5, 0, 2e-5]),
                    gear_ratio=np.array([1.0, 10.0, 50.0]), viscous_friction=np.array([0.01, 0.0, 0.02]))
    back = drives_actuators(drives_from_actuators(act))
    np.testing.assert_allclose(back.max_torque, act.max_torque, rtol=1e-15)
    np.testing.assert_allclose(back.max_speed, act.max_speed, rtol=1e-15)
    np.testing.assert_allclose(back.reflected_inertia, act.reflected_inertia, rtol=1e-15)
    assert np.array_equal(back.viscous_friction, act.viscous_friction)


def test_catalogue_drive_numbers(catalog):
    """The joint limits and reflected inertia of the issue's pick, from the rows' own values."""
    m, g = catalog.motor(MOTOR), catalog.gearhead(GEAR)
    d = drive_from_catalog(catalog, MOTOR, GEAR)
    N, eta = g.get("ratio"), g.get("efficiency")
    assert (d.ratio, d.efficiency, d.backlash) == (N, eta, g.get("backlash_rad"))
    # the motor row has no peak torque: its stall torque is the peak (as the sizing checks take it)
    assert math.isnan(m.get("peak_torque_Nm")) and any("stall" in n for n in d.notes)
    assert d.joint_peak_torque == min(N * eta * m.get("stall_torque_Nm"), g.get("max_intermittent_torque_Nm"))
    assert d.joint_peak_torque == 3.75                                      # the gear's rating binds
    assert d.joint_continuous_torque == min(N * eta * m.get("nominal_torque_Nm"), g.get("max_continuous_torque_Nm"))
    assert d.joint_max_speed == min(m.get("max_speed_rad_s"), g.get("max_input_speed_rad_s")) / N
    assert d.reflected_inertia == pytest.approx(N**2 * (m.get("rotor_inertia_kgm2") + g.get("inertia_kgm2")), rel=1e-15)
    assert d.reflected_inertia == pytest.approx(0.0072, rel=0.01)           # the figure
    assert d.encoder_ratio == N and d.joint_counts_per_rev(4096) == 4096 * N
    direct = drive_from_catalog(catalog, MOTOR, "direct")
    assert (direct.ratio, direct.efficiency, direct.gear_inertia) == (1.0, 1.0, 0.0)
    assert direct.joint_peak_torque == m.get("stall_torque_Nm")


def test_voltage_line(catalog):
    """tau_max(w) = N eta k_t (U - k_t N w) / R: at rest the stall torque, zero at the no-load speed."""
    m = catalog.motor(MOTOR)
    d = drive_from_catalog(catalog, MOTOR, GEAR, supply_voltage=12.0)
    kt, R, N, eta = m.get("torque_constant_Nm_A"), m.get("terminal_resistance_ohm"), d.ratio, d.efficiency
    w = np.array([0.0, 1.0, 5.0])
    np.testing.assert_allclose(d.voltage_torque(w), N * eta * kt * (12.0 - kt * N * w) / R, rtol=1e-14)
    assert d.voltage_torque(d.joint_no_load_speed) == pytest.approx(0.0, abs=1e-12 * d.joint_stall_torque)
    act = drives_actuators([d] * 3)
    assert np.all(act.max_speed < act.no_load_speed)
    from shoulder_ctrl.timing.limits import Limits
    lim = Limits.from_actuators(act)
    np.testing.assert_allclose(lim.available_torque(np.full((1, 3), 5.0))[0],
                               np.minimum(act.max_torque, d.voltage_torque(5.0)), rtol=1e-14)
    nominal = drive_from_catalog(catalog, MOTOR, GEAR, supply_voltage="nominal")
    assert nominal.supply_voltage == m.get("nominal_voltage_V")


def test_drive_validation_messages():
    with pytest.raises(InputError, match=r"efficiency = 1.5: must lie in \(0, 1\]"):
        Drive(1.0, 100.0, efficiency=1.5)
    with pytest.raises(InputError, match="encoder = 'shaft': must be 'motor' or 'joint'"):
        Drive(1.0, 100.0, encoder="shaft")
    with pytest.raises(InputError, match="needs torque_constant and resistance"):
        Drive(1.0, 100.0, supply_voltage=24.0)


def test_catalogue_row_lacking_a_needed_value(catalog):
    # an unpublished value the row states an assumption for is taken as the sizing takes it, and noted
    d = drive_from_catalog(catalog, MOTOR, "harmonicdrive-CSF-17-50-2UH")
    row = next(g for g in catalog.gearheads if g.id == "harmonicdrive-CSF-17-50-2UH")
    assert "efficiency" in row.unpublished and d.efficiency == row.value_or_assumed("efficiency")
    assert any(n.startswith("gearhead.efficiency unpublished: assumed") for n in d.notes)
    bare = dataclasses.replace(catalog, gearheads=tuple(dataclasses.replace(g, assumed={}) if g is row else g
                                                        for g in catalog.gearheads))
    with pytest.raises(InputError, match=r"gearhead 'harmonicdrive-CSF-17-50-2UH'.*efficiency: not given"):
        drive_from_catalog(bare, MOTOR, "harmonicdrive-CSF-17-50-2UH")
    with pytest.raises(InputError, match=r"did you mean 'maxon-GP32C-166936'"):
        drive_from_catalog(catalog, MOTOR, "maxon-GP32C-16693")


# ------------------------------------------------------------------------------------- [drives]
def test_drives_table_by_ids_and_per_joint(tmp_path, catalog):
    p = load_problem(write(tmp_path, problem_text(f'[drives]\nmotor = "{MOTOR}"\ngearhead = "{GEAR}"\n'
                                                  'encoder = "joint"\ncounts_per_rev = 16384', timing=False,
                                                  counts=False)))
    d = drive_from_catalog(catalog, MOTOR, GEAR, encoder="joint", counts_per_rev=16384.0)
    assert p.drives == (d,) * 3
    np.testing.assert_array_equal(p.actuators.max_torque, [3.75] * 3)
    np.testing.assert_array_equal(p.actuators.reflected_inertia, [d.reflected_inertia] * 3)
    np.testing.assert_array_equal(p.actuators.efficiency, [0.75] * 3)
    np.testing.assert_array_equal(p.actuators.encoder_ratio, [1.0] * 3)       # the encoder is on the joint
    assert p.sensing.counts_per_rev == (16384.0,) * 3
    np.testing.assert_allclose(p.actuators.encoder_resolution(16384), 2 * np.pi / 16384, rtol=1e-15)
    rows = "\n".join(f"[[drives]]\nmotor_peak_torque = {t}\nmotor_max_speed = 100\nratio = {n}\nefficiency = 0.9"
                     for t, n in ((0.1, 10), (0.2, 20), (0.3, 1)))
    q = load_problem(write(tmp_path, problem_text(rows), "q.toml"))
    np.testing.assert_allclose(q.actuators.max_torque, [0.9, 3.6, 0.27], rtol=1e-15)
    np.testing.assert_allclose(q.actuators.max_speed, [10.0, 5.0, 100.0], rtol=1e-15)
    np.testing.assert_allclose(q.actuators.encoder_ratio, [10, 20, 1])          # encoders on the motors


@pytest.mark.parametrize("drives, match", [
    ('[drives]\nmotor = "maxon-EC45flat-50W-18V-65160"',
     r"drives\.motor = 'maxon-EC45flat-50W-18V-65160': not in the catalogue .*did you mean 'maxon-EC45flat-50W-18V-651606'"),
    (f'[drives]\nmotor = "{MOTOR}"\ngearhead = "maxon-GP32C"', r"drives\.gearhead = 'maxon-GP32C': not in the catalogue"),
    (f'[drives]\nmotor = "{MOTOR}"\nratio = 10', r"drives\.ratio = 10: the catalogue's motor and gearhead give it"),
    ('[drives]\nmotor_max_speed = 10', r"drives\.motor_peak_torque: required key is missing"),
    ('[drives]\nmotor_peak_torque = 1\nmotor_max_speed = 10\nefficiency = 1.2', r"drives\.efficiency = 1\.2: must be <= 1"),
    ('[drives]\nmotor_peak_torque = 1\nmotor_max_speed = 10\nencoder = "shaft"', r"drives\.encoder = 'shaft': must be one of"),
    ('[drives]\nmotor_peak_torque = 1\nmotor_max_speed = 10\nsupply_voltage = 24',
     r"drives\.supply_voltage = 24(\.0)?: the voltage envelope needs torque_constant"),
    ('[drives]\nmotor_peak_torque = 1\nmotor_max_speed = 10\ngearhead = "x"', r"drives\.gearhead = 'x': needs motor ="),
    ('[drives]\nmotor_peak_torque = 1\nmotor_max_speed = 10\nratoi = 3', r"drives\.ratoi: unknown key"),
    ('[[drives]]\nmotor_peak_torque = 1\nmotor_max_speed = 10', r"drives: 1 \[\[drives\]\] tables: must be one \[drives\] table"),
])
def test_drives_table_errors(tmp_path, drives, match):
    with pytest.raises(ProblemFileError, match=match) as err:
        load_problem(write(tmp_path, problem_text(drives)))
    assert "\n" not in str(err.value)


def test_drives_and_actuators_and_sensors_do_not_overlap(tmp_path):
    d = "[drives]\nmotor_peak_torque = 1\nmotor_max_speed = 10"
    with pytest.raises(ProblemFileError, match=r"actuators\.max_torque = 0\.3: the \[drives\] table gives it"):
        load_problem(write(tmp_path, problem_text(d, actuators=True)))
    with pytest.raises(ProblemFileError, match=r"sensors\.counts_per_rev = 16384: \[drives\] gives counts_per_rev too"):
        load_problem(write(tmp_path, problem_text(d + "\ncounts_per_rev = 4096")))
    ok = load_problem(write(tmp_path, problem_text(d + "\n[actuators]\nmax_acceleration = 50")))
    np.testing.assert_array_equal(ok.actuators.max_acceleration, [50.0] * 3)


# ------------------------------------------------------------------------------------- the dynamics
def test_joint_inertia_is_link_inertia_plus_reflected_inertia(tmp_path, catalog):
    """M_theta(drive) - M_theta(links only) = diag(N^2 (J_m + J_g)), the task-space M by K^T diag K."""
    link = load_problem(PAPER_PROBLEM).model
    text = "\n".join(f'[[drives]]\nmotor = "{MOTOR}"\ngearhead = "{g}"' for g in (GEAR, "maxon-GP32A-166167", "direct"))
    drive = load_problem(write(tmp_path, problem_text(text, timing=False)))
    J = np.array([d.reflected_inertia for d in drive.drives])
    assert len(set(J)) == 3 and J.min() > 0
    psi = np.random.default_rng(3).uniform(-0.5, 0.5, (40, 3))
    Mt_d, Mt_l = drive.model.np.joint_inertia(psi), link.np.joint_inertia(psi)
    diff = Mt_d - Mt_l
    scale = np.abs(Mt_d).max()
    np.testing.assert_allclose(diff, np.broadcast_to(np.diag(J), diff.shape), rtol=0, atol=1e-13 * scale)
    # the link inertia alone is what the issue quotes (the reflected inertia is 3-6x of it for the pick)
    assert 1e-3 < np.diagonal(Mt_l, axis1=1, axis2=2).max() < 3e-3
    K = link.np.velocity_map(psi)
    np.testing.assert_allclose(drive.model.np.mass_matrix(psi) - link.np.mass_matrix(psi),
                               np.einsum("nji,j,njk->nik", K, J, K), rtol=0,
                               atol=1e-13 * np.abs(drive.model.np.mass_matrix(psi)).max())


# ------------------------------------------------------------------------------------- the plan
def _plan(problem):
    from shoulder_ctrl import timing
    res = timing.plan(problem, "topp")
    assert res.success, res.message
    return res.duration_s


def test_plan_scales_as_the_drive_limits_predict(tmp_path):
    """Without gravity, torque-limited: 4x the motor torque halves the cycle (t -> t/2 scales the torques
    by 4); a larger reflected inertia slows it. Speed-limited: halving the gear's input speed limit
    doubles it."""
    def duration(drive, name):
        return _plan(load_problem(write(tmp_path, problem_text("[drives]\n" + drive, gravity=False, timing=False),
                                        name)))
    base = "ratio = 10\nefficiency = 0.8\nmotor_max_speed = 1e5\n"
    t1 = duration(base + "motor_peak_torque = 0.01", "a.toml")
    t4 = duration(base + "motor_peak_torque = 0.04", "b.toml")
    assert t4 / t1 == pytest.approx(0.5, rel=2e-3)
    heavy = duration(base + "motor_peak_torque = 0.01\nrotor_inertia = 2e-5", "c.toml")   # N^2 J = 0.002 kg*m^2
    assert heavy > 1.2 * t1
    fast = duration("ratio = 10\nmotor_peak_torque = 100\nmotor_max_speed = 1e5\ngear_max_input_speed = 60", "d.toml")
    slow = duration("ratio = 10\nmotor_peak_torque = 100\nmotor_max_speed = 1e5\ngear_max_input_speed = 30", "e.toml")
    assert slow / fast == pytest.approx(2.0, rel=5e-3)


def test_delivered_torque_by_quadrant():
    eta = np.array([0.75, 0.5, 1.0])
    tau = np.array([0.2, -0.3, 0.4])
    # driving (tau dtheta > 0, far outside the smoothing band): the command itself
    np.testing.assert_allclose(delivered_torque(tau, np.array([1.0, -1.0, 1.0]), eta, 0.01), tau, rtol=1e-15)
    # back-driven: command / eta^2 (the amplifier's 1/eta and the gear's backdriving 1/eta)
    np.testing.assert_allclose(delivered_torque(tau, np.array([-1.0, 1.0, -1.0]), eta, 0.01),
                               [0.2 / 0.5625, -0.3 / 0.25, 0.4], rtol=1e-14)


# ------------------------------------------------------------------------------------- tuning and simulation
GEARED = ("[drives]\nratio = 10\nefficiency = 0.7\nrotor_inertia = 5e-5\nmotor_peak_torque = 0.5\n"
          "motor_max_speed = 1000\n")


@pytest.fixture(scope="module")
def geared(tmp_path_factory):
    path = tmp_path_factory.mktemp("geared") / "geared.toml"
    path.write_text(problem_text(GEARED + 'encoder = "joint"', timing=False))
    return load_problem(path)


def test_tuning_plant_sees_the_reflected_inertia(geared):
    """The workspace survey the gains are designed on: link inertia + N^2 J per joint, min/nominal/max."""
    from shoulder_ctrl.tuning.survey import workspace_inertia
    link = load_problem(PAPER_PROBLEM).model
    a = workspace_inertia(geared.model, grid=3, n_random=20)
    b = workspace_inertia(link, grid=3, n_random=20)
    J = 10**2 * 5e-5
    np.testing.assert_array_equal(a.psi, b.psi)
    scale = np.abs(a.M_theta).max()
    np.testing.assert_allclose(a.M_theta - b.M_theta, np.broadcast_to(np.eye(3) * J, a.M_theta.shape), rtol=0,
                               atol=1e-13 * scale)
    for which in ("min", "nominal", "max"):
        np.testing.assert_allclose(a.effective(which) - b.effective(which), J, rtol=0, atol=1e-13 * scale)


def test_lossless_drive_keeps_the_plant_functions(geared):
    """efficiency 1 leaves the simulated plant's Function as it was (the map is not built)."""
    from shoulder_ctrl.model import build_model
    from shoulder_ctrl.simulation.plant import substep_function
    act = geared.actuators
    plain = build_model(geared.mechanism.with_actuators(dataclasses.replace(act, efficiency=None)))
    ones = build_model(geared.mechanism.with_actuators(dataclasses.replace(act, efficiency=np.ones(3))))
    assert substep_function(plain).serialize() == substep_function(ones).serialize()
    assert substep_function(plain).serialize() != substep_function(geared.model).serialize()


def test_simulated_plant_delivers_the_drive_torque(geared):
    """One RK4 substep of the simulated plant against numpy RK4 on the model's forward dynamics with the
    torque delivered by quadrant, written out here (command, or command / eta^2 when back-driven)."""
    from shoulder_ctrl.simulation.plant import substep_function
    m = geared.model
    eta, eps = 0.7, geared.actuators.coulomb_smoothing
    sub = substep_function(m)
    rng = np.random.default_rng(5)

    def delivered(tau, psi, dpsi):
        dth = m.np.joint_rates(psi, dpsi)
        back = 0.5 * (1 - np.sign(tau) * np.tanh(dth / eps))
        return tau * (1 - back) + tau / eta**2 * back

    for _ in range(5):
        psi, dpsi = rng.uniform(-0.4, 0.4, 3), rng.uniform(-2, 2, 3)
        tau, dist, h = rng.uniform(-1, 1, 3), rng.uniform(-0.1, 0.1, 3), 1e-3

        def f(p, v):
            return v, m.np.forward_dynamics(p, v, delivered(tau, p, v) + dist)
        k1 = f(psi, dpsi)
        k2 = f(psi + h / 2 * k1[0], dpsi + h / 2 * k1[1])
        k3 = f(psi + h / 2 * k2[0], dpsi + h / 2 * k2[1])
        k4 = f(psi + h * k3[0], dpsi + h * k3[1])
        want = np.concatenate([psi + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0]),
                               dpsi + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])])
        got = np.asarray(sub(np.concatenate([psi, dpsi]), tau, tau, dist, 0.0, h, 0.0)).ravel()
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * np.abs(want).max())


def test_holding_against_gravity_with_gear_losses(geared):
    """At rest the smoothed map delivers (1 + (1/eta^2 - 1) / 2) x the command. A PD + feedforward law
    that ignores the losses (its model lossless) settles where that share of its command balances
    gravity; the law on the drive's own model sends its command through drives.command_for (the
    losses compensated) and holds the reference as the lossless plant would."""
    from shoulder_ctrl.controllers import PDFeedforward
    from shoulder_ctrl.model import build_model
    from shoulder_ctrl.simulation import SimulationSettings, simulate
    m = geared.model
    lossless = build_model(m.mechanism.with_actuators(replace(m.mechanism.actuators, efficiency=None)))
    assert m.mechanism.actuators.has_losses and not lossless.mechanism.actuators.has_losses
    psi_r = np.array([0.3, 0.2, -0.25])
    kp, kd = np.full(3, 20.0), np.full(3, 1.0)
    share = 1 + (1 / 0.7**2 - 1) / 2
    theta_r = m.np.ik(psi_r)
    for law_model in (lossless, m):
        r = simulate(law_model, PDFeedforward(law_model, kp, kd), _Hold(psi_r, 4.0), SimulationSettings(duration=4.0),
                     plant_model=m)
        assert r.success, r.message
        psi = r.final_psi
        assert np.abs(r.final_dpsi).max() < 1e-6
        theta = m.np.ik(psi)
        gravity = m.np.inverse_dynamics(psi, np.zeros(3), np.zeros(3))
        if law_model is lossless:
            command = m.np.inverse_dynamics(psi_r, np.zeros(3), np.zeros(3)) + kp * (theta_r - theta)
            assert np.abs(theta_r - theta).max() > 1e-3                   # the losses move the posture ...
            np.testing.assert_allclose(share * command, gravity, rtol=0, atol=1e-6 * np.abs(gravity).max())  # ... as predicted
        else:                  # compensated: the equilibrium is the reference (to the settling left after 4 s)
            assert np.abs(theta_r - theta).max() < 1e-8, theta_r - theta


@pytest.mark.parametrize("side, per_joint", [("joint", 4096), ("motor", 4096 * 10)])
def test_encoder_counts_where_the_encoder_sits(tmp_path, side, per_joint):
    """Readings come in whole counts of 2 pi / (counts x N) on the motor, 2 pi / counts on the joint."""
    from shoulder_ctrl.controllers import PDFeedforward
    from shoulder_ctrl.simulation import SensorSettings, SimulationSettings, simulate
    p = load_problem(write(tmp_path, problem_text(GEARED + f'encoder = "{side}"\ncounts_per_rev = 4096', timing=False,
                                                  counts=False)))
    assert p.sensing.counts_per_rev == (4096.0,) * 3
    m = p.model
    sensors = SensorSettings("encoders", counts_per_rev=p.sensing.counts_per_rev, delay_ticks=1)
    r = simulate(m, PDFeedforward(m, np.full(3, 20.0), np.full(3, 1.0)), p.motion,
                 SimulationSettings(duration=0.2, sensors=sensors))
    assert r.success, r.message
    counts = m.np.ik(r.psi_est[1:]) / (2 * np.pi / per_joint)          # FK then IK recovers the readings
    np.testing.assert_allclose(counts, np.round(counts), rtol=0, atol=1e-6)
    coarse = m.np.ik(r.psi_est[1:]) / (2 * np.pi / 4096)
    assert (side == "joint") == bool(np.allclose(coarse, np.round(coarse), rtol=0, atol=1e-6))


class _Hold:
    """A reference holding one posture at rest."""

    def __init__(self, psi, duration):
        self.psi, self.duration = np.asarray(psi, float), duration

    def sample(self, t):
        n = len(t)
        return np.tile(self.psi, (n, 1)), np.zeros((n, 3)), np.zeros((n, 3))


# ------------------------------------------------------------------------------------- the decision
def test_decision_drives_gain_the_drive_model_numbers(tmp_path, catalog):
    """decision.drives keeps its keys and gains the pick's model numbers; planned_with says whether the
    plan, the gains and the simulation used that drive."""
    from shoulder_ctrl.decision import decide
    from shoulder_ctrl.drives import DECISION_KEYS

    class Motors:                                    # the selection stage's result, as decide() reads it
        verdicts = None

        def __init__(self, picks):
            self.catalog, self._picks = catalog, picks

        def decision(self):
            return [{"joint": j + 1, "motor_id": m, "gearhead_id": g, "ratio": None, "margins": {}}
                    for j, (m, g) in enumerate(self._picks)]

    picks = [(MOTOR, GEAR), (MOTOR, "direct"), (None, None)]
    paper = load_problem(PAPER_PROBLEM)
    drives = decide(paper, {"motors": Motors(picks)}, []).drives
    d = drive_from_catalog(catalog, MOTOR, GEAR)
    assert drives[0]["joint_max_torque_Nm"] == d.joint_peak_torque == 3.75
    assert drives[0]["reflected_inertia_kgm2"] == d.reflected_inertia
    assert drives[0]["joint_max_speed_rad_s"] == d.joint_max_speed
    assert (drives[0]["efficiency"], drives[0]["backlash_rad"]) == (0.75, d.backlash)
    assert drives[1]["reflected_inertia_kgm2"] == catalog.motor(MOTOR).get("rotor_inertia_kgm2")
    assert all(drives[2][k] is None for k in DECISION_KEYS) and drives[2]["drive_model_note"] == "no drive selected"
    assert not any(e["planned_with"] for e in drives)            # the paper's problem plans its [actuators]
    assert set(drives[0]) >= {"joint", "motor_id", "gearhead_id", "ratio", "margins", *DECISION_KEYS}
    given = load_problem(write(tmp_path, problem_text(f'[drives]\nmotor = "{MOTOR}"\ngearhead = "{GEAR}"', timing=False)))
    flags = [e["planned_with"] for e in decide(given, {"motors": Motors(picks)}, []).drives]
    assert flags == [True, False, False]


def test_plan_keeps_the_voltage_line(tmp_path, catalog):
    """With a low supply voltage the plan stays under N eta k_t (U - k_t N |dtheta|) / R (written out here from
    the catalogue row, checked at 2 kHz on the model's inverse dynamics), and the line binds."""
    from shoulder_ctrl import timing
    m = catalog.motor(MOTOR)
    p = load_problem(write(tmp_path, problem_text(f'[drives]\nmotor = "{MOTOR}"\ngearhead = "{GEAR}"\n'
                                                  'supply_voltage = 3.0', timing=False)))
    res = timing.plan(p, "topp")
    assert res.success, res.message
    kt, R, N, eta = m.get("torque_constant_Nm_A"), m.get("terminal_resistance_ohm"), p.drives[0].ratio, 0.75
    t = np.linspace(0.0, res.trajectory.duration, int(2000 * res.trajectory.duration) + 1)
    psi, dpsi, ddpsi = res.trajectory.sample(t)
    tau = p.model.np.inverse_dynamics(psi, dpsi, ddpsi)
    w = np.abs(p.model.np.joint_rates(psi, dpsi))
    line = N * eta * kt * (3.0 - kt * N * w) / R
    assert np.all(w < 3.0 / (kt * N))                                 # below the no-load speed
    use = np.abs(tau) / np.minimum(line, 3.75)
    assert use.max() <= 1 + 2e-3                                      # the planner's fine re-check tolerance
    assert (np.abs(tau) / line).max() > 0.98                          # the voltage line binds


def test_voltage_envelope_needs_the_motor_constants(tmp_path):
    """A catalogue motor without k_t and R cannot carry the voltage line: one line naming the key; a catalogue
    id beside the problem file is found there."""
    (tmp_path / "cat.toml").write_text('[[motor]]\nid = "m1"\nmanufacturer = "x"\nsource = "test"\n'
                                       'nominal_voltage_V = 24.0\nstall_torque_Nm = 0.5\nmax_speed_rad_s = 500.0\n'
                                       'rotor_inertia_kgm2 = 1e-5\n')
    ok = load_problem(write(tmp_path, problem_text('[drives]\nmotor = "m1"\ncatalog = "cat.toml"')))
    assert ok.drives[0].motor_id == "m1" and ok.actuators.max_torque[0] == 0.5
    p = write(tmp_path, problem_text('[drives]\nmotor = "m1"\ncatalog = "cat.toml"\nvoltage_envelope = true'))
    with pytest.raises(ProblemFileError, match=r"drives\.voltage_envelope = True: .*needs torque_constant and resistance"):
        load_problem(p)


def test_command_for_inverts_delivered_torque():
    """drives.command_for is the inverse of the plant's delivered_torque at the same joint rate, in numpy and
    in CasADi, in every quadrant (driving and back-driven) and at rest (b = 1/2); it keeps the sign."""
    import casadi as ca
    from shoulder_ctrl.drives import command_for, delivered_torque
    rng = np.random.default_rng(7)
    eta, eps = np.array([0.75, 0.9, 0.6]), 0.01
    tau = rng.normal(size=(500, 3))
    w = np.concatenate([rng.normal(scale=0.03, size=(250, 3)), np.zeros((250, 3))])
    cmd = command_for(tau, w, eta, eps)
    assert np.all(np.sign(cmd) == np.sign(tau))
    np.testing.assert_allclose(delivered_torque(cmd, w, eta, eps), tau, rtol=1e-15, atol=0)
    back = (tau * w < 0) & (np.abs(w) > 10 * eps)            # clearly back-driven: eta^2 of the torque
    np.testing.assert_allclose(cmd[back], (tau * eta ** 2)[back], rtol=1e-8)
    t, v = ca.SX.sym("t", 3), ca.SX.sym("v", 3)
    f = ca.Function("f", [t, v], [delivered_torque(command_for(t, v, eta, eps), v, eta, eps)])
    for k in range(0, 500, 50):
        np.testing.assert_allclose(np.asarray(f(tau[k], w[k])).ravel(), tau[k], rtol=1e-15, atol=0)

"""Identification (issue 24): excitation design, data files, estimation against a simulated truth, the
physically consistent set, the identified problem file and the commands.

The truth is the nominal shoulder with densities +-30 % and friction added, simulated in closed loop by
shoulder_ctrl.simulation.simulate (PD + feed-forward on the nominal model), 14-bit encoder quantisation
and 2 mN*m torque noise (shoulder_ctrl.identification.simulated)."""

import numpy as np
import pytest

from shoulder_ctrl.errors import InputError
from shoulder_ctrl.identification import (ExcitationSettings, FourierExcitation, IdentifySettings, design_excitation,
                                          identify, read_measurements, validate)
from shoulder_ctrl.identification.consistent import body_of_pseudo_inertia, pseudo_inertia
from shoulder_ctrl.identification.data import DataFileError
from shoulder_ctrl.identification.excitation import condition_number, plain_sinusoid, stacked_regressor
from shoulder_ctrl.identification.problem_file import identified_problem_text
from shoulder_ctrl.identification.simulated import measurements_of, simulate_measurements, true_parameters
from shoulder_ctrl.parametric import INERTIAL
from shoulder_ctrl.problem import load_problem
from shoulder_ctrl.regressor import base_parameters

PROBLEM = "problems/shoulder_waypoints.toml"


@pytest.fixture(scope="module")
def setup():
    problem = load_problem(PROBLEM)
    model = problem.model
    model.compile()
    bp = base_parameters(model)
    settings = ExcitationSettings(period=8.0, harmonics=4, starts=1, max_iterations=25, design_samples=80)
    ex = design_excitation(model, settings, bp)
    p_true = true_parameters(model)
    truth = model.with_parameters(p_true)
    traj = FourierExcitation(ex.trajectory.psi0, ex.trajectory.period, ex.trajectory.a, ex.trajectory.b, 2)
    cols = simulate_measurements(model, truth, traj, seed=1)
    result = identify(model, [measurements_of(cols, "ident.csv")], IdentifySettings(), bp)
    return {"problem": problem, "model": model, "bp": bp, "ex": ex, "p_true": p_true, "truth": truth, "cols": cols,
            "result": result}


def test_excitation_is_periodic_at_rest_and_within_the_limits(setup):
    model, ex = setup["model"], setup["ex"]
    traj = ex.trajectory
    assert ex.success, ex.message
    psi, dpsi, ddpsi = traj.sample(np.array([0.0, traj.period]))
    np.testing.assert_allclose(psi, np.tile(traj.psi0, (2, 1)), atol=1e-12)
    np.testing.assert_allclose(dpsi, 0.0, atol=1e-12)
    np.testing.assert_allclose(ddpsi, 0.0, atol=1e-10)
    # the derivatives are the series' own: central differences of psi (h = 1e-5 s, error ~ h^2 |psi'''|)
    t = np.linspace(0.3, traj.period - 0.3, 50)
    h = 1e-5
    p_plus, p_minus = traj.sample(t + h)[0], traj.sample(t - h)[0]
    _, d, dd = traj.sample(t)
    np.testing.assert_allclose((p_plus - p_minus) / (2 * h), d, atol=1e-7 * max(1.0, np.abs(d).max()))
    np.testing.assert_allclose((p_plus - 2 * traj.sample(t)[0] + p_minus) / h ** 2, dd, atol=1e-3)
    # the limits on a grid other than the design's (1.7 kHz): every bound holds with the model
    tf = np.arange(int(traj.period * 1700)) / 1700.0
    psi, dpsi, ddpsi = traj.sample(tf)
    act = model.mechanism.actuators
    s = ex.settings
    assert np.abs(psi - traj.psi0).max() <= s.amplitude * (1 + 1e-9)
    assert np.all(np.abs(model.np.joint_rates(psi, dpsi)).max(axis=0) <= s.speed_fraction * act.max_speed * 1.001)
    assert np.all(np.abs(model.np.inverse_dynamics(psi, dpsi, ddpsi)).max(axis=0)
                  <= s.torque_fraction * act.max_torque * 1.001)
    serial, parallel, euler = model.np.singularity_measures(psi)
    assert min(serial.min(), parallel.min(), euler.min()) >= s.singularity_margin * 0.999
    # the reported condition numbers, recomputed on this grid, and the design beats the plain sinusoid
    W = stacked_regressor(model, setup["bp"], psi, dpsi, ddpsi)
    assert condition_number(W) == pytest.approx(ex.condition_number, rel=0.05)
    Ws = stacked_regressor(model, setup["bp"], *plain_sinusoid(traj.psi0, ex.limits["excursion"]["max"],
                                                                traj.period, tf))
    assert condition_number(Ws) == pytest.approx(ex.sinusoid_condition_number, rel=0.05)
    assert ex.condition_number < ex.sinusoid_condition_number / 3


def test_parameters_identified_back_within_their_confidence(setup):
    res, bp = setup["result"], setup["bp"]
    assert res.success, res.message
    beta_true = bp.beta(setup["p_true"][INERTIAL])
    z = (res.beta - beta_true) / res.std
    # 4 sigma: with 37 parameters a Gaussian passes all with probability 0.998
    assert np.all(np.abs(z) < 4), dict(zip(res.names, np.round(z, 2)))
    assert np.mean(z ** 2) < 4          # the stated deviations are not too small overall (1 if exact)
    zc = (res.beta_consistent - beta_true) / res.std
    assert np.all(np.abs(zc) < 4), dict(zip(res.names, np.round(zc, 2)))
    # the test can fail: the nominal (densities off by up to 30 %, no friction) is far outside the confidence
    z_nom = (res.beta_nominal - beta_true) / res.std
    assert np.sum(np.abs(z_nom) > 4) >= 5
    # the consistent set is physical: every body's pseudo-inertia positive definite, friction >= 0
    for k in range(7):
        assert np.linalg.eigvalsh(pseudo_inertia(res.pi_consistent[10 * k:10 * k + 10])).min() > 0
    assert np.all(res.pi_consistent[80:] >= 0)


def test_validation_on_another_motion_prefers_the_identified_model(setup):
    model, truth, res = setup["model"], setup["truth"], setup["result"]
    p = model.parameters.copy()
    p[INERTIAL] = res.pi_consistent
    identified = model.with_parameters(p)
    # the paper's Eq. 27 motion (5 s, up to 5.4 rad/s): not the excitation
    cols = simulate_measurements(model, truth, load_problem("problems/zhang2015_shoulder.toml").motion, seed=2)
    v = validate(model, identified, measurements_of(cols, "val.csv"))
    assert v.better, v.message
    # a faster motion than the excitation (5.4 against 0.6 rad/s): measured 8-22 % of the nominal's RMS
    assert np.all(v.rms_identified < 0.3 * v.rms_nominal)
    # the truth predicts better still (the processing floor, measured 0.36-0.41 mN*m against 2.1-3.2)
    floor = validate(model, truth, measurements_of(cols, "val.csv"))
    assert np.all(floor.rms_identified < v.rms_identified)


def test_a_one_joint_motion_is_reported_unidentifiable(setup):
    model = setup["model"]
    # a rotation about X (gamma alone) turns joint 1 only: W_2 and W_3 stay put (orthogonal shoulder)
    a = np.zeros((3, 3))
    b = np.zeros((3, 3))
    a[2] = [0.3, -0.3, 0.1]          # sum k a_k = 0.3 - 0.6 + 0.3 = 0: at rest at t = 0
    traj = FourierExcitation(np.zeros(3), 4.0, a, b, 2)
    th = model.np.ik(traj.sample(np.linspace(0, 4, 50))[0])
    assert np.ptp(th[:, 1]) < 1e-12 and np.ptp(th[:, 2]) < 1e-12 and np.ptp(th[:, 0]) > 0.1
    cols = simulate_measurements(model, setup["truth"], traj, seed=3)
    res = identify(model, [measurements_of(cols, "one_joint.csv")], IdentifySettings(), setup["bp"])
    assert not res.success
    # joint 3 never moves (its friction multiplies zero); joint 2 only jitters under the PD law (15 counts)
    assert {"viscous_friction[1]", "viscous_friction[2]", "coulomb_friction[2]"} <= set(res.unidentifiable)
    assert "not identified by the data" in res.message and "viscous_friction[2]" in res.message
    assert np.isinf(res.std[res.names.index("coulomb_friction[2]")])
    # the excited joint's friction is still identified
    assert {"viscous_friction[0]", "coulomb_friction[0]"}.isdisjoint(res.unidentifiable)


def test_identified_problem_file_loads_and_plans(setup, tmp_path):
    from shoulder_ctrl.timing import plan
    res = setup["result"]
    path = tmp_path / "identified.toml"
    path.write_text(identified_problem_text(setup["problem"], res.pi_consistent))
    prob = load_problem(path)
    np.testing.assert_allclose(prob.model.parameters[INERTIAL], res.pi_consistent, rtol=1e-12,
                               atol=1e-12 * np.abs(res.pi_consistent).max())
    result = plan(prob, "topp")
    assert result.success, result.message


def test_pseudo_inertia_round_trip():
    rng = np.random.default_rng(0)
    q = rng.standard_normal(10)
    J = pseudo_inertia(q)
    np.testing.assert_allclose(body_of_pseudo_inertia(J), q, atol=1e-15)
    # a point mass m at c: J = m [c; 1][c; 1]^T (rank one, positive semi-definite)
    m, c = 0.7, np.array([0.1, -0.2, 0.05])
    I_O = m * (c @ c * np.eye(3) - np.outer(c, c))
    q = np.r_[m, m * c, I_O[0, 0], I_O[1, 1], I_O[2, 2], I_O[0, 1], I_O[0, 2], I_O[1, 2]]
    np.testing.assert_allclose(pseudo_inertia(q), m * np.outer(np.r_[c, 1], np.r_[c, 1]), atol=1e-15)


def _write(path, header, rows):
    path.write_text(",".join(header) + "\n" + "\n".join(",".join(str(v) for v in r) for r in rows) + "\n")
    return path


HEADER = ["t", "theta1", "theta2", "theta3", "tau1", "tau2", "tau3"]


def _rows(n=100):
    t = np.arange(n) * 1e-3
    return [[tk, 0.1 * tk, 0.0, 0.0, 0.01, 0.0, 0.0] for tk in t]


@pytest.mark.parametrize("case, pattern", [
    ("nonmonotonic", r"bad\.csv: row 12, column 't': .* strictly increasing"),
    ("nan", r"bad\.csv: row 7, column 'tau2': nan is not a finite number"),
    ("text", r"bad\.csv: row 5, column 'theta3': not a number$"),
    ("missing", r"bad\.csv: row 1 \(header\): column 'tau3' is missing"),
    ("short", r"bad\.csv: 20 data rows: too short, at least 50"),
    ("rate", r"bad\.csv: row 31, column 't': step .* constant rate"),
])
def test_bad_data_files_get_one_line_naming_file_row_column(tmp_path, case, pattern):
    rows = _rows()
    header = list(HEADER)
    if case == "nonmonotonic":
        rows[10][0] = rows[9][0]
    elif case == "nan":
        rows[5][5] = "nan"
    elif case == "text":
        rows[3][3] = "x"
    elif case == "missing":
        header = header[:-1]
        rows = [r[:-1] for r in rows]
    elif case == "short":
        rows = rows[:20]
    elif case == "rate":
        for r in rows[29:]:
            r[0] += 5e-4
    path = _write(tmp_path / "bad.csv", header, rows)
    with pytest.raises(DataFileError, match=pattern) as info:
        read_measurements(path)
    assert "\n" not in str(info.value)


def test_good_data_file_with_units_and_velocities(tmp_path):
    header = ["t (s)", "theta1 (rad)", "theta2 (rad)", "theta3 (rad)", "tau1 (N*m)", "tau2 (N*m)", "tau3 (N*m)",
              "dtheta1 (rad/s)", "dtheta2 (rad/s)", "dtheta3 (rad/s)"]
    rows = [r + [0.1, 0.0, 0.0] for r in _rows()]
    m = read_measurements(_write(tmp_path / "ok.csv", header, rows))
    assert m.theta.shape == (100, 3) and m.dtheta.shape == (100, 3)
    assert m.rate == pytest.approx(1000.0)


def test_settings_are_validated():
    with pytest.raises(InputError, match=r"excitation.harmonics = 1: must be an integer in \[2, 30\]"):
        ExcitationSettings(harmonics=1)
    with pytest.raises(InputError, match=r"cutoff = -1.0: must be > 0 Hz"):
        IdentifySettings(cutoff=-1.0)


def test_cli_identify_writes_the_problem_file_and_bad_data_exits_2(setup, tmp_path, capsys):
    from shoulder_ctrl.cli import main
    from shoulder_ctrl.report.writers import write_csv
    data = write_csv(tmp_path / "ident.csv", setup["cols"])
    out = tmp_path / "out"
    code = main(["identify", PROBLEM, str(data), "--out", str(out)])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "base parameters from" in captured.out
    assert (out / "identified.toml").is_file() and (out / "identification.json").is_file()
    load_problem(out / "identified.toml")
    bad = _write(tmp_path / "bad.csv", HEADER[:-1], [r[:-1] for r in _rows()])
    code = main(["identify", PROBLEM, str(bad), "--out", str(tmp_path / "out2")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0 and "bad.csv: row 1 (header): column 'tau3' is missing" in err
    code = main(["excite", PROBLEM, "--harmonics", "1", "--out", str(tmp_path / "out3")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "--harmonics = 1" in err


def test_joint_coordinate_excitation_maps_through_the_kinematics(setup):
    model = setup["model"]
    a = np.array([[0.2, -0.1, 0.0], [0.0, 0.1, -0.2 / 3], [-0.1, 0.05, 0.0]])
    b = np.array([[0.1, -0.025, 0.0], [0.0, 0.09, -0.04], [-0.08, 0.02, 0.0]])
    # at rest at t = 0: sum k a_k = 0 and sum k^2 b_k = 0 per joint
    np.testing.assert_allclose(a @ [1, 2, 3], 0.0, atol=1e-15)
    np.testing.assert_allclose(b @ [1, 4, 9], 0.0, atol=1e-15)
    traj = FourierExcitation(np.zeros(3), 5.0, a, b, 1, "joint", model)
    t = np.linspace(0.0, 5.0, 101)
    psi, dpsi, ddpsi = traj.sample(t)
    theta, dtheta, ddtheta = traj.series(t)
    np.testing.assert_allclose(model.np.ik(psi), theta, atol=1e-10)
    np.testing.assert_allclose(model.np.joint_rates(psi, dpsi), dtheta, atol=1e-10)
    np.testing.assert_allclose(model.np.joint_accelerations(psi, dpsi, ddpsi), ddtheta, atol=1e-9)
    np.testing.assert_allclose(dpsi[[0, -1]], 0.0, atol=1e-12)
    ex = design_excitation(model, ExcitationSettings(coordinates="joint", harmonics=3, period=5.0, starts=1,
                                                     max_iterations=3, design_samples=24, check_rate=200.0),
                           setup["bp"])
    assert ex.success and ex.trajectory.coordinates == "joint" and np.isfinite(ex.condition_number)


def test_consistent_projection_enforces_the_constraints(setup):
    """A target with a negative viscous friction (unphysical) is projected onto the boundary friction = 0,
    while an estimate that is already physical is left where the data put it."""
    from shoulder_ctrl.identification.consistent import consistent_parameters
    from shoulder_ctrl.identification.estimate import _weighted_rows
    res, bp, model = setup["result"], setup["bp"], setup["model"]
    Y, tau, joint = _weighted_rows(model, bp, res.prepared)
    w = 1.0 / res.sigma[joint]
    Yw = Y * w[:, None]
    k = res.names.index("viscous_friction[0]")
    target = res.beta.copy()
    target[k] = -0.01                                  # N*m*s/rad: no real joint pushes along its motion
    proj = consistent_parameters(model, bp, Yw, Yw @ target)
    assert proj.success, proj.status
    beta_c = bp.beta(proj.pi)
    assert -1e-9 <= proj.pi[83] <= 1e-6                 # on the boundary (Clarabel's tolerance)
    assert abs(beta_c[k]) <= 1e-6
    # the physical target itself: reproduced to a small fraction of its standard deviations
    proj = consistent_parameters(model, bp, Yw, Yw @ bp.beta(setup["p_true"][INERTIAL]))
    z = (bp.beta(proj.pi) - bp.beta(setup["p_true"][INERTIAL])) / res.std
    assert np.abs(z).max() < 0.5


def test_two_files_and_speed_reversals_dropped(setup):
    model, cols = setup["model"], setup["cols"]
    one = setup["result"]
    half = len(cols["t"]) // 2
    parts = [measurements_of({k: v[:half] for k, v in cols.items()}, "a.csv"),
             measurements_of({k: v[half:] - (cols["t"][half] if k == "t" else 0) for k, v in cols.items()}, "b.csv")]
    two = identify(model, parts, IdentifySettings(consistent=False), setup["bp"])
    assert [f["path"] for f in two.files] == ["a.csv", "b.csv"]
    # the same data in two files: the same estimate within a fraction of its deviations (edges dropped twice)
    assert np.all(np.abs(two.beta - one.beta) < 1.0 * one.std)
    slow = identify(model, [measurements_of(cols, "ident.csv")], IdentifySettings(min_speed=0.05, consistent=False),
                    setup["bp"])
    assert slow.equations < one.equations
    dtheta = np.concatenate([p.dtheta[p.use] for p in slow.prepared])
    assert np.abs(dtheta).min() >= 0.05


@pytest.mark.parametrize("value, pattern", [
    (1e300, r"ident\.csv: data row 401, column 'theta2': 1e\+300 rad is beyond 1000 rad: not a reading"),
    (-2000.0, r"ident\.csv: data row 401, column 'theta2': -2000 rad is beyond 1000 rad"),
    ("spike", r"ident\.csv: data row 401, column 'theta2': .* rad one sample after .* rad: a step beyond "
              r"10 x max_speed x 0\.001 s = 0\.06 rad"),
])
def test_a_corrupt_joint_angle_is_refused_naming_row_and_column(setup, value, pattern):
    # np.unwrap turns a 1e300 cell into an ordinary angle (1e300 - 1e300 = 0): it must be refused, not
    # smoothed into the equations; a 0.3 rad spike (300 rad/s at 1 kHz) likewise
    model = setup["model"]
    cols = {k: np.array(v, float) for k, v in setup["cols"].items()}
    m = measurements_of(cols, "ident.csv")
    step = np.abs(np.diff(np.unwrap(m.theta, axis=0), axis=0)).max()
    assert step < 0.5 * 0.06          # the genuine recording is well inside the rule it is checked by
    cols["theta2"][400] = cols["theta2"][400] + 0.3 if value == "spike" else value
    with pytest.raises(InputError, match=pattern) as info:
        identify(model, [measurements_of(cols, "ident.csv")], IdentifySettings(), setup["bp"])
    assert "\n" not in str(info.value)

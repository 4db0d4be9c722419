"""Motor and gearhead selection: catalogue validation, sizing formulas, thermal model, ranking,
local vs Dask agreement, co-design, CLI and the main-job stage.

The hand-computed cases write their numbers out; the vectorised evaluation (moment matrices,
one matrix product per joint) is checked against the plain per-candidate formulas, and the
periodic thermal solution against plain time stepping over many cycles.
"""

import json
import math

import numpy as np
import pytest
import scipy.linalg
from typer.testing import CliRunner

from conftest import PAPER_PROBLEM
from shoulder_ctrl import motors as mo
from shoulder_ctrl.cli import app
from shoulder_ctrl.errors import InputError, ProblemFileError

runner = CliRunner()

# A user catalogue in the shipped schema. SYNTHETIC numbers chosen for the tests (not datasheet
# values): "ample" is comfortably large for the shoulder, "tiny" obviously undersized.
TEST_CATALOG = """
name = "test catalogue (synthetic values for the tests, not datasheets)"

[[motor]]
id = "ample"
manufacturer = "test"
source = "synthetic test data"
nominal_voltage_V = 24.0
no_load_speed_rad_s = 600.0
nominal_speed_rad_s = 500.0
nominal_torque_Nm = 0.1
stall_torque_Nm = 1.0
torque_constant_Nm_A = 0.04
terminal_resistance_ohm = 1.0
rotor_inertia_kgm2 = 1e-5
thermal_resistance_winding_housing_K_W = 4.0
thermal_resistance_housing_ambient_K_W = 6.0
thermal_time_constant_winding_s = 20.0
thermal_time_constant_motor_s = 300.0
max_winding_temperature_C = 125.0
max_speed_rad_s = 1000.0
mass_kg = 0.3

[[motor]]
id = "tiny"
manufacturer = "test"
source = "synthetic test data"
nominal_voltage_V = 12.0
no_load_speed_rad_s = 2000.0
nominal_torque_Nm = 0.001
stall_torque_Nm = 0.005
torque_constant_Nm_A = 0.006
terminal_resistance_ohm = 14.4
rotor_inertia_kgm2 = 1e-7
thermal_resistance_winding_housing_K_W = 10.0
thermal_resistance_housing_ambient_K_W = 30.0
thermal_time_constant_winding_s = 5.0
thermal_time_constant_motor_s = 100.0
max_winding_temperature_C = 100.0
max_speed_rad_s = 3000.0
mass_kg = 0.01

[[gearhead]]
id = "g20"
manufacturer = "test"
source = "synthetic test data"
ratio = 20.0
efficiency = 0.8
max_continuous_torque_Nm = 2.0
max_intermittent_torque_Nm = 4.0
max_input_speed_rad_s = 800.0
inertia_kgm2 = 1e-6
mass_kg = 0.15
"""


@pytest.fixture()
def test_catalog_path(tmp_path):
    p = tmp_path / "cat.toml"
    p.write_text(TEST_CATALOG)
    return p


@pytest.fixture(scope="module")
def shipped():
    return mo.load_catalog()


@pytest.fixture(scope="module")
def motion_load(paper_problem):
    cyc = mo.duty_cycle(paper_problem, "motion", dt=2e-3)
    return mo.joint_loads(paper_problem, cyc)


# ============================================================================ catalogue
def test_shipped_catalogue_loads_and_names_its_sources(shipped):
    assert len(shipped.motors) >= 1 and len(shipped.gearheads) >= 1
    for row in (*shipped.motors, *shipped.gearheads):
        assert row.id and row.manufacturer and row.source
    assert len({m.id for m in shipped.motors}) == len(shipped.motors)
    for g in shipped.gearheads:
        if "efficiency" in g.values:
            assert 0 < g.values["efficiency"] <= 1


def _bad(tmp_path, text):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("old, new, match", [
    ("nominal_torque_Nm = 0.1", "nominal_torque_nm = 0.1",
     r"motor\[0\]\.nominal_torque_nm: unknown motor key \(did you mean 'nominal_torque_Nm'\? known here: "),
    ("stall_torque_Nm = 1.0", 'stall_torque_Nm = "1.0"', r"motor\[0\]\.stall_torque_Nm = '1\.0': must be a number, not str"),
    ("terminal_resistance_ohm = 1.0", "terminal_resistance_ohm = -0.5",
     r"motor\[0\]\.terminal_resistance_ohm = -0\.5: must be > 0"),
    ("efficiency = 0.8", "efficiency = 1.2", r"gearhead\[0\]\.efficiency = 1\.2: must be <= 1"),
    ("ratio = 20.0", "ratio = 0.5", r"gearhead\[0\]\.ratio = 0\.5: must be >= 1"),
    ('id = "tiny"', 'id = "ample"', r"motor\[1\]\.id = 'ample': must be unique among the motors \(also motor\[0\]\)"),
    ("nominal_torque_Nm = 0.1", "nominal_torque_Nm = 2.0",
     r"motor\[0\]\.nominal_torque_Nm = 2: nominal \(continuous\) torque must be below the stall torque"),
    ("max_continuous_torque_Nm = 2.0", "max_continuous_torque_Nm = 5.0",
     r"gearhead\[0\]\.max_continuous_torque_Nm = 5: continuous torque rating must not exceed"),
    ('name = "test', 'colour = "red"\nname = "test', r"colour: unknown catalogue key"),
    ('id = "g20"\nmanufacturer = "test"\nsource = "synthetic test data"', 'id = "g20"\nmanufacturer = "test"',
     r"gearhead\[0\]\.source: required key is missing"),
    ('id = "tiny"', 'id = ""', r"motor\[1\]\.id = '': must not be empty"),
])
def test_catalogue_errors_name_file_key_value_and_rule(tmp_path, old, new, match):
    assert TEST_CATALOG.count(old) >= 1
    path = _bad(tmp_path, TEST_CATALOG.replace(old, new, 1))
    with pytest.raises(ProblemFileError, match=match) as info:
        mo.load_catalog(path)
    msg = str(info.value)
    assert msg.startswith(str(path)) and "\n" not in msg
    assert isinstance(info.value, ValueError)


def test_catalogue_without_motors_or_not_toml(tmp_path):
    with pytest.raises(ProblemFileError, match=r"at least one \[\[motor\]\] row is required"):
        mo.load_catalog(_bad(tmp_path, '[[gearhead]]\nid = "g"\nmanufacturer = "m"\nsource = "s"\nratio = 5\n'))
    with pytest.raises(ProblemFileError, match="not valid TOML"):
        mo.load_catalog(_bad(tmp_path, "[[motor]\n"))
    with pytest.raises(ProblemFileError, match="file not found"):
        mo.load_catalog(tmp_path / "none.toml")


def test_missing_key_skips_the_check_with_a_note(tmp_path, paper_problem):
    # without max_winding_temperature_C the temperature check is skipped (never estimated)
    path = _bad(tmp_path, TEST_CATALOG.replace("max_winding_temperature_C = 125.0\n", "", 1))
    res = mo.select(paper_problem, mo.load_catalog(path), ["motion"], mo.SizingOptions(direct_drive=False), dt=5e-3)
    c = res.candidates.motor_ids.index("ample")
    assert (res.status("winding_temperature")[c] == mo.SKIP).all()
    assert (res.rankings[0].verdict[c] == mo.UNVERIFIED)
    assert "skipped winding_temperature (no motor.max_winding_temperature_C)" in res.reason(c, 0)
    assert np.isfinite(res.checks["winding_max_C"][c]).all()          # still computed, just not judged


# ============================================================================ sizing formulas
def _hand_load(dwell_split=False):
    """A 3-sample cycle written out by hand (joint 1 only; joints 2, 3 carry no load).

    sample:            0      1      2
    tau_L  (N*m)      1.0   -0.5    0.2
    dtheta (rad/s)    2.0    3.0    0.0
    ddtheta (rad/s^2) 100   -50     0
    weight (s)        1      1      2      (period 4 s)
    """
    t = np.array([0.0, 1.0, 2.0])
    w = np.array([1.0, 1.0, 2.0])
    z = np.zeros((3, 3))
    cyc = mo.DutyCycle("hand", t, w, z, z, z, duration=4.0)
    tau, dth, ddth = np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((3, 3))
    tau[:, 0] = [1.0, -0.5, 0.2]
    dth[:, 0] = [2.0, 3.0, 0.0]
    ddth[:, 0] = [100.0, -50.0, 0.0]
    return mo.JointLoad(cyc, tau, dth, ddth, np.array([0.002, 0.002, 0.002]))


HAND_PARAMS = {  # N = 10, eta = 0.8, J_m + J_g = 3e-5 kg m^2, k_t = 0.05 N*m/A, R = 2 ohm
    "J_m": 2e-5, "J_g": 1e-5, "N": 10.0, "eta": 0.8, "k_t": 0.05, "R": 2.0, "U_N": 24.0, "omega_0": 300.0,
    "tau_stall": 1.0, "tau_N": 0.1, "tau_peak": np.nan, "omega_max": 1000.0, "omega_rec": np.nan,
    "R_th1": 3.0, "R_th2": 5.0, "tau_w": np.nan, "tau_th_m": np.nan, "T_max": 125.0, "mass_m": 0.3,
    "cost_m": np.nan, "tau_cont_g": 1.0, "tau_int_g": 2.0, "omega_in_g": 100.0, "mass_g": 0.1, "cost_g": np.nan,
}


def _params(**over):
    p = dict(HAND_PARAMS, **over)
    return {k: np.array([float(v)]) for k, v in p.items()}


def test_sizing_formulas_against_a_hand_computed_case():
    opt = mo.SizingOptions(copper_coefficient=0.0, magnet_coefficient=0.0, thermal_bins=4)
    load = _hand_load()
    r = mo.evaluate_chunk(mo._load_features(load, opt), _params(), opt)
    v = lambda k: r[f"{k}.value"][0, 0]
    lim = lambda k: r[f"{k}.limit"][0, 0]
    # motor torque: 3e-5*10*ddtheta + (tau_L/(10*0.8) driving | tau_L*0.8/10 back-driven)
    #   s0: 0.03 + 0.125 = 0.155 (driving), s1: -0.015 - 0.04 = -0.055 (back-driven: tau*dtheta < 0),
    #   s2: 0 + 0.025 = 0.025 (holding counts as driving)
    assert v("peak_torque") == pytest.approx(0.155, rel=1e-12)
    assert lim("peak_torque") == pytest.approx(1.0)                      # no peak rating: stall torque
    # RMS = sqrt((0.155^2 * 1 + 0.055^2 * 1 + 0.025^2 * 2) / 4) = sqrt(0.007075) = 0.0841130...
    assert v("rms_torque") == pytest.approx(0.08411301920630361, rel=1e-12)
    assert r["rms_torque.margin"][0, 0] == pytest.approx(1 - 0.08411301920630361 / 0.1, rel=1e-12)
    # U_req/U = max |omega_m/omega_0 + tau_m/tau_stall| = |20/300 + 0.155| = 0.2216667
    assert v("voltage") == pytest.approx(20 / 300 + 0.155, rel=1e-12)
    assert v("motor_speed") == pytest.approx(30.0) and lim("motor_speed") == 1000.0
    # no time constants: steady state of the mean loss, P = (R/k_t^2) mean(tau_m^2) = 800 * 0.007075
    #   = 5.66 W; T_w = 25 + (3 + 5) * 5.66 = 70.28 degC; margin (125 - 70.28) / (125 - 25) = 0.5472
    assert v("winding_temperature") == pytest.approx(70.28, rel=1e-9)
    assert r["winding_temperature.margin"][0, 0] == pytest.approx(0.5472, rel=1e-9)
    # inertia ratio 0.002 / (10^2 * 2e-5) = 1.0 (limit 10: margin 0.9)
    assert v("inertia_ratio") == pytest.approx(1.0) and r["inertia_ratio.margin"][0, 0] == pytest.approx(0.9)
    # gearhead: peak output 1.0 of 2.0; RMS output sqrt((1 + 0.25 + 2*0.04)/4) = 0.5766281; input 30 of 100
    assert v("gear_peak_torque") == pytest.approx(1.0) and r["gear_peak_torque.margin"][0, 0] == pytest.approx(0.5)
    assert v("gear_rms_torque") == pytest.approx(math.sqrt(0.3325), rel=1e-12)
    assert r["gear_input_speed.margin"][0, 0] == pytest.approx(0.7)
    for k in mo.CHECKS:
        assert r[f"{k}.status"][0, 0] == mo.PASS, k
    # binned copper losses (1 s bins; the 2 s sample spans bins 3 and 4): 800 * tau_m^2
    cand = mo.CandidateSet(np.array([0]), np.array([0]), _params(), ("m",), ("g",))
    loss = mo.candidate_losses(load, cand, 0, opt)[0]
    np.testing.assert_allclose(loss, [800 * 0.155**2, 800 * 0.055**2, 800 * 0.025**2, 800 * 0.025**2], rtol=1e-12)


def test_temperature_dependence_of_resistance_and_torque_constant():
    load = _hand_load()
    # copper only: dT = 45.28 (1 + 0.0039 dT)  =>  dT = 45.28 / (1 - 0.0039 * 45.28) = 54.99137 K
    opt = mo.SizingOptions(copper_coefficient=0.0039, magnet_coefficient=0.0, thermal_bins=4)
    r = mo.evaluate_chunk(mo._load_features(load, opt), _params(), opt)
    dT = 45.28 / (1 - 0.0039 * 45.28)
    assert r["winding_temperature.value"][0, 0] == pytest.approx(25 + dT, rel=1e-9)
    rf = 1 + 0.0039 * dT                                     # R(T)/R_25 = 1.2144664
    # stall torque at T: tau_stall R_25/R(T) = 1/1.2144664; the line: 20/300 + 0.155 * 1.2144664
    assert r["peak_torque.limit"][0, 0] == pytest.approx(1 / rf, rel=1e-9)
    assert r["voltage.value"][0, 0] == pytest.approx(20 / 300 + 0.155 * rf, rel=1e-9)
    assert r["rms_torque.limit"][0, 0] == pytest.approx(0.1)
    # with the magnets too: k_t(T) = k_t25 (1 - 0.0012 (T - 25)); the loss factor R(T)/R_25 / (k_t(T)/k_t25)^2;
    # the temperature must solve dT = 45.28 (1 + 0.0039 dT) / (1 - 0.0012 dT)^2 (residual check)
    opt2 = mo.SizingOptions(copper_coefficient=0.0039, magnet_coefficient=-0.0012, thermal_bins=4)
    r2 = mo.evaluate_chunk(mo._load_features(load, opt2), _params(), opt2)
    d2 = r2["winding_temperature.value"][0, 0] - 25
    assert d2 == pytest.approx(45.28 * (1 + 0.0039 * d2) / (1 - 0.0012 * d2) ** 2, rel=1e-9)
    kf = 1 - 0.0012 * d2
    assert r2["rms_torque.limit"][0, 0] == pytest.approx(0.1 * kf, rel=1e-12)      # I_N at k_t(T)
    assert r2["voltage.value"][0, 0] == pytest.approx(20 / 300 * kf + 0.155 * (1 + 0.0039 * d2) / kf, rel=1e-9)
    # a different supply voltage scales the line: U = 12 V instead of 24 V doubles U_req/U
    opt3 = mo.SizingOptions(copper_coefficient=0.0, magnet_coefficient=0.0, thermal_bins=4, supply_voltage_V=12.0)
    r3 = mo.evaluate_chunk(mo._load_features(load, opt3), _params(), opt3)
    assert r3["voltage.value"][0, 0] == pytest.approx(2 * (20 / 300 + 0.155), rel=1e-12)


def test_direct_drive_has_no_gear_checks_and_peak_rating_is_used_when_given():
    opt = mo.SizingOptions(copper_coefficient=0.0, magnet_coefficient=0.0, thermal_bins=4)
    p = _params(N=1.0, eta=1.0, J_g=0.0, tau_int_g=np.inf, tau_cont_g=np.inf, omega_in_g=np.inf, tau_peak=0.5)
    r = mo.evaluate_chunk(mo._load_features(_hand_load(), opt), p, opt)
    for k in ("gear_peak_torque", "gear_rms_torque", "gear_input_speed"):
        assert r[f"{k}.status"][0, 0] == mo.NA
    # tau_m = 2e-5 * 100 + 1.0 = 1.002 at sample 0, vs the 0.5 N*m peak rating: fails
    assert r["peak_torque.value"][0, 0] == pytest.approx(1.002)
    assert r["peak_torque.limit"][0, 0] == pytest.approx(0.5) and r["peak_torque.status"][0, 0] == mo.FAIL


def test_vectorised_checks_equal_the_plain_per_candidate_formulas(paper_problem, shipped, motion_load):
    opt = mo.SizingOptions()
    cand = mo.candidates(shipped)
    r = mo.evaluate_chunk(mo._load_features(motion_load, opt), cand.params, opt)
    w = motion_load.weight
    n_checked = 0
    for c in range(len(cand)):
        omega, tau = mo.operating_points(motion_load, cand, c)
        if not np.all(np.isfinite(tau)):
            assert np.isnan(r["peak_torque.value"][c]).all()
            continue
        n_checked += 1
        np.testing.assert_allclose(r["peak_torque.value"][c], np.abs(tau).max(0), rtol=1e-12)
        np.testing.assert_allclose(r["rms_torque.value"][c], np.sqrt((w[:, None] * tau**2).sum(0) / w.sum()), rtol=1e-10)
        p = {k: v[c] for k, v in cand.params.items()}
        T = r["rating_temperature_C"][c]
        kf, rf = 1 - 0.0012 * (T - 25), 1 + 0.0039 * (T - 25)
        if np.isfinite(p["omega_0"]) and np.isfinite(p["tau_stall"]):
            u = np.abs(omega / p["omega_0"] * kf + tau / p["tau_stall"] * rf / kf).max(0)
            np.testing.assert_allclose(r["voltage.value"][c], u, rtol=1e-10)
    assert n_checked > 50


# ============================================================================ thermal model
def test_thermal_discretisation_matches_the_matrix_exponential():
    R1, R2, tw, tm, h = 8.28, 1.57, 28.8, 78.3, 0.7
    Ad, Bd = mo.thermal_matrices(R1, R2, tw, tm, h)
    Cw, Ch = tw / R1, tm / R2
    A = np.array([[-1 / (R1 * Cw), 1 / (R1 * Cw)], [1 / (R1 * Ch), -1 / (R1 * Ch) - 1 / (R2 * Ch)]])
    E = scipy.linalg.expm(np.block([[A, np.array([[1 / Cw], [0.0]])], [np.zeros((1, 3))]]) * h)
    # expm's rounding is relative to the whole exponential (|E| ~ 1), not to each block (measured 1.1e-15)
    np.testing.assert_allclose(Ad, E[:2, :2], atol=1e-14 * np.abs(E).max())
    np.testing.assert_allclose(Bd, E[:2, 2], atol=1e-14 * np.abs(E).max())


def test_constant_loss_steady_state_by_hand():
    # P = 5 W constant: T_w = 25 + (8.28 + 1.57) * 5 = 74.25 degC, T_h = 25 + 1.57 * 5 = 32.85 degC
    opt = mo.SizingOptions(copper_coefficient=0.0, magnet_coefficient=0.0)
    th = mo.periodic_thermal(np.full((1, 10), 5.0), 2.0, 8.28, 1.57, 28.8, 78.3, opt)
    assert th.winding_max_C[0] == pytest.approx(74.25, rel=1e-9)
    assert th.winding_mean_C[0] == pytest.approx(74.25, rel=1e-9)
    assert th.housing_max_C[0] == pytest.approx(32.85, rel=1e-9)
    # and the cold-start transient reaches it (5 motor time constants: within 1 %)
    t, Tw, Th = mo.thermal_transient(np.full(10, 5.0), 2.0, 8.28, 1.57, 28.8, 78.3, opt, n_cycles=400)
    assert Tw[-1] == pytest.approx(74.25, rel=1e-3) and Th[-1] == pytest.approx(32.85, rel=1e-3)


def test_periodic_steady_state_equals_long_time_stepping():
    rng = np.random.default_rng(3)
    loss = rng.uniform(0, 6, 40)
    opt = mo.SizingOptions()          # copper and magnet coefficients on: the loss depends on T
    th = mo.periodic_thermal(loss[None], 5.0, 8.28, 1.57, 28.8, 78.3, opt)
    t, Tw, _ = mo.thermal_transient(loss, 5.0, 8.28, 1.57, 28.8, 78.3, opt, n_cycles=500, substeps=4)
    last = Tw[-40 * 4 - 1:]
    assert th.winding_max_C[0] == pytest.approx(last.max(), abs=0.02)
    assert th.winding_mean_C[0] == pytest.approx(last[:-1].mean(), abs=0.02)
    assert th.winding_max_C[0] - th.winding_mean_C[0] > 0.05       # the ripple is resolved


def test_thermal_runaway_is_infinite():
    # dT = 100 (1 + 0.0039 dT) / (1 - 0.0012 dT)^2 has no root: the losses outgrow the cooling
    opt = mo.SizingOptions()
    th = mo.periodic_thermal(np.full((1, 8), 10.0), 1.0, 4.0, 6.0, 20.0, 300.0, opt)
    assert th.winding_max_C[0] == np.inf


# ============================================================================ selection
def test_undersized_motor_is_rejected_for_the_right_reason(paper_problem, test_catalog_path):
    cat = mo.load_catalog(test_catalog_path)
    res = mo.select(paper_problem, cat, ["motion"], mo.SizingOptions(direct_drive=False), dt=2e-3)
    tiny = res.candidates.motor_ids.index("tiny")
    ample = res.candidates.motor_ids.index("ample")
    load = res.evaluations[0].load
    # joint 1 of the paper's motion needs ~0.15 N*m: through N = 20, eta = 0.8 that is >= 0.0094 N*m at
    # the motor, twice the tiny motor's 0.005 N*m stall torque; its RMS is far above its 0.001 N*m rating
    assert load.summary()["peak_torque_Nm"][0] == pytest.approx(0.150, abs=0.002)
    for j in range(3):
        assert res.rankings[j].verdict[tiny] == mo.REJECTED
        assert res.status("rms_torque")[tiny, j] == mo.FAIL
        assert res.checks["rms_torque.value"][tiny, j] > 0.001
    assert res.status("peak_torque")[tiny, 0] == mo.FAIL
    assert res.checks["peak_torque.value"][tiny, 0] >= 0.150 / (20 * 0.8) * 0.99
    assert res.checks["peak_torque.limit"][tiny, 0] <= 0.005
    # its winding runs away, so the ratings are taken at its 100 degC maximum: k_t factor
    # 1 - 0.0012 * 75 = 0.91, R factor 1 + 0.0039 * 75 = 1.2925; stall 0.005 * 0.91 / 1.2925 = 0.00352 N*m,
    # nominal 0.001 * 0.91 = 0.00091 N*m
    assert res.checks["winding_temperature.value"][tiny, 0] == np.inf
    assert res.checks["peak_torque.limit"][tiny, 0] == pytest.approx(0.005 * 0.91 / 1.2925, rel=1e-9)
    assert res.checks["rms_torque.limit"][tiny, 0] == pytest.approx(0.00091, rel=1e-9)
    reason = res.reason(tiny, 0)
    assert reason.startswith("peak_torque ") and "> 0.00352 N*m" in reason and "rms_torque" in reason
    assert "> 0.00091 N*m" in reason and "winding_temperature runaway > 100 degC" in reason
    # the gearhead itself is fine for both
    assert (res.status("gear_peak_torque")[tiny] == mo.PASS).all()
    # the ample motor passes everything and is recommended at every joint
    assert res.success
    for j in range(3):
        assert res.rankings[j].verdict[ample] == mo.FEASIBLE and res.rankings[j].best == ample
    s = res.summary()
    assert s["joints"][0]["best"]["motor"] == "ample" and s["joints"][0]["best"]["gearhead"] == "g20"
    # one margin everywhere (issue 20 item 6): rating / need, >= 1 passes; 1 / (1 - fraction of the limit left)
    frac = res.checks["peak_torque.margin"][ample, 0]
    assert 0 < frac < 1 and s["joints"][0]["n_feasible"] == 1
    assert s["joints"][0]["peak_torque_margin"] == pytest.approx(1.0 / (1.0 - frac), rel=1e-12)
    assert s["joints"][0]["peak_torque_margin"] > 1


def test_ranking_by_mass_and_by_margin():
    # three feasible candidates at one joint: masses 1, 2, unknown; margins 0.2, 0.5, 0.9
    C = 3
    checks = {}
    for k in mo.CHECKS:
        checks[f"{k}.status"] = np.zeros((C, 3), np.int8)
        checks[f"{k}.margin"] = np.full((C, 3), 0.95)
    checks["voltage.margin"][:, 0] = [0.2, 0.5, 0.9]
    params = {k: np.full(C, np.nan) for k in mo._PARAMS}
    params.update(mass_m=np.array([1.0, 2.0, np.nan]), mass_g=np.zeros(C), N=np.ones(C))
    cand = mo.CandidateSet(np.arange(C), np.full(C, -1), params, ("a", "b", "c"), ("d",) * 3)
    by_mass = mo.rank(checks, cand, "mass")[0]
    assert list(by_mass.order) == [0, 1, 2]                     # unknown mass last
    by_margin = mo.rank(checks, cand, "margin")[0]
    assert list(by_margin.order) == [2, 1, 0]
    checks["rms_torque.status"][0, 0] = mo.FAIL
    checks["rms_torque.margin"][0, 0] = -0.3
    checks["winding_temperature.status"][1, 0] = mo.SKIP
    r = mo.rank(checks, cand, "mass")[0]
    assert list(r.order) == [2, 1, 0] and list(r.verdict) == [mo.REJECTED, mo.UNVERIFIED, mo.FEASIBLE]
    assert r.min_margin[0] == pytest.approx(-0.3)


def test_unpublished_mass_of_every_winner_is_said_in_the_message(paper_problem, shipped):
    # the shipped maxon EC 45 flat rows list mass_kg as unpublished: among them alone no winner has a
    # known mass, so the study ranks by margin and says so instead of claiming "best by mass"
    cand = mo.candidates(shipped)
    maxon = np.array([i for i, m in enumerate(cand.motor_ids) if m.startswith("maxon-EC45flat")])
    assert all("mass_kg" in shipped.motor(cand.motor_ids[i]).unpublished for i in maxon)
    r = mo.select(paper_problem, shipped, ["motion"], dt=1e-2, cand=cand.take(maxon))
    assert all(rk.best is not None and not np.isfinite(r.candidates.mass[rk.best]) for rk in r.rankings)
    assert "best by mass" not in r.message and "best by margin (mass unknown for every feasible candidate)" in r.message
    assert all(e["mass_kg"] is None for e in r.decision())


def test_local_threads_and_dask_cluster_agree(paper_problem, shipped):
    distributed = pytest.importorskip("distributed")
    opt = mo.SizingOptions(chunk_size=48)            # several blocks
    cyc = mo.duty_cycle(paper_problem, "motion", dt=5e-3)
    local = mo.select(paper_problem, shipped, [cyc], opt, workers=2)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        remote = mo.select(paper_problem, shipped, [cyc], opt, scheduler=client)
        assert remote.backend.startswith("dask")
        remote_by_address = mo.select(paper_problem, shipped, [cyc], opt, scheduler=cluster.scheduler_address)
    single = mo.select(paper_problem, shipped, [cyc], mo.SizingOptions(chunk_size=10_000), workers=1)
    assert set(local.checks) == set(remote.checks)
    for k in local.checks:
        np.testing.assert_array_equal(local.checks[k], remote.checks[k], err_msg=k)
        np.testing.assert_array_equal(local.checks[k], remote_by_address.checks[k], err_msg=k)
        # other chunking, same sums: rounding of each check's own scale (N*m, V, degC, ...; measured: identical)
        v = np.abs(np.asarray(single.checks[k], float))
        scale = v[np.isfinite(v)].max(initial=0.0)        # inf / nan entries (no need) must match exactly
        np.testing.assert_allclose(local.checks[k], single.checks[k], rtol=1e-12, atol=1e-14 * scale, err_msg=k)
    for a, b in zip(local.rankings, remote.rankings):
        np.testing.assert_array_equal(a.order, b.order)
    assert local.summary()["joints"] == remote.summary()["joints"]


def test_bad_scheduler_address_is_an_input_error(paper_problem, test_catalog_path, monkeypatch):
    monkeypatch.setattr("shoulder_ctrl.motors.runner.SCHEDULER_TIMEOUT_S", 1)
    with pytest.raises(InputError, match=r"--scheduler tcp://127\.0\.0\.1:1: cannot connect"):
        mo.select(paper_problem, mo.load_catalog(test_catalog_path), ["motion"], dt=1e-2,
                  scheduler="tcp://127.0.0.1:1")


def test_cycles_from_csv_with_dwell_and_bad_specs(tmp_path, paper_problem):
    t = np.linspace(0, 1, 51)
    rows = ["t,alpha,beta,gamma"] + [f"{x},{0.2 * np.sin(2 * np.pi * x)},{0.1 * x},0" for x in t]
    (tmp_path / "c.csv").write_text("\n".join(rows) + "\n")
    cyc = mo.duty_cycle(paper_problem, str(tmp_path / "c.csv"), dt=1e-2, dwell=0.5)
    assert cyc.period == pytest.approx(1.5) and cyc.weight.sum() == pytest.approx(1.5)
    assert np.all(cyc.dpsi[-1] == 0) and cyc.weight[-1] == pytest.approx(0.5)
    load = mo.joint_loads(paper_problem, cyc)
    g = paper_problem.model.np.inverse_dynamics(cyc.psi[-1], np.zeros(3), np.zeros(3))
    np.testing.assert_allclose(load.tau[-1], g, rtol=1e-12)     # the dwell holds against gravity
    with pytest.raises(InputError, match=r"--cycle 'walk': must be 'motion', 'plan:METHOD'"):
        mo.duty_cycle(paper_problem, "walk")
    with pytest.raises(InputError, match="file not found"):
        mo.duty_cycle(paper_problem, str(tmp_path / "none.csv"))
    with pytest.raises(InputError, match="dwell = -1 s: must be >= 0"):
        mo.duty_cycle(paper_problem, "motion", dwell=-1)


def test_reference_cycle_from_the_planner(paper_problem, shipped):
    res = mo.select(paper_problem, shipped, ["plan:topp", "motion"], dt=2e-3)
    names = [e.cycle.name for e in res.evaluations]
    assert names == ["plan:topp", "motion"]
    ref = res.evaluations[0].load.summary()
    # the reference timing runs at the problem's 0.3 N*m / 6 rad/s limits (no rotor inertia)
    assert ref["peak_torque_Nm"].max() == pytest.approx(0.3, rel=5e-3)
    assert ref["max_speed_rad_s"].max() == pytest.approx(6.0, rel=5e-3)
    per = [res.for_cycle(k) for k in range(2)]
    # a candidate feasible on both cycles is feasible on each alone
    for j in range(3):
        both = res.rankings[j].verdict == mo.FEASIBLE
        for p in per:
            assert np.all(p.rankings[j].verdict[both] == mo.FEASIBLE)


# ============================================================================ co-design
def test_pareto_front_by_hand():
    mass = np.array([1.0, 2.0, 3.0, 1.5, 2.5, np.nan])
    time_ = np.array([5.0, 3.0, 1.0, 6.0, 3.0, 0.1])
    # (1.5, 6) is dominated by (1, 5); (2.5, 3) by (2, 3); NaN mass is left out
    assert list(mo.pareto_front(mass, time_)) == [0, 1, 2]


def test_codesign_cycle_time_with_the_candidates_own_limits(paper_problem, test_catalog_path):
    cat = mo.load_catalog(test_catalog_path)
    opt = mo.SizingOptions(direct_drive=False)
    cand = mo.candidates(cat, direct_drive=False)
    ample = cand.motor_ids.index("ample")
    cd = mo.codesign(paper_problem, cand, opt, mo.CodesignOptions(refine=2), indices=[ample])
    p = cd.points[0]
    # joint limits at scale 1: torque min(20 * 0.8 * 1.0 (stall), 4.0 (gear)) = 4 N*m; speed: line at
    # 4/16 = 0.25 of stall: 600 * 0.75 = 450 rad/s motor (< 800 gear input) -> 22.5 rad/s at the joint
    assert p.max_torque[0] == pytest.approx(4.0 * 0.995) and p.max_speed[0] == pytest.approx(22.5 * 0.995)
    assert p.verdict == mo.FEASIBLE and np.isfinite(p.cycle_time_s) and 0 < p.torque_scale <= 1
    assert p.mass_kg == pytest.approx(3 * 0.45) and cd.pareto == (0,)
    # independent check: size the candidate on the planned cycle again through select()
    from shoulder_ctrl import timing
    import dataclasses
    tau_s, omega_s, _ = mo._planner_limits({k: v[ample] for k, v in cand.params.items()}, 0.005, p.torque_scale)
    act = dataclasses.replace(paper_problem.actuators, max_torque=np.full(3, tau_s), max_speed=np.full(3, omega_s),
                              rotor_inertia=np.full(3, 1.1e-5), gear_ratio=np.full(3, 20.0))
    plan = timing.plan(dataclasses.replace(paper_problem, mechanism=paper_problem.mechanism.with_actuators(act)),
                       "topp")
    assert plan.duration_s == pytest.approx(p.cycle_time_s, rel=1e-9)
    cyc = mo.cycle_from_motion(plan.trajectory, "own")
    again = mo.select(paper_problem, cat, [cyc], opt, cand=cand.take([ample]))
    assert all(r.verdict[0] == mo.FEASIBLE for r in again.rankings)
    # faster than the reference cycle (0.57 s at 0.3 N*m): this actuator has far more torque
    assert p.cycle_time_s < 0.57


def test_codesign_on_a_dask_cluster_equals_the_local_sweep(paper_problem, test_catalog_path):
    distributed = pytest.importorskip("distributed")
    cand = mo.candidates(mo.load_catalog(test_catalog_path), direct_drive=False)
    opt, copt = mo.SizingOptions(direct_drive=False), mo.CodesignOptions(refine=1)
    idx = [cand.motor_ids.index("ample")]
    local = mo.codesign(paper_problem, cand, opt, copt, indices=idx)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        remote = mo.codesign(paper_problem, cand, opt, copt, indices=idx, scheduler=cluster.scheduler_address)
    a, b = local.points[0], remote.points[0]
    assert (a.cycle_time_s, a.torque_scale, a.verdict, a.plans) == (b.cycle_time_s, b.torque_scale, b.verdict, b.plans)


# ============================================================================ CLI and stage
def test_cli_select_motors_writes_tables_csv_json(tmp_path, test_catalog_path):
    out = tmp_path / "m"
    res = runner.invoke(app, ["select-motors", str(PAPER_PROBLEM), "--catalog", str(test_catalog_path),
                              "--cycle", "motion", "--dt", "0.005", "--out", str(out), "--json", str(tmp_path / "s.json"),
                              "--show-rejected"])
    assert res.exit_code == 0, res.output
    s = json.loads((tmp_path / "s.json").read_text())
    assert len(s["joints"]) == 3
    for j in s["joints"]:
        assert set(j["best"]) >= {"motor", "gearhead", "ratio"}
        assert {"n_feasible", "peak_torque_margin", "rms_torque_margin"} <= set(j)
    best = s["joints"][0]["best"]
    assert (best["motor"], best["gearhead"], best["ratio"]) == ("ample", "g20", 20.0)
    assert best["mass_kg"] == pytest.approx(0.3 + 0.15)
    rows = (out / "candidates.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + 3 * 4                        # 2 motors x (1 gearhead + direct) x 3 joints
    assert "peak_torque_rating_need" in rows[0] and "reason" in rows[0]     # rating / need (issue 20 item 6)
    assert (out / "operating_points.png").is_file() and (out / "thermal.png").is_file()
    assert "tiny" in res.output and "fails" in res.output


def test_cli_bad_input_exits_2_and_infeasible_exits_1(tmp_path, test_catalog_path):
    res = runner.invoke(app, ["select-motors", str(PAPER_PROBLEM), "--objective", "speed", "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and res.stderr.strip() == "error: objective = 'speed': must be one of mass, margin, cost"
    bad = tmp_path / "bad.toml"
    bad.write_text(TEST_CATALOG.replace("mass_kg = 0.3", "mass_kg = -0.3"))
    res = runner.invoke(app, ["select-motors", str(PAPER_PROBLEM), "--catalog", str(bad), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and len(res.stderr.strip().splitlines()) == 1
    assert "motor[0].mass_kg = -0.3: must be > 0" in res.stderr and "Traceback" not in res.output
    only_tiny = tmp_path / "tiny.toml"
    only_tiny.write_text(TEST_CATALOG[TEST_CATALOG.index('[[motor]]\nid = "tiny"'):])
    res = runner.invoke(app, ["select-motors", str(PAPER_PROBLEM), "--catalog", str(only_tiny), "--cycle", "motion",
                              "--dt", "0.01", "--out", str(tmp_path / "o2")])
    assert res.exit_code == 1 and "no candidate passes every check" in res.output


def test_selection_config_table_is_validated(tmp_path, paper_problem):
    import dataclasses
    prob = dataclasses.replace(paper_problem, raw=dict(paper_problem.raw, selection={"dwell": 0.5, "objective": "margin",
                                                                                      "cycles": ["motion"]}))
    st = mo.study_settings(prob)
    assert st.dwell == 0.5 and st.sizing.objective == "margin" and st.cycles == ("motion",)
    assert mo.study_settings(prob, dwell=0.0, cycles=["plan:topp"]).dwell == 0.0
    bad = dataclasses.replace(paper_problem, raw=dict(paper_problem.raw, selection={"dwel": 0.5}))
    with pytest.raises(ProblemFileError, match=r"selection\.dwel: unknown key"):
        mo.study_settings(bad)
    bad = dataclasses.replace(paper_problem, raw=dict(paper_problem.raw, selection={"dwell": -1}))
    with pytest.raises(ProblemFileError, match=r"selection\.dwell = -1: must be >= 0"):
        mo.study_settings(bad)


def test_main_job_stage(tmp_path, paper_problem):
    from shoulder_ctrl.pipeline import STAGES
    assert "select-motors" in [name for name, _ in STAGES]
    import dataclasses
    # the sizing stage alone: the closed loop over its top configurations (tests/test_selection_loop.py) off
    prob = dataclasses.replace(paper_problem, raw=dict(paper_problem.raw, selection={"cycles": ["motion"], "dt": 0.005,
                                                                                      "closed_loop_candidates": 0}))
    rep = dict(STAGES)["select-motors"](prob, tmp_path, {})
    assert rep.success and rep.name == "select-motors"
    assert len(rep.summary["joints"]) == 3 and "Joint 1" in rep.markdown
    assert (tmp_path / "motors" / "candidates.csv").is_file()


def test_candidates_csv_is_the_cell_by_cell_rendering(paper_problem, shipped):
    # the CSV is formatted a column at a time (issue 20: 58k cells on the shipped catalogue); every cell is
    # the text of the one-cell rules (_csvnum of the number, rating_ratio of the margin), rows in rank order
    import csv
    import io

    from shoulder_ctrl.motors.checks import CHECKS, STATUS_NAMES, VERDICTS
    from shoulder_ctrl.motors.decision import rating_ratio
    from shoulder_ctrl.report.motors import _csvnum, candidates_csv
    res = mo.select(paper_problem, shipped, ["motion"], dt=1e-2)
    cs = res.candidates
    rows = list(csv.reader(io.StringIO(candidates_csv(res))))
    want = []
    for j, r in enumerate(res.rankings):
        for rank, c in enumerate(r.order, start=1):
            row = [j + 1, rank, cs.motor_ids[c], cs.gear_ids[c], f"{cs.ratio[c]:g}", _csvnum(cs.mass[c]),
                   _csvnum(cs.cost[c]), VERDICTS[int(r.verdict[c])], _csvnum(rating_ratio(r.min_margin[c])),
                   res.binding_check(c, j), _csvnum(res.checks["winding_max_C"][c, j]),
                   _csvnum(res.checks["rating_temperature_C"][c, j])]
            for chk in CHECKS:
                row += [_csvnum(res.checks[f"{chk}.value"][c, j]), _csvnum(res.checks[f"{chk}.limit"][c, j]),
                        _csvnum(rating_ratio(res.checks[f"{chk}.margin"][c, j])),
                        STATUS_NAMES[int(res.checks[f"{chk}.status"][c, j])]]
            want.append([str(x) for x in row] + [res.reason(c, j)])
    assert rows[1:] == want
    assert len(want) == 3 * len(cs.motor_ids)
    cells = {x for row in want for x in row}
    assert "" in cells and "inf" in cells               # NaN (a check not run) and inf (nothing needed) occur


def test_rating_ratios_is_rating_ratio_elementwise():
    from shoulder_ctrl.motors.decision import rating_ratio, rating_ratios
    m = np.array([np.nan, 1.0, 1.5, np.inf, -np.inf, 0.0, 0.3, -2.0, 1 - 1e-12, 1e-300, -1e300])
    np.testing.assert_array_equal(rating_ratios(m), [rating_ratio(x) for x in m])   # bit for bit, NaN included

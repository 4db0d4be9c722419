"""Problem files: every shipped file loads; bad input is a one-line error naming file, key, value, rule."""

import re
from pathlib import Path

import numpy as np
import pytest

import shoulder_ctrl
from shoulder_ctrl.errors import ProblemFileError
from conftest import PAPER_PROBLEM, PROBLEMS

BASE = PAPER_PROBLEM.read_text()


@pytest.mark.parametrize("path", sorted(PROBLEMS.glob("*.toml")), ids=lambda p: p.name)
def test_every_problem_file_loads_and_builds(path):
    problem = shoulder_ctrl.load_problem(path)
    m = problem.model
    tau = m.np.inverse_dynamics(np.zeros(3), np.zeros(3), np.zeros(3))
    assert tau.shape == (3,) and np.all(np.isfinite(tau))


def test_paper_problem_contents(paper_problem):
    mech = paper_problem.mechanism
    assert np.array_equal(mech.base_axes, np.eye(3))
    assert np.array_equal(mech.platform_axes, [[0, 0, 1], [1, 0, 0], [0, 1, 0]])
    assert np.isclose(mech.platform.mass, 2800 * 0.05**3)
    assert np.array_equal(mech.gravity, [0, 0, -9.8])
    assert np.array_equal(mech.actuators.max_torque, [0.3] * 3)
    psi, dpsi, ddpsi = paper_problem.motion.sample(np.array([0.1]))
    assert np.allclose(psi[0], np.pi / 6 * np.array([np.sin(0.6), np.cos(0.6), np.sin(0.6)]))
    assert np.allclose(ddpsi[0], -36 * psi[0])


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "p.toml"
    p.write_text(text)
    return p


def edit(old: str, new: str) -> str:
    assert old in BASE, old
    return BASE.replace(old, new, 1)


CASES = [
    # (old text, new text, message regex)
    ("l1 = 0.080", "l1 = -0.080", r"mass_model\.l1 = -0\.08: must be > 0"),
    ("l3 = 0.150", "l3 = 0", r"mass_model\.l3 = 0: must be > 0"),
    ("l2 = 0.050", 'l2 = "50 mm"', r"mass_model\.l2 = '50 mm': must be a number, not str"),
    ("rod_density = 0.63", "rod_density = 0.63\nrod_densty = 1", r"mass_model\.rod_densty: unknown key"),
    ("rod_density = 0.63", "", r"mass_model\.rod_density: required key is missing"),
    ('kind = "rods"', 'kind = "tubes"', r"mass_model\.kind = 'tubes': must be one of 'rods', 'rigid'"),
    ("[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]", "[[1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 1.0]]",
     r"mechanism\.base_axes\[1\] = \[0, 2, 0\]: must be a unit vector"),
    ("working_mode = [1, 1, 1]", "working_mode = [1, 1, 1]\nlink_angles = [0.3, 0.4]",
     r"mechanism\.link_angles = \[0\.3, 0\.4\]: limb 1 cannot be assembled at psi = 0: angle\(U_1, V_10\) = 1\.5708 rad "
     r"must lie in \[\|alpha1 - alpha2\|, alpha1 \+ alpha2\] = \[0\.1, 0\.7\] rad"),
    ("working_mode = [1, 1, 1]", "working_mode = [1, 1, 1]\nlink_angles = [[1.2, 1.3], [1.2, 3.2], [1.2, 1.3]]",
     r"mechanism\.link_angles = .*alpha2 of limb 2 = 3\.2 rad: must lie in \(0, pi\)"),
    ("working_mode = [1, 1, 1]", "working_mode = [1, 1, 1]\nlink_angles = [1.2, 1.3]",
     r"mass_model\.kind = 'rods': the paper's L-shaped rods need link angles of 90 deg"),
    ("working_mode = [1, 1, 1]", "working_mode = [1, 0, 1]", r"mechanism\.working_mode\[1\] = 0: must be \+1 or -1"),
    ("max_torque = 0.3", "max_torque = [0.3, -1.5, 0.3]", r"actuators\.max_torque\[1\] = -1\.5: must be > 0"),
    ("max_speed = 6.0", "max_speed = [6.0, 6.0]", r"actuators\.max_speed = \[6, 6\]: must have 3 entries, not 2"),
    ('alpha = "pi/6*sin(6*t)"', 'alpha = "pi/6*sin(6*x)"', r"motion\.alpha = 'pi/6\*sin\(6\*x\)': unknown name 'x'"),
    ('alpha = "pi/6*sin(6*t)"', 'alpha = "pi/6*sinn(6*t)"', r"motion\.alpha = .*unknown function 'sinn'"),
    ("duration = 5.0", "duration = -1", r"motion\.duration = -1: must be > 0"),
    ("gravity = [0.0, 0.0, -9.8]", "gravity = [0.0, 0.0, -9.8]\ngravty = 1", r"gravty: unknown key"),
    ("[actuators]", "[actuator]", r"actuator: unknown key"),
    ("counts_per_rev = 16384", "counts_per_rev = -1", r"sensors\.counts_per_rev = -1: must be >= 0"),
    ("counts_per_rev = 16384", "counts_per_rev = [16384, 16384]", r"sensors\.counts_per_rev = .*must have 3 entries"),
    ("delay_ticks = 1 ", "delay_ticks = 0.5 ", r"sensors\.delay_ticks = 0\.5: must be an integer"),
    ("delay_ticks = 1 ", "delay_ticks = 1\nvelocity_cutoff = 500 ", r"sensors\.velocity_cutoff = 500: must be < 500"),
    ("delay_ticks = 1 ", "delay_tick = 1 ", r"sensors\.delay_tick: unknown key"),
]


@pytest.mark.parametrize("old,new,pattern", CASES, ids=[c[2][:40] for c in CASES])
def test_bad_problem_files_give_one_line_errors(tmp_path, old, new, pattern):
    path = write(tmp_path, edit(old, new))
    with pytest.raises(ProblemFileError) as err:
        shoulder_ctrl.load_problem(path)
    msg = str(err.value)
    assert "\n" not in msg
    assert msg.startswith(str(path) + ": ")
    assert re.search(pattern, msg), msg


RIGID = (PROBLEMS / "zhang2015_rigid.toml").read_text()


@pytest.mark.parametrize("old,new,pattern", [
    ("mass = 0.1449", "mass = 0", r"mass_model\.frame_link\.mass = 0: must be > 0"),
    ("[0.0, 0.0, 0.0004415501086956525]]", "[0.0, 0.0, -0.0004415501086956525]]",
     r"mass_model\.frame_link\.inertia = .*must be positive definite"),
    ("[1.9384615384615366e-05, 5.789538461538465e-05, 0.0],", "[1.0e-05, 5.789538461538465e-05, 0.0],",
     r"mass_model\.connecting_link\.inertia = .*must be symmetric"),
    ("inertia = [[0.0001458333333333334, 0.0, 0.0], [0.0, 0.0001458333333333334, 0.0], [0.0, 0.0, 0.0001458333333333334]]",
     "inertia = [[1e-4, 0.0, 0.0], [0.0, 1e-4, 0.0], [0.0, 0.0, 3e-4]]",
     r"mass_model\.platform\.inertia = .*triangle inequality"),
])
def test_bad_rigid_bodies(tmp_path, old, new, pattern):
    assert old in RIGID
    path = write(tmp_path, RIGID.replace(old, new, 1))
    with pytest.raises(ProblemFileError, match=pattern):
        shoulder_ctrl.load_problem(path)


def test_not_toml_and_missing_file(tmp_path):
    with pytest.raises(ProblemFileError, match="not valid TOML"):
        shoulder_ctrl.load_problem(write(tmp_path, "name = \n"))
    with pytest.raises(ProblemFileError, match="file not found"):
        shoulder_ctrl.load_problem(tmp_path / "nope.toml")


def test_problem_error_is_a_value_error():
    assert issubclass(ProblemFileError, ValueError)


def test_table_motion_and_payload(tmp_path):
    t = np.linspace(0, 1, 21)
    text = BASE.split("[motion]")[0] + (
        "[payload]\nmass = 1.2\ncom = [0.0, 0.0, -0.15]\ninertia = [[0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.002]]\n\n"
        "[motion]\nkind = \"table\"\n"
        f"t = {t.tolist()}\nalpha = {(0.2 * np.sin(t)).tolist()}\nbeta = {(0.1 * t).tolist()}\ngamma = {np.zeros(21).tolist()}\n")
    problem = shoulder_ctrl.load_problem(write(tmp_path, text))
    assert problem.mechanism.payload.mass == 1.2
    psi, dpsi, _ = problem.motion.sample(np.array([0.5]))
    assert np.allclose(psi[0], [0.2 * np.sin(0.5), 0.05, 0.0], atol=1e-4)
    assert np.allclose(dpsi[0, 1], 0.1, atol=1e-6)
    bad = text.replace("t = [0.0, 0.05", "t = [0.0, 0.0", 1)
    with pytest.raises(ProblemFileError, match="strictly increasing"):
        shoulder_ctrl.load_problem(write(tmp_path, bad))


def test_sensors_table_is_the_main_jobs_sensing(paper_problem, tmp_path):
    from shoulder_ctrl.problem import MIN_VELOCITY_CUTOFF_HZ, SENSING_NYQUIST_HZ, Sensing
    from shoulder_ctrl.simulation.stage import describe_sensing, realistic_sensors
    from shoulder_ctrl.tuning.target import DEFAULT_RATE_HZ, MIN_VELOCITY_FILTER_HZ
    assert (MIN_VELOCITY_CUTOFF_HZ, SENSING_NYQUIST_HZ) == (MIN_VELOCITY_FILTER_HZ, DEFAULT_RATE_HZ / 2)
    assert paper_problem.sensing == Sensing((16384.0,) * 3, 1, None)
    s = realistic_sensors(None, paper_problem.sensing)
    assert s.counts_per_rev == (16384.0,) * 3 and s.delay_ticks == 1 and s.velocity_cutoff is None
    assert describe_sensing(s) == "encoders 16384 counts/rev, 1 tick delay, differenced velocity"
    # a problem without [sensors] gets the documented defaults; per-joint values and a filter are kept
    bare = shoulder_ctrl.load_problem(write(tmp_path, BASE[:BASE.index("[sensors]")]))
    assert bare.sensing == Sensing() and Sensing().counts_per_rev == (4096.0,) * 3
    per = shoulder_ctrl.load_problem(write(tmp_path, edit("counts_per_rev = 16384", "counts_per_rev = [4096, 0, 8192]\n"
                                                            "velocity_cutoff = 150.0")))
    s = realistic_sensors(None, per.sensing)
    assert s.counts_per_rev == (4096.0, 0.0, 8192.0) and s.velocity_cutoff == 150.0
    assert describe_sensing(s).startswith("encoders 4096/0/8192 counts/rev")

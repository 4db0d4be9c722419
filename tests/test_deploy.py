"""The deploy bundle (issue 21 items 1, 4): the exact timing law of every planner, the export of every
reference kind on every path kind, and ``make check`` (the exported controller against the exported plant
in C) against the simulator, for a PD + feedforward and a computed-torque design.

Short references keep it fast: the point-to-point move (0.3-0.6 s) held 0.2 s, each C build once (module
fixtures; the compiled-simulator cache is shared)."""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from shoulder_ctrl.cli import main
from shoulder_ctrl.problem import load_problem
from shoulder_ctrl.report.writers import write_json
from shoulder_ctrl.timing import plan
from shoulder_ctrl.timing.law import FORMAT, timing_law, trajectory_from_law

ROOT = Path(__file__).resolve().parents[1]
P2P = ROOT / "problems" / "shoulder_point_to_point.toml"
WAYPOINTS = ROOT / "problems" / "shoulder_waypoints.toml"
PAPER = ROOT / "problems" / "zhang2015_shoulder.toml"

needs_cc = pytest.mark.skipif(shutil.which("cc") is None or shutil.which("make") is None,
                              reason="no C compiler or make: the exported C cannot be built")

#: (problem, method): every planner output kind on every path kind (expression, waypoints, point_to_point)
PLANS = [(PAPER, "topp"), (PAPER, "ruckig"), (WAYPOINTS, "smooth"), (WAYPOINTS, "collocation"), (P2P, "topp"),
         (P2P, "smooth")]
_PLANS: dict = {}


def _plan(problem_path: Path, method: str):
    key = (problem_path.stem, method)
    if key not in _PLANS:
        problem = load_problem(problem_path)
        result = plan(problem, method)
        assert result.success, result.message
        _PLANS[key] = (problem, result.trajectory)
    return _PLANS[key]


def _horner(breaks, coefficients, t):
    """An independent evaluation of the JSON's piecewise polynomial: value and two derivatives (numpy
    polyval per interval), the interval found with the file's rule (breaks[i] <= t < breaks[i + 1])."""
    b = np.asarray(breaks, float)
    c = np.asarray(coefficients, float)
    i = np.clip(np.searchsorted(b, t, side="right") - 1, 0, len(b) - 2)
    out = []
    for d in range(3):
        vals = []
        for tk, ik in zip(t, i):
            poly = c[:, ik]
            for _ in range(d):
                poly = np.polyder(poly) if poly.ndim == 1 else np.array([np.polyder(poly[:, j]) for j in range(3)]).T
            x = tk - b[ik]
            vals.append(np.polyval(poly, x) if poly.ndim == 1 else [np.polyval(poly[:, j], x) for j in range(3)])
        out.append(np.asarray(vals, float))
    return out


@pytest.mark.parametrize("problem_path,method", PLANS, ids=lambda v: getattr(v, "stem", v))
def test_timing_law_resamples_to_the_planner_samples(problem_path, method, tmp_path):
    problem, traj = _plan(problem_path, method)
    path = write_json(tmp_path / "timing_law.json", timing_law(traj))
    data = json.loads(path.read_text())
    assert data["format"] == FORMAT and data["planner_kind"] == traj.kind
    t = np.concatenate([traj.time_grid(1000.0), np.linspace(0.0, traj.duration, 37)])
    psi, dpsi, ddpsi = traj.sample(t)
    scale = [max(1.0, np.abs(a).max()) for a in (psi, dpsi, ddpsi)]
    # independently of scipy: the file's coefficients by polyval give s(t) (then the path) or psi(t)
    if data["kind"] == "path":
        law = data["time_law"]
        s, sd, sdd = _horner(law["breaks"], law["coefficients"], t)
        s_ref, sd_ref, sdd_ref = traj.path_state(t)
        # s in [0, 1], sdot up to ~10 1/s, sddot up to ~1e3 1/s^2: rounding of each magnitude
        for a, b in ((s, s_ref), (sd, sd_ref), (sdd, sdd_ref)):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * max(1.0, np.abs(b).max()))
    else:
        law = data["psi_law"]
        for a, b, sc in zip(_horner(law["breaks"], law["coefficients"], t), (psi, dpsi, ddpsi), scale):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * sc)
    # the loader: the same samples (the path rebuilt from its definition) to rounding
    back = trajectory_from_law(data)
    assert back.duration == traj.duration
    for a, b, sc in zip(back.sample(t), (psi, dpsi, ddpsi), scale):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * sc)


def test_timing_law_refuses_what_it_cannot_rebuild():
    from shoulder_ctrl.errors import InputError
    with pytest.raises(InputError, match="format = 'other'"):
        trajectory_from_law({"format": "other"})
    with pytest.raises(InputError, match="reference kind 'expression'"):
        timing_law(load_problem(PAPER).motion)


def _scenario_for(traj, folder: Path, problem_path: Path, extra: str = ""):
    from shoulder_ctrl.scenario import load_scenario
    write_json(folder / "timing_law.json", timing_law(traj))
    text = (f'problem = "{problem_path}"\nextra_time = 0.2\n[reference]\nkind = "trajectory"\nfile = "timing_law.json"\n'
            f'[controller]\nkind = "pd_feedforward"\n{extra}')
    (folder / "scenario.toml").write_text(text)
    return load_scenario(folder / "scenario.toml")


@needs_cc
@pytest.mark.parametrize("problem_path,method", [(PAPER, "ruckig"), (WAYPOINTS, "smooth"), (WAYPOINTS, "collocation"),
                                                 (P2P, "topp")], ids=lambda v: getattr(v, "stem", v))
def test_export_evaluates_every_planner_kind_as_python(problem_path, method, tmp_path):
    from shoulder_ctrl.export import ExportedLibrary, build_shared_library, export_controller
    from shoulder_ctrl.simulation import sample_reference
    problem, traj = _plan(problem_path, method)
    sc = _scenario_for(traj, tmp_path, problem_path)
    result = export_controller(sc, tmp_path / "c", reference=traj)     # the planner's own object
    assert result.reference_kind == {"path": "path", "path_spline": "path_spline"}.get(traj.kind, "poly")
    lib = ExportedLibrary(result, build_shared_library(result))
    t = np.concatenate([np.linspace(0.0, traj.duration, 301), [traj.duration, traj.duration + 0.05]])
    want = sample_reference(traj, t)
    for k, tk in enumerate(t):
        for a, b in zip(lib.reference(tk), want):
            # C against numpy: rounding of each magnitude (ddpsi up to ~300 rad/s^2)
            np.testing.assert_allclose(a, b[k], rtol=0, atol=1e-12 * max(1.0, np.abs(b).max()))


# ---------------------------------------------------------------------------------- the bundle
@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    """The deploy bundle of a short planned move tracked by PD + feedforward and computed torque, with
    encoders, a delay, a velocity filter and seeded noise (so the noise table is exercised)."""
    if shutil.which("cc") is None or shutil.which("make") is None:
        pytest.skip("no C compiler or make")
    from shoulder_ctrl.export.deploy import deploy_bundle
    from shoulder_ctrl.report.deploy import deploy_report
    from shoulder_ctrl.simulation import SensorSettings
    from shoulder_ctrl.simulation.stage import simulate_controllers
    problem, traj = _plan(P2P, "topp")
    sensors = SensorSettings("encoders", counts_per_rev=(16384.0, 16384.0, 4096.0), noise_std=(2e-4, 1e-4, 3e-4),
                             delay_ticks=1, velocity_cutoff=150.0, seed=5)
    runs = simulate_controllers(problem, traj, None, extra_time=0.2, sensors=sensors,
                                kinds=("pd_feedforward", "computed_torque"))
    assert runs.success
    out = tmp_path_factory.mktemp("report")
    result = deploy_bundle(problem, {"trajectory": traj, "simulation": runs}, out / "deploy",
                           kinds=("pd_feedforward", "computed_torque"))
    report = deploy_report(result, problem.model, out)
    return problem, traj, runs, result, report


def test_make_check_matches_the_simulator(bundle):
    problem, traj, runs, result, report = bundle
    assert result.success and report.status == "pass", result.message
    assert [c.kind for c in result.checks] == ["pd_feedforward", "computed_torque"]
    for check, run in zip(result.checks, runs.results):
        m = run.metrics()
        assert check.status == "match", check.output
        # measured on this machine: identical to the last few ulps (<= 1e-13 deg); the bound is 1e-6 deg
        assert abs(check.measured["max_error_deg"] - m["max_error_deg"]) <= 1e-6
        assert abs(check.measured["rms_error_deg"] - m["rms_error_deg"]) <= 1e-6
        assert check.measured["saturated_fraction"] == max(m["saturated_fraction"])
        assert m["max_error_deg"] > 0.01           # a loop that tracks with an error to reproduce
        assert "match (1e-6 deg)" in check.output
        data = (result.folder / check.folder / "shc_check_data.h").read_text()
        assert "#define CHECK_NOISE_ROWS 0 " not in data and "#define CHECK_DELAY 1 " in data


def test_check_fails_when_the_figures_differ(bundle):
    """The check can fail: the report's max error moved by 2e-6 deg (beyond the 1e-6 bound) gives exit 1."""
    problem, traj, runs, result, report = bundle
    folder = result.folder / result.checks[0].folder
    data = folder / "shc_check_data.h"
    text = data.read_text()
    line = next(ln for ln in text.splitlines() if ln.startswith("static const double EXPECTED[3]"))
    values = [float(v) for v in line.split("{")[1].split("}")[0].split(",")]
    values[0] += 2e-6
    data.write_text(text.replace(line, "static const double EXPECTED[3] = {" + ", ".join(repr(v) for v in values) + "};"))
    try:
        for name in ("shc_check.o", "shc_check"):
            (folder / name).unlink(missing_ok=True)
        build = subprocess.run(["make", "-s", "shc_check", "WARNINGS=-Wall -Wextra -pedantic -Werror"], cwd=folder,
                               capture_output=True, text=True)
        assert build.returncode == 0, build.stderr
        res = subprocess.run(["./shc_check"], cwd=folder, capture_output=True, text=True)
        assert res.returncode == 1 and "MISMATCH" in res.stdout, res.stdout
    finally:
        data.write_text(text)


def test_scenario_reproduces_the_closed_loop(bundle, tmp_path):
    problem, traj, runs, result, report = bundle
    for check, run in zip(result.checks, runs.results):
        summary = tmp_path / f"{check.kind}.json"
        assert main(["simulate", str(result.folder / check.scenario), "--out", str(tmp_path / check.kind),
                     "--json", str(summary)]) == 0
        s = json.loads(summary.read_text())
        m = run.metrics()
        # the same reference (the timing law), gains, sensing and seed: the same run (measured: bit for bit)
        assert abs(s["max_error_deg"] - m["max_error_deg"]) <= 1e-9
        assert abs(s["rms_error_deg"] - m["rms_error_deg"]) <= 1e-9
        assert s["saturated_fraction"] == m["saturated_fraction"]


def test_bundle_files_and_units(bundle):
    problem, traj, runs, result, report = bundle
    folder = result.folder
    manifest = json.loads((folder / "deploy.json").read_text())
    for rel in manifest["files"]:
        assert (folder / rel).is_file(), rel
    for name in ("timing_law.json", "trajectory.csv", "trajectory_joint_trajectory.json", "scenario_pd_feedforward.toml",
                 "c_pd_feedforward/Makefile", "c_computed_torque/shc_check.c"):
        assert name in manifest["files"], name
    with open(folder / "trajectory.csv") as f:
        rows = list(csv.reader(f))
    assert rows[0][:2] == ["t (s)", "theta1 (rad)"] and rows[0][-1] == "tau_ff3 (N*m)"
    t = np.array([float(r[0]) for r in rows[1:]])
    np.testing.assert_array_equal(t, traj.time_grid(runs.rate_hz))         # k / rate, then the end
    jt = json.loads((folder / "trajectory_joint_trajectory.json").read_text())
    assert len(jt["points"]) == len(t)
    assert "deploy/c_pd_feedforward/" in report.markdown and "match" in report.markdown


def test_an_interrupt_stops_the_check_build(bundle, tmp_path):
    """Ctrl-C while ``make check`` compiles: the build goes through interrupts.run, so the compiler's
    process group is killed and the caller gets Interrupted (the check program is never linked)."""
    import sys
    from conftest import HANG_S
    problem, traj, runs, result, report = bundle
    folder = tmp_path / "c"
    shutil.copytree(result.folder / result.checks[0].folder, folder)
    for built in [*folder.glob("*.o"), folder / "shc_check"]:
        built.unlink(missing_ok=True)
    code = ("import sys; from pathlib import Path; from shoulder_ctrl import interrupts; "
            "from shoulder_ctrl.export.deploy import _run_check; interrupts.install(); "
            "\ntry:\n    _run_check(Path(sys.argv[1]), 'cc')\nexcept interrupts.Interrupted:\n"
            "    print('interrupted'); sys.exit(130)\nprint('finished')")
    # an empty cache: the bundle's own check left its result in the session's, which would answer it
    env = dict(__import__("os").environ, SHOULDER_CTRL_TEST_SIGNAL_AT="compile",
               SHOULDER_CTRL_CACHE=str(tmp_path / "cache"))
    res = subprocess.run([sys.executable, "-c", code, str(folder)], capture_output=True, text=True, env=env,
                         timeout=HANG_S, cwd=ROOT)
    assert res.returncode == 130 and "interrupted" in res.stdout, (res.stdout, res.stderr[-1500:])
    assert "test: SIGINT at compile" in res.stderr
    assert not (folder / "shc_check").exists()


def test_the_check_result_is_cached_for_identical_sources_only(bundle, tmp_path, monkeypatch):
    """A successful ``make check`` is kept in the cache under the hash of its sources, compiler and flags:
    the same folder again is answered from it (said in its output, the same figures); one changed byte
    of a source, or other CFLAGS, builds again; a failing check is not kept."""
    from shoulder_ctrl.export.deploy import CACHED_NOTE, _run_check
    problem, traj, runs, result, report = bundle
    monkeypatch.setenv("SHOULDER_CTRL_CACHE", str(tmp_path / "cache"))
    monkeypatch.delenv("CFLAGS", raising=False)
    folder = tmp_path / "c"
    shutil.copytree(result.folder / result.checks[0].folder, folder)
    built, out, code = _run_check(folder, "cc")
    assert code == 0 and not out.startswith(CACHED_NOTE) and built == result.checks[0].measured
    again, out, code = _run_check(folder, "cc")
    assert code == 0 and out.startswith(CACHED_NOTE) and again == built
    assert not (folder / "shc_check").exists()          # nothing was built the second time (clean left none)
    monkeypatch.setenv("CFLAGS", "-O1 -fno-math-errno")
    _, out, code = _run_check(folder, "cc")
    assert code == 0 and not out.startswith(CACHED_NOTE)
    monkeypatch.delenv("CFLAGS")
    src = folder / "shc_check.c"
    src.write_text(src.read_text() + "\n#error changed\n")
    failed, out, code = _run_check(folder, "cc")
    assert failed is None and code != 0 and "changed" in out
    failed, out, code = _run_check(folder, "cc")
    assert failed is None and code != 0 and not out.startswith(CACHED_NOTE)


def test_cli_export_check_writes_the_check_program(tmp_path):
    assert main(["export", str(ROOT / "sims" / "paper_encoders_4096.toml"), "--out", str(tmp_path), "--check"]) == 0
    assert (tmp_path / "shc_check.c").is_file() and (tmp_path / "shc_check_data.h").is_file()
    assert "\ncheck:\n" in (tmp_path / "Makefile").read_text()
    assert "int shc_encoder_reading(" in (tmp_path / "shc.h").read_text()     # implies --with-plant
    assert "CHECK_HAS_EXPECTED 0" in (tmp_path / "shc_check_data.h").read_text()


# ------------------------------------------------- friction, per-limb rigid bodies, a geared drive
#: a short move (about 50 ms) of a shoulder whose limbs are three different rigid bodies each (as
#: ``shoulder-ctrl identify`` writes them), with a payload; ``{drive}`` is its [actuators] / [drives]
RIGID_PROBLEM = """name = "rigid_limbs_{tag}"
gravity = [0.0, 0.0, -9.8]
[mechanism]
base_axes = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
platform_axes = [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
working_mode = [1, 1, 1]
[mass_model]
kind = "rigid"
[[mass_model.frame_link]]
mass = 0.16
com = [0.09, 0.06, 0.0]
inertia = [[8e-05, 9e-05, 0.0], [9e-05, 0.00037, 0.0], [0.0, 0.0, 0.00045]]
[[mass_model.frame_link]]
mass = 0.14
com = [0.10, 0.07, 0.001]
inertia = [[9e-05, 1e-04, 0.0], [1e-04, 0.00035, 0.0], [0.0, 0.0, 0.00044]]
[[mass_model.frame_link]]
mass = 0.15
com = [0.11, 0.065, -0.001]
inertia = [[7e-05, 9.5e-05, 0.0], [9.5e-05, 0.00036, 0.0], [0.0, 0.0, 0.00043]]
[[mass_model.connecting_link]]
mass = 0.08
com = [0.055, 0.04, 0.0]
inertia = [[1.9e-05, 1.9e-05, 0.0], [1.9e-05, 5.8e-05, 0.0], [0.0, 0.0, 7.7e-05]]
[[mass_model.connecting_link]]
mass = 0.09
com = [0.05, 0.045, 0.0]
inertia = [[2.0e-05, 1.9e-05, 0.0], [1.9e-05, 5.9e-05, 0.0], [0.0, 0.0, 7.8e-05]]
[[mass_model.connecting_link]]
mass = 0.085
com = [0.058, 0.038, 0.0]
inertia = [[1.9e-05, 1.8e-05, 0.0], [1.8e-05, 5.7e-05, 0.0], [0.0, 0.0, 7.6e-05]]
[mass_model.platform]
mass = 0.35
com = [0.0, 0.0, 0.0]
inertia = [[0.000146, 0.0, 0.0], [0.0, 0.000146, 0.0], [0.0, 0.0, 0.000146]]
[payload]
mass = 0.2
com = [0.0, 0.0, -0.03]
inertia = [[1e-4, 0.0, 0.0], [0.0, 1e-4, 0.0], [0.0, 0.0, 5e-5]]
{drive}
[path]
kind = "point_to_point"
start = [-0.1, 0.1, -0.05]
goal = [0.1, -0.05, 0.1]
[sensors]
delay_ticks = 1
"""
#: a geared drive in the file: efficiency, rotor inertia, gear friction, encoder on the motor (rigid gear)
FILE_DRIVE = """[drives]
motor_peak_torque = 0.06
motor_max_speed = 600.0
ratio = 10.0
efficiency = 0.85
rotor_inertia = 2e-6
viscous_friction = 2e-3
coulomb_friction = 5e-3
encoder = "motor"
counts_per_rev = 4096
[actuators]
coulomb_smoothing = 0.02"""
#: joint friction of the bare problem (the selected drive's gear friction adds to it)
BARE_ACTUATORS = """[actuators]
max_torque = 0.5
max_speed = 60.0
viscous_friction = [1e-3, 2e-3, 1.5e-3]
coulomb_friction = [3e-3, 2e-3, 4e-3]
coulomb_smoothing = 0.02"""


def _drive_bundle(problem, out: Path):
    from shoulder_ctrl.export.deploy import deploy_bundle
    from shoulder_ctrl.simulation.stage import realistic_sensors, simulate_controllers
    result = plan(problem, "topp")
    assert result.success, result.message
    runs = simulate_controllers(problem, result.trajectory, None, extra_time=0.1,
                                sensors=realistic_sensors(None, problem.sensing), kinds=("pd_feedforward",))
    assert runs.success
    return runs, deploy_bundle(problem, {"trajectory": result.trajectory, "simulation": runs}, out / "deploy")


def _assert_check_matches(bundle, runs, nx: int):
    check, run = bundle.checks[0], runs.results[0]
    assert bundle.success and check.status == "match", check.output
    m = run.metrics()
    # measured: 1e-14 deg without backlash; with the gap's stiff contact (12 RK4 substeps a tick) the
    # C and the simulator's code round differently and the contact amplifies it: up to ~3e-9 deg
    assert abs(check.measured["max_error_deg"] - m["max_error_deg"]) <= 1e-6
    assert abs(check.measured["rms_error_deg"] - m["rms_error_deg"]) <= 1e-6
    assert check.measured["saturated_fraction"] == max(m["saturated_fraction"])
    data = (bundle.folder / check.folder / "shc_check_data.h").read_text()
    assert f"#define CHECK_NX {nx} " in data


@needs_cc
def test_check_with_friction_rigid_limbs_payload_and_a_geared_drive(tmp_path):
    """make check on a plant with every term the rigid drive has: per-limb rigid bodies, a payload, viscous
    and smoothed Coulomb friction, reflected rotor inertia, gear efficiency, a motor-side encoder."""
    path = tmp_path / "rigid_drive.toml"
    path.write_text(RIGID_PROBLEM.format(tag="drive", drive=FILE_DRIVE))
    problem = load_problem(path)
    act = problem.mechanism.actuators
    assert len({b.mass for b in problem.mechanism.frame_links}) == 3 and problem.mechanism.payload is not None
    assert act.has_losses and np.all(act.coulomb_friction > 0) and np.all(act.reflected_inertia > 0)
    runs, bundle = _drive_bundle(problem, tmp_path)
    _assert_check_matches(bundle, runs, 9)
    assert bundle.scenario_note == "" and not (bundle.folder / "problem_selected.toml").exists()


@needs_cc
def test_selected_drive_with_backlash_is_checked_and_its_problem_file_reproduces_the_loop(tmp_path):
    """The drive a selection picks (problem_with_drives: backlash, efficiency, gear friction added to the
    problem's) in the check (the 15-state plant in C) and in deploy/problem_selected.toml, which the
    scenario names: ``shoulder-ctrl simulate`` of it gives the report's figures."""
    from shoulder_ctrl.drives import Drive
    from shoulder_ctrl.selection_loop import problem_with_drives
    path = tmp_path / "bare.toml"
    path.write_text(RIGID_PROBLEM.format(tag="bare", drive=BARE_ACTUATORS))
    drive = Drive(motor_peak_torque=0.06, motor_max_speed=600.0, ratio=10.0, efficiency=0.85, rotor_inertia=2e-6,
                  viscous_friction=1e-3, coulomb_friction=2e-3, backlash=1e-3, motor_id="test-motor",
                  gearhead_id="test-gear")
    problem = problem_with_drives(load_problem(path), (drive,) * 3)
    runs, bundle = _drive_bundle(problem, tmp_path)
    _assert_check_matches(bundle, runs, 15)
    assert bundle.scenario_note == "", bundle.scenario_note
    selected = load_problem(bundle.folder / "problem_selected.toml")
    assert selected.mechanism.fingerprint() == problem.mechanism.fingerprint()
    np.testing.assert_array_equal(selected.mechanism.actuators.viscous_friction, [2e-3, 3e-3, 2.5e-3])
    scenario = bundle.folder / bundle.checks[0].scenario
    assert 'problem = "problem_selected.toml"' in scenario.read_text()
    summary = tmp_path / "sim.json"
    assert main(["simulate", str(scenario), "--out", str(tmp_path / "sim"), "--json", str(summary)]) == 0
    s, m = json.loads(summary.read_text()), runs.results[0].metrics()
    # the same plant, reference, gains, sensing: the same run (measured: bit for bit)
    assert abs(s["max_error_deg"] - m["max_error_deg"]) <= 1e-9
    assert abs(s["rms_error_deg"] - m["rms_error_deg"]) <= 1e-9
    assert s["saturated_fraction"] == m["saturated_fraction"]

"""The design study's drive objectives (issue 23): the quick sizing of the catalogue's drives, batched over
designs x configurations, against a toy catalogue sized by hand, against the plain per-design path, and
against the full sizing (the motor selection, every check) on the front; the objectives' errors."""

from __future__ import annotations

import math
import re
from dataclasses import replace

import numpy as np
import pytest

from conftest import PROBLEMS
from shoulder_ctrl import load_problem
from shoulder_ctrl.design import evaluate as ev
from shoulder_ctrl.design import study as st
from shoulder_ctrl.design.quick_drives import drive_table, plain_sizing, quick_sizing, task_weights, unpriced
from shoulder_ctrl.design.settings import design_settings
from shoulder_ctrl.errors import ProblemFileError
from shoulder_ctrl.motors.catalog import load_catalog

DESIGN = PROBLEMS / "design_shoulder.toml"

# A toy catalogue: two motors, two gearheads (and the direct drives). Joint-side by hand (N eta tau; gear
# ratings; min(speeds) / N; N^2 (J_m + J_g)):
#   A direct  0.10 kg: peak 0.1, cont 0.05,            speed 1000, r 1e-6
#   A + G10   0.20 kg: motor 0.8 / 0.4,  gear 3 / 2,   speed 80,   r 100 x 1.1e-6 = 1.1e-4
#   A + G100  0.30 kg: motor 5 / 2.5,    gear 8 / 5,   speed 8,    r 1e4 x 1.1e-6 = 1.1e-2
#   B direct  0.30 kg: peak 1,   cont 0.5,             speed 1000, r 1e-5
#   B + G10   0.40 kg: motor 8 / 4,      gear 3 / 2,   speed 80,   r 100 x 1.01e-5 = 1.01e-3
#   B + G100  0.50 kg: motor 50 / 25,    gear 8 / 5,   speed 8,    r 1e4 x 1.01e-5 = 0.101
TOY = """
[[motor]]
id = "A"
manufacturer = "toy"
source = "test"
peak_torque_Nm = 0.1
nominal_torque_Nm = 0.05
max_speed_rad_s = 1000.0
rotor_inertia_kgm2 = 1e-6
mass_kg = 0.1
cost = 10.0
cost_currency = "EUR"

[[motor]]
id = "B"
manufacturer = "toy"
source = "test"
peak_torque_Nm = 1.0
nominal_torque_Nm = 0.5
max_speed_rad_s = 1000.0
rotor_inertia_kgm2 = 1e-5
mass_kg = 0.3
cost = 30.0
cost_currency = "EUR"

[[gearhead]]
id = "G10"
manufacturer = "toy"
source = "test"
ratio = 10.0
efficiency = 0.8
max_continuous_torque_Nm = 2.0
max_intermittent_torque_Nm = 3.0
max_input_speed_rad_s = 800.0
inertia_kgm2 = 1e-7
mass_kg = 0.1
cost = 5.0
cost_currency = "EUR"

[[gearhead]]
id = "G100"
manufacturer = "toy"
source = "test"
ratio = 100.0
efficiency = 0.5
max_continuous_torque_Nm = 5.0
max_intermittent_torque_Nm = 8.0
max_input_speed_rad_s = 800.0
inertia_kgm2 = 1e-7
mass_kg = 0.2
cost = 7.0
cost_currency = "EUR"
"""
#: toy configuration -> (mass kg, cost), in the catalogue's candidate order (motor-major, direct first)
TOY_ORDER = [("A", "direct"), ("A", "G10"), ("A", "G100"), ("B", "direct"), ("B", "G10"), ("B", "G100")]


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    f = tmp_path_factory.mktemp("toy") / "toy.toml"
    f.write_text(TOY)
    return load_catalog(f)


def _load(joints, n=11):
    """tau, dtheta, ddtheta (1, n, 3) constant along n samples from (tau, rate, acceleration) per joint."""
    a = np.array(joints, float)                                     # (3 joints, 3 quantities)
    return tuple(np.broadcast_to(a[:, q], (1, n, 3)).copy() for q in range(3))


def test_toy_catalogue_sized_by_hand(toy):
    table = drive_table(toy, max_inertia_ratio=math.inf)
    assert [(m, g) for m, g in zip(table.motor_ids, table.gear_ids)] == TOY_ORDER
    np.testing.assert_allclose(table.motor_peak, [0.1, 0.8, 5.0, 1.0, 8.0, 50.0], rtol=1e-15)
    np.testing.assert_allclose(table.gear_continuous, [np.inf, 2.0, 5.0, np.inf, 2.0, 5.0], rtol=0)
    np.testing.assert_allclose(table.max_speed, [1000.0, 80.0, 8.0, 1000.0, 80.0, 8.0], rtol=1e-15)
    np.testing.assert_allclose(table.reflected_inertia, [1e-6, 1.1e-4, 1.1e-2, 1e-5, 1.01e-3, 0.101], rtol=1e-12)
    w = task_weights(np.linspace(0, 1, 11), 2.0)
    assert w.sum() == pytest.approx(2.0, rel=1e-15)
    # joint 1: 0.04 N*m -> A direct; joint 2: 0.6 N*m at 5 rad/s -> A + G100 (B direct: RMS 0.6 > 0.5; A + G10:
    # 0.6 > 0.4); joint 3: the same at 20 rad/s -> B + G10 (A + G100 only 8 rad/s)
    loads = [_load([(0.04, 5, 0), (0.6, 5, 0), (0.6, 20, 0)]),
             # joint 3 at 100 rad/s: only the direct drives are fast enough, and neither has the torque: B direct
             # needs max(0.6 / 1, 0.6 / 0.5, 0.1) = 1.2 of its ratings, the least need of any configuration
             _load([(0.04, 5, 0), (0.6, 5, 0), (0.6, 100, 0)]),
             # the reflected inertia: joint 2 accelerating at 500 rad/s^2 at the middle sample only: A + G100's motor
             # needs 0.6 + 0.011 x 500 = 6.1 > 5 there (its RMS, sqrt((0.2 x 6.1^2 + 1.8 x 0.6^2) / 2) = 2.01 <= 2.5,
             # passes) -> B + G10 (0.6 + 0.505 = 1.105 <= 8, its gear the link's 0.6 <= 3); joint 3, 3.5 N*m at
             # 50 rad/s^2: A + G100's motor RMS 3.5 + 0.55 > 2.5, B + G10's gear 3.5 > 3, B + G100: its motor
             # 3.5 + 5.05 = 8.55 <= 50 and its gear the link's 3.5 <= 8 (8.55 with the rotor's torque would not pass)
             _load([(0.04, 5, 0), (0.6, 5, 0), (3.5, 5, 50)])]
    tau, dth, ddth = (np.concatenate(a) for a in zip(*loads))
    ddth[2, 5, 1] = 500.0
    inertia = np.full((3, 3), 1e-3)
    q = quick_sizing(table, tau, dth, ddth, w, inertia)
    np.testing.assert_array_equal(q["pick"], [[0, 2, 4], [0, 2, -1], [0, 4, 5]])
    np.testing.assert_allclose(q["drive_mass"], [0.1 + 0.3 + 0.4, np.inf, 0.1 + 0.4 + 0.5], rtol=1e-15)
    np.testing.assert_allclose(q["drive_cost"], [10 + 17 + 35, np.inf, 10 + 35 + 37], rtol=1e-15)
    assert q["drive_catalog_ratio"][1] == pytest.approx(1.2, rel=1e-14)
    assert q["drive_catalog_ratio"][0] <= 1.0 and q["drive_catalog_ratio"][2] <= 1.0
    # the plain path: each drive model in turn, numpy's trapezoid
    for k in range(3):
        p = plain_sizing(table, tau[k], dth[k], ddth[k], np.linspace(0, 2.0, 11), np.broadcast_to(np.eye(3) * 1e-3, (11, 3, 3)))
        assert p["picks"] == list(q["pick"][k])
        for key in ("drive_mass", "drive_cost", "drive_catalog_ratio"):
            assert p[key] == pytest.approx(q[key][k], rel=1e-14), (k, key)
    # the inertia-ratio rule (load inertia / (N^2 J_m) <= 10): joint 1 with a 0.01 kg*m^2 link: A direct (ratio
    # 1e4), A + G10 (100) and B direct (1000) break it, A + G100 (1) does not
    ruled = replace(table, max_inertia_ratio=10.0)
    q = quick_sizing(ruled, tau[:1], dth[:1], ddth[:1], w, np.array([[1e-2, 1e-6, 1e-6]]))
    assert q["pick"][0, 0] == 2 and q["joint_mass"][0, 0] == pytest.approx(0.3, rel=1e-15)


def test_table_takes_the_drive_models_ratings():
    """The shipped catalogue's table: the ratings are the drive models' (Drive.joint_peak_torque = min of the
    motor's and the gear's terms, ...), the masses the catalogue's; no row has a cost, so drive_cost is refused."""
    from shoulder_ctrl.motors.catalog import candidates
    cat = load_catalog()
    table = drive_table(cat)
    assert len(table) + table.left_out == len(candidates(cat)) and len(table) > 50
    for c, d in enumerate(table.drives):
        assert d.joint_peak_torque == min(table.motor_peak[c], table.gear_peak[c])
        assert d.joint_continuous_torque == min(table.motor_continuous[c], table.gear_continuous[c])
        assert d.joint_max_speed == table.max_speed[c] and d.reflected_inertia == table.reflected_inertia[c]
    m = {r.id: r.values.get("mass_kg", np.nan) for r in cat.motors}
    g = {r.id: r.values.get("mass_kg", np.nan) for r in cat.gearheads} | {"direct": 0.0}
    np.testing.assert_allclose(table.mass, [m[a] + g[b] for a, b in zip(table.motor_ids, table.gear_ids)], rtol=1e-15)
    assert not table.priced and "gives no cost" in unpriced(cat)


@pytest.fixture(scope="module")
def problem():
    return load_problem(DESIGN)


@pytest.fixture(scope="module")
def drive_study(problem):
    s = replace(design_settings(problem), objectives=("cycle_time", "drive_mass"), population=16, evaluations=64,
                chosen=2)
    return s, st.run_design(problem, s)


def test_batched_drive_mass_equals_the_plain_path(problem):
    """drive_mass, drive_cost and drive_catalog_ratio of a batch = the plain per-design path (the design's own
    bound model's inverse dynamics and joint inertia, each drive model in turn, numpy's trapezoid)."""
    s = design_settings(problem)
    fam = st.make_family(problem, s)
    ctx = ev.Context(fam, ev.samples(problem, s), s.torque_headroom, links=False, drives=st.study_drives(problem, s))
    X = fam.lower + np.random.default_rng(3).random((6, fam.n_free)) * (fam.upper - fam.lower)
    batch = ev.evaluate_block(ctx, X)
    assert np.isfinite(batch["drive_mass"]).sum() >= 3
    for k, x in enumerate(X):
        plain = ev.plain_metrics(ctx, x)
        for name in ("drive_mass", "drive_catalog_ratio"):
            b, p = batch[name][k], plain[name]
            assert (b == pytest.approx(p, rel=1e-9)) if np.isfinite(p) else not np.isfinite(b), (k, name, b, p)
        assert np.isnan(batch["drive_cost"][k]) and np.isnan(plain["drive_cost"])      # an unpriced catalogue
    # the context as a Dask worker gets it (pickled, the drive table with it): the same numbers
    import pickle
    again = ev.evaluate_block(pickle.loads(pickle.dumps(ctx)), X)
    np.testing.assert_array_equal(again["drive_mass"], batch["drive_mass"])
    np.testing.assert_array_equal(again["drive_catalog_ratio"], batch["drive_catalog_ratio"])
    # without a drive table (no drive objective) the metrics are NaN and the study's constraints unchanged
    bare = ev.evaluate_block(replace(ctx, drives=None), X[:2])
    assert np.isnan(bare["drive_mass"]).all() and st.constraints(s, bare).shape[1] == 4


def test_quick_sizing_against_the_full_sizing(problem, drive_study):
    """The front's designs (and the problem's own design): the quick sizing's lightest configuration per joint
    is the full sizing's (motors.selection.select, every check), up to the motor's winding (a voltage variant
    of the same mass, which the full sizing picks by its margins: the voltage line can refuse one), or the
    full sizing refuses the quick pick and the quick mass is below the full one (a lower bound)."""
    from shoulder_ctrl.design.drives import task_cycle
    from shoulder_ctrl.motors.checks import REJECTED
    from shoulder_ctrl.motors.selection import select
    from shoulder_ctrl.parametric import bind, parameter_vector
    s, result = drive_study
    fam = result.family
    fine = ev.Context(fam, ev.samples(problem, s, fine=2), s.torque_headroom, drives=st.study_drives(problem, s))
    table = fine.drives
    cycle = task_cycle(fine.samples)
    same = lower = 0
    assert result.front
    for pt in result.front:
        x = np.array([pt.variables[v] for v in fam.free])
        mech = fam.mechanism(x)
        own = replace(problem, mechanism=mech)
        own.__dict__["model"] = bind(parameter_vector(mech), mech)
        full = select(own, cycles=[cycle], workers=1)
        cs = full.candidates
        # the study's drive mass is the quick sizing's on the re-check grid, its reported full sizing this one
        assert pt.drives["drive_mass_kg"] == pytest.approx(sum(full.best(j)["mass_kg"] for j in range(3)), rel=1e-12)
        dyn = ev.torques(fam, x[None], fine.samples, fine.limits, fine.headroom)
        M = np.asarray(own.model.np.joint_inertia(fine.samples.task_psi)).reshape(-1, 3, 3)
        q = quick_sizing(table, dyn["tau"], dyn["dtheta"], dyn["ddtheta"],
                         task_weights(fine.samples.task_sigma, s.duration), np.einsum("mjj->mj", M).max(axis=0)[None])
        assert q["drive_mass"][0] == pytest.approx(pt.metrics["drive_mass"], rel=1e-12)
        for j in range(3):
            c = int(q["pick"][0, j])
            ci = next(i for i in range(len(cs)) if (cs.motor_ids[i], cs.gear_ids[i]) == (table.motor_ids[c], table.gear_ids[c]))
            b = full.rankings[j].best
            if full.variants.group[ci] == full.variants.group[b]:
                assert cs.mass[b] == table.mass[c]
                same += 1
            else:
                assert full.rankings[j].verdict[ci] == REJECTED and table.mass[c] <= cs.mass[b], full.reason(ci, j)
                lower += 1
    assert same + lower == 3 * len(result.front) and same > 0


def test_drive_objective_study(drive_study):
    """A study with drive_mass as an objective: every reported design has a covering drive at each joint
    (the constraint), its drive mass is finite and the front's metrics carry it."""
    s, result = drive_study
    assert result.success and st.constraints(s, {k: np.zeros(1) for k in ev.METRICS}).shape[1] == 5
    for pt in list(result.front) + [result.baseline, result.reference]:
        assert np.isfinite(pt.metrics["drive_mass"]) and pt.metrics["drive_catalog_ratio"] <= 1.0
        assert "drive_catalog" not in pt.violations


def _with(tmp_path, objectives, extra=""):
    """The shipped design problem with other objectives (and ``extra`` tables at its end)."""
    text = DESIGN.read_text()
    assert 'objectives = ["cycle_time", "moving_mass", "min_dexterity"]' in text
    f = tmp_path / "d.toml"
    f.write_text(text.replace('objectives = ["cycle_time", "moving_mass", "min_dexterity"]', f"objectives = {objectives}")
                 + extra)
    return f


def test_drive_cost_needs_a_priced_catalogue(tmp_path):
    """drive_cost with the shipped (unpriced) catalogue: one line naming design.objectives[k], the value and
    why; with a priced catalogue ([selection] catalog) it loads and the study's evaluations price the picks."""
    f = _with(tmp_path, '["cycle_time", "drive_cost"]')
    with pytest.raises(ProblemFileError) as exc:
        load_problem(f)
    msg = str(exc.value)
    assert "\n" not in msg and re.search(r"design\.objectives\[1\] = 'drive_cost': the catalogue .* gives no cost for "
                                         r"\d+ of its \d+ motor and gearhead rows .*price every row or drop", msg), msg
    (tmp_path / "toy.toml").write_text(TOY)
    f = _with(tmp_path, '["cycle_time", "drive_cost"]', '\n[selection]\ncatalog = "toy.toml"\n')
    p = load_problem(f)
    s = design_settings(p)
    table = st.study_drives(p, s)
    assert table.priced and table.currency == "EUR" and len(table) == 6
    fam = st.make_family(p, s)
    ctx = ev.Context(fam, ev.samples(p, s), s.torque_headroom, links=False, drives=table)
    m = ev.evaluate_block(ctx, fam.lower + 0.5 * (fam.upper - fam.lower))
    assert np.isfinite(m["drive_cost"][0]) and m["drive_cost"][0] in {a + b + c for a in (10, 15, 17, 30, 35, 37)
                                                                       for b in (10, 15, 17, 30, 35, 37)
                                                                       for c in (10, 15, 17, 30, 35, 37)}
    # a misspelt drive objective: did-you-mean, as every key
    with pytest.raises(ProblemFileError, match=r"design\.objectives\[1\] = 'drive_mas': .*did you mean 'drive_mass'"):
        load_problem(_with(tmp_path, '["cycle_time", "drive_mas"]'))


def test_cli_refuses_drive_cost_with_the_shipped_catalogue(tmp_path, capsys):
    """Through the command line: exit 2, one line on stderr naming the key, before any work (no --out)."""
    from shoulder_ctrl.cli import main
    f = _with(tmp_path, '["cycle_time", "drive_cost"]')
    assert main(["design", str(f), "--no-main-job", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "design.objectives[1] = 'drive_cost'" in err and "\n" not in err
    assert not (tmp_path / "o").exists()

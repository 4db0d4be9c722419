"""The shipped motor and gearhead catalogue is one a decision can rest on (issue 20, item 5).

Every row gives the values the checks and the drive model need or lists them as unpublished with
the assumption the checks make; every row names a source that CATALOG_SOURCES.md lists; the
values are physically consistent; no shipped candidate leaves a check "unverified". The loader's
completeness rule is tested on small synthetic catalogues.
"""

import math
import re
import tomllib

import numpy as np
import pytest

from shoulder_ctrl import motors as mo
from shoulder_ctrl.errors import ProblemFileError
from shoulder_ctrl.motors.catalog import ASSUMPTION_RULES, DEFAULT_CATALOG, GEAR_REQUIRED, MOTOR_REQUIRED
from shoulder_ctrl.motors.checks import assumption_notes, assumptions

SOURCES_MD = DEFAULT_CATALOG.parent / "CATALOG_SOURCES.md"
RAW = tomllib.loads(DEFAULT_CATALOG.read_text(encoding="utf-8"))
MOTORS, GEARS = RAW["motor"], RAW["gearhead"]
RPM = 2 * math.pi / 60


@pytest.fixture(scope="module")
def shipped():
    return mo.load_catalog()


@pytest.fixture(scope="module")
def shipped_selection(paper_problem, shipped):
    return mo.select(paper_problem, shipped, ["motion"], dt=5e-3)


# ============================================================================ completeness
@pytest.mark.parametrize("row,required", [(r, MOTOR_REQUIRED) for r in MOTORS] + [(r, GEAR_REQUIRED) for r in GEARS],
                         ids=[r["id"] for r in MOTORS + GEARS])
def test_every_required_value_is_given_or_unpublished_with_an_assumption(row, required):
    # read from the raw TOML, independently of the loader
    unpublished = row.get("unpublished", [])
    assumed = row.get("assumed", {})
    for key in required:
        if key in unpublished:
            assert key not in row, f"{key} both given and unpublished"
            a = assumed[key]
            assert set(a) in ({"value", "why"}, {"rule", "why"}) and len(a["why"]) > 20
            if "rule" in a:
                assert a["rule"] in ASSUMPTION_RULES[key]
        else:
            assert isinstance(row.get(key), (int, float)), f"{key} missing"
    assert set(assumed) == set(unpublished)


def test_shipped_catalogue_declares_and_passes_completeness(shipped):
    assert RAW["complete"] is True and shipped.complete
    assert len(shipped.motors) == len(MOTORS) and len(shipped.gearheads) == len(GEARS)


def test_cost_is_never_invented(shipped):
    # no row has a public price: every cost is unpublished, none is a number
    for row in (*shipped.motors, *shipped.gearheads):
        assert "cost" not in row.values and row.assumed["cost"]["rule"] == "unknown"


# ============================================================================ sources
def _table_lines() -> dict:
    out = {}
    for line in SOURCES_MD.read_text(encoding="utf-8").splitlines():
        m = re.match(r"\| `([A-Za-z0-9]+-[^`]+)` \|", line)          # a row id (keys have no hyphen)
        if m:
            out[m.group(1)] = line
    return out


def test_every_row_names_a_source_listed_in_catalog_sources(shipped):
    lines = _table_lines()
    rows = (*shipped.motors, *shipped.gearheads)
    assert set(lines) == {r.id for r in rows}                # no stale row in the document, none missing
    for r in rows:
        addresses = re.findall(r"(?:https?://|online\.flippingbook\.com/)[^\s,;)']+", r.source)
        assert addresses, f"{r.id}: the source names no address"
        assert any(a in lines[r.id] for a in addresses), f"{r.id}: its source address is not in CATALOG_SOURCES.md"


def test_withdrawn_rows_are_documented_and_absent(shipped):
    text = SOURCES_MD.read_text(encoding="utf-8")
    section = text[text.index("## Withdrawn rows"):]
    withdrawn = re.findall(r"`((?:maxon|faulhaber|robotis|harmonicdrive)-[^`]+)`", section.split("\n## ")[0])
    assert len(withdrawn) == 4
    ids = {r.id for r in (*shipped.motors, *shipped.gearheads)}
    assert not ids & set(withdrawn)


# ============================================================================ physics
def test_motor_values_are_physically_consistent(shipped):
    for m in shipped.motors:
        v = {k: m.value_or_assumed(k) for k in MOTOR_REQUIRED}
        where = m.id
        for k in ("rotor_inertia_kgm2", "terminal_resistance_ohm", "torque_constant_Nm_A", "nominal_voltage_V",
                  "thermal_resistance_winding_housing_K_W", "thermal_resistance_housing_ambient_K_W"):
            assert v[k] > 0, where
        if math.isfinite(v["mass_kg"]):
            assert 0.01 < v["mass_kg"] < 5.0, where
        assert v["nominal_torque_Nm"] < v["stall_torque_Nm"], where
        if math.isfinite(v["peak_torque_Nm"]):
            assert v["peak_torque_Nm"] >= v["nominal_torque_Nm"], where
        # the motor heats slower than its winding; the winding limit is an insulation class
        assert v["thermal_time_constant_motor_s"] > v["thermal_time_constant_winding_s"] > 0, where
        assert 100.0 <= v["max_winding_temperature_C"] <= 200.0, where
        assert v["max_speed_rad_s"] > 0, where
        # k_t k_n = 1 in SI (k_t [N m/A] = 60 / (2 pi k_n [rpm/V])); both printed to 3 digits: 1 %
        assert v["torque_constant_Nm_A"] * v["speed_constant_rad_s_V"] == pytest.approx(1.0, abs=0.01), where


def test_no_load_speed_and_stall_torque_follow_the_motor_constants(shipped):
    n0_dev, stall_dev = {}, {}
    for m in shipped.motors:
        v = m.values
        n0_dev[m.id] = v["no_load_speed_rad_s"] / (v["nominal_voltage_V"] * v["speed_constant_rad_s_V"]) - 1.0
        stall_dev[m.id] = v["stall_torque_Nm"] / (v["torque_constant_Nm_A"] * v["nominal_voltage_V"]
                                                  / v["terminal_resistance_ohm"]) - 1.0
    for i, d in n0_dev.items():
        notes = mo.load_catalog().motor(i).notes
        if i.startswith("faulhaber-3274"):
            # printed ~8 % above U_N k_n for every winding (k_t k_n = 1 holds): documented, copied as printed
            assert 0.07 < d < 0.09 and "no-load speed is ~8 % above" in notes, (i, d)
        else:
            # the no-load current's drop and losses make it a little lower, rounding a little higher
            assert -0.03 <= d <= 0.005, (i, d)
    for i, d in stall_dev.items():
        if i == "faulhaber-3564K024B":
            assert -0.09 < d < -0.07 and "stall torque 371 mNm is ~8 % below" in mo.load_catalog().motor(i).notes
        else:
            assert abs(d) <= 0.01, (i, d)


def test_gearhead_values_are_physically_consistent(shipped):
    for g in shipped.gearheads:
        v = {k: g.value_or_assumed(k) for k in GEAR_REQUIRED}
        assert 0.0 < v["efficiency"] <= 1.0, g.id
        assert v["ratio"] >= 1.0 and v["inertia_kgm2"] > 0 and v["mass_kg"] > 0, g.id
        assert v["max_intermittent_torque_Nm"] >= v["max_continuous_torque_Nm"] > 0, g.id
        assert v["max_input_speed_rad_s"] > 0 and 0 <= v["backlash_rad"] < math.radians(3), g.id
        if "momentary_peak_torque_Nm" in g.values:
            assert g.values["momentary_peak_torque_Nm"] >= v["max_intermittent_torque_Nm"], g.id


def test_thermal_limit_rule_against_rows_that_publish_the_nominal_torque(shipped):
    """The rule's continuous torque, applied to the 8 maxon rows that also publish it: 6-16 % above
    (copper losses only), i.e. the assumption is optimistic by about a tenth, as CATALOG_SOURCES.md says."""
    from shoulder_ctrl.motors.catalog import _apply_rule
    ratios = []
    for m in shipped.motors:
        if "nominal_torque_Nm" in m.values:
            v = m.values
            T = v["max_winding_temperature_C"]
            R_T = v["terminal_resistance_ohm"] * (1 + 0.0039 * (T - 25))
            P = (T - 25) / (v["thermal_resistance_winding_housing_K_W"] + v["thermal_resistance_housing_ambient_K_W"])
            tau = v["torque_constant_Nm_A"] * math.sqrt(P / R_T)          # P = I^2 R(T), tau = k_t I
            assert _apply_rule(m, "nominal_torque_Nm", "thermal_limit") == pytest.approx(tau, rel=1e-12)
            ratios.append(tau / v["nominal_torque_Nm"])
    assert len(ratios) == 8 and 1.05 < min(ratios) and max(ratios) < 1.17


# ============================================================================ checks use the assumptions
def test_no_shipped_candidate_leaves_a_check_unverified(shipped_selection):
    r = shipped_selection
    for chk in mo.CHECKS:
        assert not (r.checks[f"{chk}.status"] == mo.SKIP).any(), chk
    assert all(rk.n_unverified == 0 for rk in r.rankings)
    assert not any(r.reason(c, j).startswith("unverified") for j in range(3) for c in range(len(r.candidates)))


def test_checks_take_the_stated_assumptions(shipped, shipped_selection):
    r, cs = shipped_selection, shipped_selection.candidates
    c = next(i for i in range(len(cs)) if cs.motor_ids[i] == "faulhaber-3564K024B"
             and cs.gear_ids[i] == "harmonicdrive-CSF-17-50-2UH")
    m, g = shipped.motor("faulhaber-3564K024B"), shipped.gearhead("harmonicdrive-CSF-17-50-2UH")
    kf = mo.SizingOptions().torque_constant_factor(r.checks["rating_temperature_C"][c])
    rf = mo.SizingOptions().resistance_factor(r.checks["rating_temperature_C"][c])
    # continuous torque: the thermal_limit rule's value at the rating temperature
    assert r.checks["rms_torque.limit"][c] == pytest.approx(m.value_or_assumed("nominal_torque_Nm") * kf, rel=1e-12)
    # peak: the stall torque at the winding temperature
    assert r.checks["peak_torque.limit"][c] == pytest.approx(m.values["stall_torque_Nm"] * kf / rf, rel=1e-12)
    # winding limit 125 degC assumed; gear input speed 3 500 rpm assumed
    assert (r.checks["winding_temperature.limit"][c] == 125.0).all()
    assert (r.checks["gear_input_speed.limit"][c] == pytest.approx(3500 * RPM, rel=1e-5))
    assert cs.params["eta"][c] == g.assumed["efficiency"]["value"] == 0.6
    said = assumptions(shipped, cs, c, "rms_torque")
    assert any(s.startswith("motor.nominal_torque_Nm: the continuous torque is k_t sqrt(") for s in said)
    assert any(s.startswith("gearhead.efficiency = 0.6 assumed (") for s in said)
    assert assumptions(shipped, cs, c, "inertia_ratio") == []
    # the study says each assumption once
    for line in assumption_notes(shipped):
        assert r.notes.count(line) == 1
    assert any(n.startswith("9 motors list nominal_torque_Nm as unpublished (") and "): the continuous torque is k_t" in n
               for n in r.notes)
    # and the pick says which assumptions it rests on (the shipped pick is a Faulhaber 3564 B row)
    best = r.rankings[0].best
    line = next(n for n in r.notes if n.startswith("the pick of joint") and cs.motor_ids[best] in n)
    row = shipped.motor(cs.motor_ids[best])
    for key in row.assumed:
        assert (f"motor.{key}" in line) == (key not in ("mass_kg", "cost"))


def test_the_selection_on_the_shipped_catalogue_picks_drives_of_known_mass(shipped_selection):
    r = shipped_selection
    for j in range(3):
        best = r.best(j)
        assert best is not None and best["mass_kg"] > 0
    d = r.decision()
    assert all(e["mass_kg"] is not None and e["cost"] is None for e in d)


# ============================================================================ the loader's rule
_MOTOR = """
[[motor]]
id = "m"
manufacturer = "test"
source = "synthetic"
nominal_voltage_V = 24.0
no_load_speed_rad_s = 600.0
stall_torque_Nm = 1.0
torque_constant_Nm_A = 0.04
speed_constant_rad_s_V = 25.0
terminal_resistance_ohm = 1.0
rotor_inertia_kgm2 = 1e-5
thermal_resistance_winding_housing_K_W = 4.0
thermal_resistance_housing_ambient_K_W = 6.0
thermal_time_constant_winding_s = 20.0
thermal_time_constant_motor_s = 300.0
max_winding_temperature_C = 125.0
max_speed_rad_s = 1000.0
mass_kg = 0.3
"""
_ASSUMED = """unpublished = ["nominal_torque_Nm", "peak_torque_Nm", "cost"]
assumed.nominal_torque_Nm = { rule = "thermal_limit", why = "synthetic: derived from the thermal data" }
assumed.peak_torque_Nm = { rule = "stall_torque", why = "synthetic: no peak rating given" }
assumed.cost = { rule = "unknown", why = "synthetic: no public price" }
"""


def _load(tmp_path, text):
    p = tmp_path / "c.toml"
    p.write_text(text)
    return mo.load_catalog(p)


def test_complete_catalogue_with_assumptions_loads(tmp_path):
    cat = _load(tmp_path, "complete = true\n" + _MOTOR + _ASSUMED)
    m = cat.motors[0]
    assert cat.complete and m.unpublished == ("nominal_torque_Nm", "peak_torque_Nm", "cost")
    # 0.04 sqrt(100 / (10 * 1.39)) = 0.1073 N m
    assert m.value_or_assumed("nominal_torque_Nm") == pytest.approx(0.04 * math.sqrt(100 / (10 * 1.39)), rel=1e-12)
    assert math.isnan(m.value_or_assumed("peak_torque_Nm")) and math.isnan(m.value_or_assumed("cost"))
    # without complete = true, a missing required key is allowed (the check is skipped instead)
    assert not _load(tmp_path, _MOTOR).complete


@pytest.mark.parametrize("text,match", [
    ("complete = true\n" + _MOTOR, r"motor\[0\]\.nominal_torque_Nm: required key is missing \(a complete catalogue row"),
    (_MOTOR + 'unpublished = ["mass_kg"]\nassumed.mass_kg = { rule = "unknown", why = "synthetic reason" }\n',
     r"motor\[0\]\.unpublished\[0\] = 'mass_kg': is given a value in the same row \(mass_kg = 0\.3\)"),
    (_MOTOR + 'unpublished = ["cost"]\n', r"motor\[0\]\.unpublished\[0\] = 'cost': needs an assumption: assumed\.cost"),
    (_MOTOR + 'unpublished = ["costs"]\n', r"unpublished\[0\] = 'costs': must name a numeric key of the row \(did you mean 'cost'\?\)"),
    (_MOTOR + 'unpublished = ["cost"]\nassumed.cost = { rule = "cheap", why = "synthetic reason" }\n',
     r"motor\[0\]\.assumed\.cost\.rule = 'cheap': must be one of 'unknown'"),
    (_MOTOR + 'unpublished = ["cost"]\nassumed.peak_torque_Nm = { rule = "stall_torque", why = "x" }\n',
     r"assumed\.peak_torque_Nm = .*: an assumption is only for a key listed in unpublished"),
    (_MOTOR + 'unpublished = ["cost"]\nassumed.cost = { value = 10.0, rule = "unknown", why = "x" }\n',
     r"assumed\.cost\.rule = 'unknown': give either value = <number> or rule = <name>, not both"),
    (_MOTOR + 'unpublished = ["cost"]\nassumed.cost = { why = "synthetic reason" }\n',
     r"assumed\.cost\.value: required key is missing \(give value = <number> or rule = <name>\)"),
    (_MOTOR + 'unpublished = ["cost"]\nassumed.cost = { value = 10.0 }\n', r"assumed\.cost\.why: required key is missing"),
    (_MOTOR + 'unpublished = ["cost"]\nassumed.cost = { value = 10.0, why = " " }\n', r"assumed\.cost\.why = ' ': must say why"),
    (_MOTOR.replace("max_winding_temperature_C = 125.0\n", "") + 'nominal_torque_Nm = 0.1\n'
     'unpublished = ["max_winding_temperature_C"]\n'
     'assumed.max_winding_temperature_C = { value = 500.0, why = "synthetic reason" }\n',
     r"assumed\.max_winding_temperature_C\.value = 500(\.0)?: must be <= 400"),
    (_MOTOR.replace("stall_torque_Nm = 1.0\n", "") + 'unpublished = ["peak_torque_Nm", "stall_torque_Nm"]\n'
     'assumed.peak_torque_Nm = { rule = "stall_torque", why = "synthetic reason" }\n'
     'assumed.stall_torque_Nm = { value = 1.0, why = "synthetic reason" }\n', None),
    (_MOTOR + 'unpublished = ["nominal_torque_Nm"]\nassumed.nominal_torque_Nm = { value = 0.1, why = "synthetic" }\n'
     'unpublished_extra = 1\n', r"unknown motor key"),
    (_MOTOR + 'unpublished = ["mass_kg", "cost"]\n', r"is given a value in the same row"),
])
def test_completeness_rule_errors_name_the_key_and_the_rule(tmp_path, text, match):
    if match is None:            # a rule may rest on another key's assumed value
        m = _load(tmp_path, text).motors[0]
        assert m.value_or_assumed("stall_torque_Nm") == 1.0
        return
    with pytest.raises(ProblemFileError, match=match):
        _load(tmp_path, text)


def test_rule_prerequisites_are_checked(tmp_path):
    text = (_MOTOR.replace("max_speed_rad_s = 1000.0\n", "") + 'unpublished = ["max_speed_rad_s"]\n'
            'assumed.max_speed_rad_s = { rule = "max_recommended_speed", why = "synthetic reason" }\n')
    with pytest.raises(ProblemFileError, match=r"assumed\.max_speed_rad_s\.rule = 'max_recommended_speed': needs "
                                               r"max_recommended_speed_rad_s in the row"):
        _load(tmp_path, text)
    ok = _load(tmp_path, text.replace("max_recommended_speed", "no_load_speed"))
    assert ok.motors[0].value_or_assumed("max_speed_rad_s") == 600.0
    cand = mo.candidates(ok)
    assert np.all(cand.params["omega_max"] == 600.0)

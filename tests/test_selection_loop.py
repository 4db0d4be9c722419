"""Selection closes the loop (issue 20 items 4 and 6): the top configurations re-planned, re-tuned and
re-simulated with their own drive; the pick by the objective among those that pass; one margin
(rating / need) everywhere."""

import dataclasses
import math

import numpy as np
import pytest

from shoulder_ctrl.criteria import Verdict
from shoulder_ctrl.drives import Drive, drive_from_catalog
from shoulder_ctrl.motors.catalog import load_catalog
from shoulder_ctrl.motors.decision import binding, rating_ratio
from shoulder_ctrl.selection_loop import (ClosedLoopCandidate, configurations, objective_scores, pick,
                                          problem_with_drives)

MOTOR = "maxon-EC45flat-50W-18V-651606"
GEAR = "maxon-GP32C-166936"
RNG = np.random.default_rng(20)


def _samples(n=20):
    psi = RNG.uniform(-0.4, 0.4, (n, 3))
    return psi, RNG.uniform(-2, 2, (n, 3)), RNG.uniform(-30, 30, (n, 3))


def test_direct_drive_is_the_problem_itself(paper_problem):
    """Today's direct drive through problem_with_drives: the same actuators, model and plan."""
    act = paper_problem.actuators
    q = problem_with_drives(paper_problem, [Drive.direct(act.max_torque[j], act.max_speed[j]) for j in range(3)])
    for name in ("max_torque", "max_speed", "rotor_inertia", "gear_ratio", "viscous_friction", "coulomb_friction"):
        assert np.array_equal(getattr(q.actuators, name), getattr(act, name)), name
    assert q.actuators.efficiency is None and q.actuators.backlash is None and q.drives_given
    psi, dpsi, ddpsi = _samples()
    assert np.array_equal(q.model.np.inverse_dynamics(psi, dpsi, ddpsi),
                          paper_problem.model.np.inverse_dynamics(psi, dpsi, ddpsi))
    from shoulder_ctrl.timing import plan
    a, b = plan(paper_problem, "topp"), plan(q, "topp")
    assert a.success and b.duration_s == a.duration_s


def test_joint_inertia_and_feedforward_carry_the_reflected_inertia(paper_problem):
    """With a geared drive: M_theta = link + diag(N^2 J) and tau_ff = link's + N^2 J ddtheta (the model is
    built from the drive, independently of the drive's own arithmetic)."""
    d = drive_from_catalog(load_catalog(), MOTOR, GEAR)
    q = problem_with_drives(paper_problem, (d,) * 3)
    J = d.ratio ** 2 * (d.rotor_inertia + d.gear_inertia)
    assert J == pytest.approx(d.reflected_inertia, rel=1e-15) and J > 1e-3
    psi, dpsi, ddpsi = _samples()
    M0, M1 = paper_problem.model.np.joint_inertia(psi), q.model.np.joint_inertia(psi)
    scale = np.abs(M1).max()
    assert np.abs(M1 - M0 - J * np.eye(3)).max() <= 1e-12 * scale
    ddtheta = paper_problem.model.np.joint_accelerations(psi, dpsi, ddpsi)
    tau0 = paper_problem.model.np.inverse_dynamics(psi, dpsi, ddpsi)
    tau1 = q.model.np.inverse_dynamics(psi, dpsi, ddpsi)
    assert np.abs(tau1 - tau0 - J * ddtheta).max() <= 1e-12 * np.abs(tau1).max()
    # the limits it is planned with are the drive's joint ratings
    assert np.allclose(q.actuators.max_torque, d.joint_peak_torque) and np.allclose(q.actuators.max_speed,
                                                                                     d.joint_max_speed)


def test_main_job_stages_describe_the_selected_drive(paper_problem):
    """The decision's cycle is evaluated with the selected drive's model: its feedforward includes N^2 J ddtheta."""
    from shoulder_ctrl.decision import decide
    from shoulder_ctrl.timing import plan
    d = drive_from_catalog(load_catalog(), MOTOR, GEAR)
    q = problem_with_drives(paper_problem, (d,) * 3)
    timing = plan(q, "topp")
    dec = decide(paper_problem, {"selected_problem": q, "timing": timing}, [])
    smp = timing.trajectory.evaluate(q.model, rate=1000.0)
    assert dec.cycle["peak_torque_Nm"] == pytest.approx(np.abs(smp.tau_ff).max(axis=0).tolist(), rel=1e-12)
    assert dec.cycle["max_torque_Nm"] == pytest.approx([d.joint_peak_torque] * 3, rel=1e-15)
    link = paper_problem.model.np.inverse_dynamics(smp.psi, smp.dpsi, smp.ddpsi)
    ddtheta = paper_problem.model.np.joint_accelerations(smp.psi, smp.dpsi, smp.ddpsi)
    assert np.abs(smp.tau_ff - link - d.reflected_inertia * ddtheta).max() <= 1e-10 * np.abs(smp.tau_ff).max()
    # the reflected term is a large part of it (the paper's links are light)
    assert np.abs(smp.tau_ff - link).max() > 0.5 * np.abs(link).max()


def _cand(rank, mass, cycle, status="pass", cost=math.nan, margin=2.0):
    return ClosedLoopCandidate(rank=rank, candidates=(rank,) * 3, labels=(f"drive{rank}",) * 3, drives=(),
                               mass_kg=mass, cost=cost, cycle_s=cycle, status=status,
                               reason="" if status != "fail" else "max_tracking_error_deg = 1.7 (<= 1 deg)",
                               margins=({"binding_check": "voltage", "binding_margin": margin},) * 3)


def test_pick_follows_the_objective_and_the_candidate_set():
    light_slow, heavy_fast, failing = _cand(0, 1.2, 1.3), _cand(1, 2.1, 0.7), _cand(2, 0.9, 0.5, "fail")
    cands = [light_slow, heavy_fast, failing]
    best, why = pick(cands, "mass")
    assert best == 0 and why.startswith("drive1") and "mass 2.1 kg against 1.2 kg" in why
    best, why = pick(cands, "cycle_time")
    assert best == 1 and "cycle_time 1.3 s against 0.7 s" in why
    # the failing configuration is lighter and faster than both, yet never picked
    assert pick([failing, light_slow], "mass") == (1, "drive2: fails in closed loop: max_tracking_error_deg = "
                                                       "1.7 (<= 1 deg)")
    # a changed candidate set: without the light one, the heavy one is the pick by mass
    assert pick([heavy_fast, failing], "mass")[0] == 0
    assert pick([failing], "mass") == (None, "")
    # weighted: mass alone, cycle time alone, equal weights (1.2/1.2 + 1.3/0.7 > 2.1/1.2 + 0.7/0.7)
    assert pick(cands, "weighted", {"mass": 1.0})[0] == 0
    assert pick(cands, "weighted", {"cycle_time": 1.0})[0] == 1
    scores = objective_scores(cands[:2], "weighted", {"mass": 1.0, "cycle_time": 1.0})
    assert scores == pytest.approx([1.0 + 1.3 / 0.7, 2.1 / 1.2 + 1.0], rel=1e-12)
    assert pick(cands, "weighted", {"mass": 1.0, "cycle_time": 1.0})[0] == 1
    # unknown values rank last, in the sizing's order
    assert pick([_cand(0, math.nan, 1.0), _cand(1, 3.0, 1.0)], "mass")[0] == 1
    assert pick([_cand(0, 1.0, 1.0, margin=1.5), _cand(1, 1.0, 1.0, margin=3.0)], "margin")[0] == 1


def test_configurations_take_one_gearhead_each(paper_problem):
    from shoulder_ctrl.motors import stage_study, study_settings
    res = stage_study(paper_problem, study_settings(paper_problem))
    confs = configurations(res, 4)
    cs = res.candidates
    assert len(confs) == 4
    for j in range(3):
        gears = [cs.gear_ids[c[j]] for c in confs]
        assert len(set(gears)) == 4                    # a different gearhead per configuration
        assert confs[0][j] == res.rankings[j].best     # the first is the sizing's pick
    # a smaller candidate set (the first pick's gearhead removed) moves every configuration up one
    keep = np.array([g != cs.gear_ids[confs[0][0]] for g in cs.gear_ids])
    from shoulder_ctrl.motors import select
    sub = select(paper_problem, res.catalog, [e.cycle for e in res.evaluations], res.options, cand=cs.take(keep))
    moved = configurations(sub, 3)
    assert [sub.candidates.label(c[0]) for c in moved] == [cs.label(c[0]) for c in confs[1:]]


def test_one_margin_rating_over_need(paper_problem):
    """The table, the CSV and the decision give rating / need (>= 1 passes) with the binding check."""
    from shoulder_ctrl.motors import stage_study, study_settings
    from shoulder_ctrl.report.motors import candidates_csv
    res = stage_study(paper_problem, study_settings(paper_problem))
    c = res.rankings[0].best
    header, rows = res.table(0, top=1, include_rejected=False)
    col = header.index("min rating/need")
    frac = float(res.rankings[0].min_margin[c])
    assert rows[0][col] == pytest.approx(1.0 / (1.0 - frac), rel=1e-12) and rows[0][col] >= 1.0
    assert rows[0][header.index("binding")] == res.binding_check(c, 0)
    name, ratio = binding(res.checks, c, 0)
    assert name == res.binding_check(c, 0) and ratio == pytest.approx(rows[0][col], rel=1e-12)
    entry = res.decision()[0]
    assert entry["binding_check"] == name and entry["binding_margin"] == pytest.approx(ratio, rel=1e-12)
    assert min(v for v in entry["margins"].values() if v is not None) >= ratio
    text = candidates_csv(res).splitlines()
    assert "min_rating_need" in text[0] and "peak_torque_rating_need" in text[0]
    assert rating_ratio(0.5) == 2.0 and rating_ratio(1.0) == math.inf


def _motion_only(problem):
    """The paper's problem without [path]: the closed loop tunes and simulates the motion (no plan)."""
    return dataclasses.replace(problem, raw={k: v for k, v in problem.raw.items() if k != "path"})


@pytest.fixture(scope="module")
def small_study(paper_problem):
    from shoulder_ctrl.motors import stage_study, study_settings
    p = _motion_only(paper_problem)
    return p, stage_study(p, study_settings(p, cycles=["motion"], dt=5e-3))


def test_local_cluster_gives_the_local_numbers(small_study):
    distributed = pytest.importorskip("distributed")
    from shoulder_ctrl.selection_loop import LoopSettings, closed_loop_selection
    p, res = small_study
    settings = LoopSettings(candidates=1)
    local = closed_loop_selection(p, res, settings, workers=1, dt=5e-3)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        remote = closed_loop_selection(p, res, settings, scheduler=client, dt=5e-3)
    assert remote.backend.startswith("dask") and local.backend.startswith("local")
    a, b = local.candidates[0], remote.candidates[0]
    assert b.artifacts is None and a.artifacts is not None
    sa, sb = a.summary(), b.summary()          # every number and verdict (NaN as None), but the time taken
    sa.pop("elapsed_s"), sb.pop("elapsed_s")
    assert sa == sb and a.verdicts == b.verdicts and a.drives == b.drives
    assert math.isfinite(a.max_error_deg) and a.margins and a.gains
    assert (local.selected, local.message) == (remote.selected, remote.message)
    # what the closed loop judged is what the pick's problem is: its drive at every joint
    if local.pick is not None:
        q = a.artifacts["problem"]
        assert [d.label for d in q.drives] == [d.label for d in a.drives]


def test_no_passing_configuration_fails_naming_why(small_study):
    from shoulder_ctrl.selection_loop import ClosedLoopSelection, with_closed_loop
    p, res = small_study
    bad = dataclasses.replace(_cand(0, 1.0, 1.0, "fail"), candidates=tuple(r.best for r in res.rankings))
    loop = ClosedLoopSelection(False, "no configuration of the top 1 passes in closed loop: drive0: "
                               + bad.reason, (bad,), None, "mass")
    out = with_closed_loop(res, loop)
    v = loop.verdict()
    assert not out.success and v.status == "fail" and "drive0" in v.detail
    assert (v.value, v.threshold) == (0.0, 1.0) and v.rule.startswith(">= 1 of the top 1")   # value, rule agree
    for entry in out.decision():
        assert entry["motor_id"] is None and entry["status"] == "fail"
    assert all(v.status == "fail" and "closed loop" in v.detail for vs in out.verdicts for v in vs)
    assert isinstance(loop.verdict(), Verdict)


def test_plan_stage_plans_the_selected_drive(paper_problem, tmp_path):
    """The main job's plan stage times the path with context["selected_problem"]: its joint limit and inertia."""
    from shoulder_ctrl.pipeline import STAGES
    from shoulder_ctrl.report.figures import figures_enabled
    d = drive_from_catalog(load_catalog(), MOTOR, GEAR)
    q = problem_with_drives(paper_problem, (d,) * 3)
    context = {"selected_problem": q}
    with figures_enabled(False):
        rep = dict(STAGES)["plan"](paper_problem, tmp_path, context)
    timing = context["timing"]
    assert rep.status != "fail" and timing.success
    headroom = paper_problem.raw["timing"]["torque_headroom"]
    assert np.allclose(timing.limits.max_torque, headroom * d.joint_peak_torque, rtol=1e-12)
    smp = timing.trajectory.evaluate(q.model, rate=1000.0)
    link = paper_problem.model.np.inverse_dynamics(smp.psi, smp.dpsi, smp.ddpsi)
    assert np.abs(smp.tau_ff).max() <= headroom * d.joint_peak_torque * (1 + 1e-3)
    assert np.abs(smp.tau_ff - link).max() > 0.5 * np.abs(link).max()    # the reflected inertia is in it


def test_a_candidate_drive_is_planned_from_the_previous_drives_plan(paper_problem, monkeypatch):
    """The smooth plan of a second drive on the same path starts from the first drive's solution
    (stretched in time, no multipliers) and reaches the optimum a cold start (the TOPP start) reaches:
    the same duration to IPOPT's tolerance (tol 1e-7 on the scaled problem, re-expanded until the nodes
    move by < 1e-3 in s: 1e-6 of the duration is well above both)."""
    from shoulder_ctrl.timing import plan, smooth
    d = drive_from_catalog(load_catalog(), MOTOR, GEAR)
    q = problem_with_drives(paper_problem, (d,) * 3)
    used = []
    real = smooth._remembered

    def spy(memory, model, ref_s, n):
        used.append(memory.model is not model)
        return real(memory, model, ref_s, n)

    monkeypatch.setattr(smooth, "_remembered", spy)
    first = plan(paper_problem, "smooth")
    cont = plan(q, "smooth")
    assert first.success and cont.success and cont.details["restarts"] == 0
    assert used and used[-1] is True                   # the last plan began from another model's solution
    smooth._MEMORY.clear()                             # forget every solution: the cold start
    used.clear()
    cold = plan(q, "smooth")
    assert cold.success and not used
    assert cont.duration_s == pytest.approx(cold.duration_s, rel=1e-6)
    assert cont.duration_s > 1.05 * first.duration_s    # a different plan indeed (the rotor's inertia)


def test_motor_figures_show_the_pick_else_the_sizings_best(small_study):
    """The operating-point and thermal figures' drive (report.motors.shown_drive): the pick on its own cycle
    when its evaluation kept it; the pick's candidates on the sizing's cycles when it came back as numbers
    only (Dask); the sizing's best per joint when nothing passes or no loop ran."""
    from shoulder_ctrl.report.motors import operating_points_data, shown_drive, thermal_data
    from shoulder_ctrl.motors.own_cycle import OwnCycleSizing
    from shoulder_ctrl.selection_loop import ClosedLoopSelection, with_closed_loop
    p, res = small_study
    best = tuple(int(r.order[0]) for r in res.rankings)
    other = tuple(int(r.order[1]) for r in res.rankings)       # not the sizing's best at any joint
    assert all(a != b for a, b in zip(best, other))
    ids = lambda result, cols: [(result.candidates.motor_ids[c], result.candidates.gear_ids[c])  # noqa: E731
                                for c in cols]
    plain = shown_drive(res)
    assert plain.columns == best and plain.whose == "The sizing's best motors by mass"
    none = with_closed_loop(res, ClosedLoopSelection(False, "none", (_cand(0, 1.0, 1.0, "fail"),), None, "mass"))
    assert shown_drive(none).columns == best and "no configuration passes" in shown_drive(none).whose
    remote = dataclasses.replace(_cand(1, 1.0, 1.0), candidates=other)
    out = with_closed_loop(res, ClosedLoopSelection(True, "ok", (remote,), 0, "mass"))
    shown = shown_drive(out)
    assert shown.result is out and shown.columns == other and "on the sizing's cycles" in shown.whose
    panels = operating_points_data(out)["panels"]
    assert [(q["motor"], q["gear"]) for q in panels] == ids(res, other)
    # kept artifacts: the own-cycle sizing of the pick's distinct candidates, mapped per joint
    own_res = res.for_cycle(0)
    own = OwnCycleSizing(own_res, other)
    local = dataclasses.replace(remote, artifacts={"own_cycle": own})
    out = with_closed_loop(res, ClosedLoopSelection(True, "ok", (local,), 0, "mass"))
    shown = shown_drive(out)
    assert shown.result is own_res and shown.whose.endswith("on its own cycle")
    th = thermal_data(out)
    assert th["whose"] == shown.whose
    assert [q["title"].split(": ", 1)[1] for q in th["panels"]] == [f"{m} + {g}" for m, g in ids(res, other)]


def test_assumption_notes_name_the_closed_loop_pick(small_study):
    """The sizing's "the pick of joints ... rests on stated assumptions" notes are about the drive the page
    recommends: the closed-loop pick's candidates replace the sizing's best; no pick, no such note."""
    from shoulder_ctrl.motors.checks import pick_assumptions
    from shoulder_ctrl.selection_loop import ClosedLoopSelection, with_closed_loop
    p, res = small_study
    best = [int(r.order[0]) for r in res.rankings]
    other = [int(r.order[1]) for r in res.rankings]
    by_best = pick_assumptions(res.catalog, res.candidates, {c: [j + 1] for j, c in enumerate(best)})
    by_other = pick_assumptions(res.catalog, res.candidates, {c: [j + 1] for j, c in enumerate(other)})
    assert by_best and by_other and set(by_best).isdisjoint(by_other)     # the shipped catalogue states some
    sizing_notes = set(pick_assumptions(res.catalog, res.candidates, {}))  # (none without picks)
    assert not sizing_notes and all(n in res.notes for n in pick_assumptions(
        res.catalog, res.candidates, _joints_of([r.best for r in res.rankings])))
    picked = dataclasses.replace(_cand(1, 1.0, 1.0), candidates=tuple(other))
    out = with_closed_loop(res, ClosedLoopSelection(True, "ok", (picked,), 0, "mass"))
    rest = [n for n in res.notes if not n.startswith("the pick of")]
    assert [n for n in out.notes if not n.startswith("the pick of")] == rest          # the other notes kept
    assert [n for n in out.notes if n.startswith("the pick of")] == pick_assumptions(
        res.catalog, res.candidates, _joints_of(other))
    none = with_closed_loop(res, ClosedLoopSelection(False, "none", (_cand(0, 1.0, 1.0, "fail"),), None, "mass"))
    assert [n for n in none.notes if n.startswith("the pick of")] == [] and list(none.notes) == rest


def _joints_of(columns) -> dict:
    out: dict = {}
    for j, c in enumerate(columns):
        out.setdefault(int(c), []).append(j + 1)
    return out

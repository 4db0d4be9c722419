"""Honest motor ranking, verdicts, the decision block and a safe --scheduler (issues 9 and 11)."""

import dataclasses
import math
import socket
import threading

import numpy as np
import pytest

from shoulder_ctrl import motors as mo
from shoulder_ctrl.errors import InputError
from shoulder_ctrl.motors.decision import rating_ratio, variant_groups

from conftest import HANG_S

MARGIN_NAMES = ["peak_margin", "rms_margin", "thermal_margin", "speed_margin"]


@pytest.fixture(scope="module")
def paper_selection(paper_problem):
    return mo.select(paper_problem, mo.load_catalog(), ["motion"], dt=5e-3)


# ============================================================================ ranking
def test_missing_mass_is_said_once_and_known_masses_rank_first(paper_selection):
    r = paper_selection
    n_unknown = int((~np.isfinite(r.candidates.mass)).sum())
    assert 0 < n_unknown < len(r.candidates)
    line = (f"objective mass: mass unknown for {n_unknown} of {len(r.candidates)} candidates; "
            "ranked by mass where known, then by margin")
    assert r.notes[0] == line and sum("mass unknown" in n for n in r.notes) == 1
    assert r.summary()["objective_note"] == line
    # every winner's mass is known (the shipped catalogue's lightest feasible drives publish it): "best by
    # mass"; the other wording is tested in test_motors.py on maxon rows, whose mass is unpublished
    assert all(np.isfinite(r.candidates.mass[rk.best]) for rk in r.rankings)
    assert "best by mass" in r.message and "mass unknown" not in r.message
    for rk in r.rankings:
        for verdict in (mo.FEASIBLE, mo.UNVERIFIED):
            cs = [int(c) for c in rk.order if rk.verdict[c] == verdict]
            known = np.isfinite(r.candidates.mass[cs])
            assert not np.any(np.diff(known.astype(int)) > 0)            # known first, then unknown
            m = r.candidates.mass[cs][known]
            assert np.all(np.diff(m) >= 0)                               # by mass
            mm = np.nan_to_num(rk.min_margin[cs][~known], nan=-np.inf)   # no margin at all: last
            assert np.all(mm[:-1] >= mm[1:])                             # then by margin


def test_unknown_cost_ranks_after_known_cost_by_margin():
    C = 4
    checks = {}
    for k in mo.CHECKS:
        checks[f"{k}.status"] = np.zeros((C, 3), np.int8)
        checks[f"{k}.margin"] = np.full((C, 3), 0.95)
    checks["voltage.margin"][:, 0] = [0.2, 0.5, 0.9, 0.3]
    params = {k: np.full(C, np.nan) for k in mo._PARAMS}
    params.update(cost_m=np.array([np.nan, 30.0, np.nan, 10.0]), cost_g=np.zeros(C), N=np.ones(C),
                  mass_m=np.ones(C), mass_g=np.zeros(C))
    cand = mo.CandidateSet(np.arange(C), np.full(C, -1), params, ("a", "b", "c", "d"), ("direct",) * 4)
    assert list(mo.rank(checks, cand, "cost")[0].order) == [3, 1, 2, 0]


def test_voltage_variants_are_grouped_with_the_others_listed(paper_selection):
    r = paper_selection
    g = variant_groups(r.catalog, r.candidates)
    ids = r.candidates.motor_ids
    ec45 = [c for c, m in enumerate(ids) if m.startswith("maxon-EC45flat-50W-") and r.candidates.gear_ids[c] == "direct"]
    assert len(ec45) == 4 and len({int(g.group[c]) for c in ec45}) == 1
    assert g.group[ids.index("maxon-EC45flat-50W-24V-651607")] != g.group[ids.index("maxon-EC45flat-70W-24V-651614")]
    assert g.label[ids.index("maxon-EC45flat-50W-24V-651607")] == "24 V (651607)"
    header, rows = r.table(0, top=5, include_rejected=False, compact=True)
    feasible = [row for row in rows if row[5] == "feasible"]
    assert len(feasible) == 5
    pairs = [(row[1].split("-")[:3], row[2]) for row in feasible]
    assert len(set(map(str, pairs))) == len(pairs)                       # no two rows of one group
    top = feasible[0]
    assert top[1] == r.candidates.motor_ids[r.rankings[0].best]
    best = r.rankings[0].best
    others = [g.label[c] for c in range(len(ids)) if g.group[c] == g.group[best] and c != best]
    assert others and top[-1].startswith("also: ") and g.label[best] not in top[-1]
    assert all(label in top[-1] for label in others)
    assert [row[0] for row in feasible] == [1, 2, 3, 4, 5]
    full_header, full_rows = r.table(0, top=5, include_rejected=False)
    assert full_header[-1] == "variants" and full_rows[0][-1] == top[-1]


# ============================================================================ verdicts and decision
def test_verdicts_pass_on_the_paper_problem_and_decision_keys(paper_selection):
    r = paper_selection
    assert len(r.verdicts) == 3
    for j, vs in enumerate(r.verdicts):
        assert [v.name for v in vs] == MARGIN_NAMES
        assert all(v.status == "pass" and v.value >= 1 and v.threshold == 1.0 for v in vs), [v.line() for v in vs]
        c = r.rankings[j].best
        assert vs[0].value == pytest.approx(r.checks["peak_torque.limit"][c, j] / r.checks["peak_torque.value"][c, j])
    d = r.decision()
    assert [e["joint"] for e in d] == [1, 2, 3]
    for j, e in enumerate(d):
        assert set(e) == {"joint", "motor_id", "motor_name", "gearhead_id", "gearhead_name", "ratio", "mass_kg",
                          "cost", "cost_currency", "margins", "status", "binding_check", "binding_margin"}
        assert e["status"] == "pass" and e["motor_id"] == r.best(j)["motor"] and e["ratio"] == r.best(j)["ratio"]
        assert e["mass_kg"] == pytest.approx(r.best(j)["mass_kg"]) and e["mass_kg"] > 0
        assert e["cost"] is None                                          # unpublished: None, not NaN, not 0
        assert list(e["margins"]) == MARGIN_NAMES
        assert e["margins"]["rms_margin"] == pytest.approx(r.verdicts[j][1].value)
        row = r.catalog.motor(e["motor_id"])
        assert e["motor_name"] == f"{row.manufacturer} {row.series}"
    s = r.summary()
    assert s["decision"] == d
    assert [v["name"] for v in s["joints"][0]["verdicts"]] == MARGIN_NAMES


def test_verdicts_fail_when_the_torque_demand_is_beyond_every_candidate(paper_problem):
    cyc = mo.duty_cycle(paper_problem, "motion", dt=5e-3)
    # the same path replayed 20x faster: 20x the speeds, 400x the accelerations (a scaled load)
    k = 20.0
    fast = dataclasses.replace(cyc, name="scaled", t=cyc.t / k, weight=cyc.weight / k, dpsi=cyc.dpsi * k,
                               ddpsi=cyc.ddpsi * k * k, duration=cyc.duration / k)
    r = mo.select(paper_problem, mo.load_catalog(), [fast])
    assert not r.success and all(rk.best is None for rk in r.rankings)
    for j, vs in enumerate(r.verdicts):
        assert [v.status for v in vs] == ["fail"] * 4
        assert all(math.isnan(v.value) and f"no feasible candidate at joint {j + 1}" in v.detail for v in vs)
    d = r.decision()
    assert all(e["status"] == "fail" and e["motor_id"] is None for e in d)


def test_rating_ratio():
    assert rating_ratio(0.0) == 1.0 and rating_ratio(0.5) == 2.0 and rating_ratio(1.0) == math.inf
    assert rating_ratio(-math.inf) == 0.0 and math.isnan(rating_ratio(math.nan))


# ============================================================================ --scheduler (issue 9)
class _FakePeer:
    """A TCP server on 127.0.0.1 that answers every connection with ``reply`` (or stays silent).

    It keeps every connection open until the test leaves the ``with`` block, so a call that returns
    while inside it returned on its own bound, not because the peer went away.
    """

    def __init__(self, reply: bytes | None):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(8)
        self.sock.settimeout(0.2)
        self.address = "tcp://127.0.0.1:%d" % self.sock.getsockname()[1]
        self.reply, self.stop = reply, threading.Event()
        self.conns = []
        self.thread = threading.Thread(target=self._serve, daemon=True)

    def _serve(self):
        while not self.stop.is_set():
            try:
                conn, _ = self.sock.accept()
            except (socket.timeout, OSError):
                continue
            self.conns.append(conn)
            if self.reply is not None:
                try:
                    conn.sendall(self.reply)
                except OSError:
                    pass
        for c in self.conns:
            c.close()
        self.sock.close()

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join(HANG_S)


@pytest.mark.parametrize("reply", [b"HTTP/1.1 200 OK\r\nContent-Length: 2\r\n\r\nok" * 4, None],
                         ids=["http-reply", "silent"])
def test_scheduler_that_is_not_dask_is_a_bounded_input_error(paper_problem, reply, monkeypatch):
    monkeypatch.setattr("shoulder_ctrl.motors.runner.SCHEDULER_TIMEOUT_S", 1)
    cat = mo.load_catalog()
    raised = []

    def call():
        try:
            mo.select(paper_problem, cat, ["motion"], dt=2e-2, scheduler=peer.address)
        except InputError as exc:
            raised.append(exc)
    with _FakePeer(reply) as peer:              # the peer stays connected: the call ends on its own bound
        caller = threading.Thread(target=call, daemon=True)
        caller.start()
        caller.join(HANG_S)
        assert not caller.is_alive(), "select() still waiting on a peer that never answers as Dask"
    (exc,) = raised
    message = str(exc)
    assert message.startswith(f"--scheduler {peer.address}: cannot connect to a Dask scheduler")
    assert "\n" not in message and len(message) < 300
    if reply is None:                           # the patched bound, not some other timeout, ended it
        assert message.endswith("(no Dask handshake within 1 s)"), message


# ============================================================================ sizes and progress
def _no_study(*args, **kwargs):
    raise AssertionError("the study started: the input was not refused up front")


@pytest.mark.parametrize("dt", ["inf", "1e-300", "nan"])
def test_select_motors_refuses_a_bad_dt_in_one_line(tmp_path, dt, monkeypatch):
    from typer.testing import CliRunner

    from conftest import PAPER_PROBLEM
    from shoulder_ctrl.cli import app
    monkeypatch.setattr(mo, "run_study", _no_study)     # refused before any sizing work
    res = CliRunner().invoke(app, ["select-motors", str(PAPER_PROBLEM), "--dt", dt, "--out", str(tmp_path / "o")])
    assert res.exit_code == 2, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: --dt = {dt} s: must be") and "Traceback" not in res.output


def test_a_cycle_csv_spanning_3e6_s_is_refused_naming_the_file(tmp_path):
    from typer.testing import CliRunner

    from conftest import PAPER_PROBLEM
    from shoulder_ctrl.cli import app
    csv = tmp_path / "long.csv"
    t = np.linspace(0.0, 3e6, 40)
    csv.write_text("t,alpha,beta,gamma\n" + "\n".join(f"{x},{0.1 * math.sin(x / 1e5)},0,0" for x in t))
    res = CliRunner().invoke(app, ["select-motors", str(PAPER_PROBLEM), "--cycle", str(csv), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2, res.output          # by check_cycle_size's message below: before any grid is built
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: --cycle {csv}: 3e+06 s at --dt = 0.001 s is 3e+09 samples")
    assert f"over the limit of {mo.loads.MAX_CYCLE_SAMPLES:,}" in lines[0]
    with pytest.raises(InputError, match=r"--dt = inf s: must be a finite number > 0"):
        mo.read_cycle_csv(csv, dt=math.inf)


def test_progress_reports_counts_and_elapsed_time_per_step(paper_problem, capsys, monkeypatch):
    calls = []
    mo.select(paper_problem, mo.load_catalog(), ["motion"], mo.SizingOptions(chunk_size=100), dt=2e-2,
              progress=lambda *a: calls.append(a))
    steps = {}
    for description, done, total, elapsed in calls:
        steps.setdefault(description, []).append((done, total, elapsed))
    assert list(steps) == ["duty cycles and joint loads (motion)", "sizing 204 candidates x 1 cycle(s)"]
    sizing = steps["sizing 204 candidates x 1 cycle(s)"]
    assert [d for d, _, _ in sizing] == [1, 2, 3] and all(t == 3 for _, t, _ in sizing)
    assert all(e >= 0 for _, _, e in sizing) and sizing == sorted(sizing, key=lambda x: x[2])
    # progress=True with stderr not a terminal (pytest captures it): one line per step (and one per
    # PROGRESS_LINE_S of a long step, which a loaded machine could reach: not counted here)
    monkeypatch.setattr("shoulder_ctrl.motors.runner.PROGRESS_LINE_S", math.inf)
    mo.select(paper_problem, mo.load_catalog(), ["motion"], mo.SizingOptions(chunk_size=128), dt=2e-2, progress=True)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and err[0].startswith("duty cycles and joint loads (motion): 1/1 in ")
    assert err[1].startswith("sizing 204 candidates x 1 cycle(s): 2/2 in ") and err[1].endswith(" s")

"""The main job (issue 11): verdicts that follow from their numbers, a decision block that validates
against the documented schema, every shipped problem runs, the report folder is replaced whole."""

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from shoulder_ctrl.problem import load_problem

from conftest import HANG_S, PAPER_PROBLEM, PROBLEMS, ROOT

from shoulder_ctrl.criteria import DEFAULT_CRITERIA, judge, worst

SCHEMA = ROOT / "docs" / "summary.schema.json"


# ----------------------------------------------------------------------------- verdicts
def test_verdict_pass_warn_fail_follow_from_the_number():
    assert judge("phase_margin_deg", 48.5, 30.0).status == "pass"
    assert judge("phase_margin_deg", 31.0, 30.0).status == "warn"        # within 10 % of the threshold
    assert judge("phase_margin_deg", 23.0, 30.0).status == "fail"
    assert judge("max_pole_modulus", 0.85, 0.995).status == "pass"       # lower is better
    assert judge("max_pole_modulus", 1.0168, 0.995).status == "fail"
    nan = judge("gain_margin_db", float("nan"), 6.0)
    assert nan.status == "fail" and "could not be computed" in nan.detail and "nan" not in nan.line().lower()
    assert worst([judge("a", 1, 0), judge("b", -1, 0)]) == "fail"


def test_criteria_table_overrides_and_mistypes(tmp_path):
    import shoulder_ctrl
    from shoulder_ctrl.criteria import criteria_for
    from shoulder_ctrl.errors import ProblemFileError
    f = tmp_path / "p.toml"
    f.write_text(PAPER_PROBLEM.read_text() + "\n[criteria]\nphase_margin_deg = 40.0\n")
    p = shoulder_ctrl.load_problem(f)
    assert criteria_for(p)["phase_margin_deg"] == 40.0
    assert criteria_for(p)["gain_margin_db"] == DEFAULT_CRITERIA["gain_margin_db"]
    f.write_text(PAPER_PROBLEM.read_text() + "\n[criteria]\nphase_margn_deg = 40.0\n")
    with pytest.raises(ProblemFileError, match=r"criteria\.phase_margn_deg: unknown key \(did you mean "
                                               r"'phase_margin_deg'\? known here: .*\bphase_margin_deg\b"):
        shoulder_ctrl.load_problem(f)


# ----------------------------------------------------------------------------- the report folder
def test_out_naming_a_file_is_refused_before_any_work(tmp_path):
    target = tmp_path / "afile"
    target.write_text("keep me")
    cache = tmp_path / "cache"                 # a fresh cache: before any work, nothing is compiled into it
    res = subprocess.run([sys.executable, "-m", "shoulder_ctrl.cli", "run", str(PAPER_PROBLEM), "--out", str(target)],
                         capture_output=True, text=True, timeout=HANG_S,
                         env={**os.environ, "SHOULDER_CTRL_CACHE": str(cache)})
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()           # one line: no stage ("[1/5] ...") started
    assert len(lines) == 1 and "--out" in lines[0] and "not a folder" in lines[0]
    assert not cache.exists() and target.read_text() == "keep me"


def test_out_holding_other_files_is_not_replaced(tmp_path):
    from shoulder_ctrl.errors import InputError
    from shoulder_ctrl.report.writers import check_output_folder
    (tmp_path / "mine.txt").write_text("x")
    with pytest.raises(InputError, match="no earlier report"):
        check_output_folder(tmp_path, "--out", must_be_report=True)


def test_staged_folder_replaces_whole_or_leaves_the_old_one(tmp_path):
    from shoulder_ctrl.report.writers import StagedFolder
    out = tmp_path / "report"
    out.mkdir()
    (out / "index.md").write_text("old")
    (out / "plan.csv").write_text("stale")
    with pytest.raises(RuntimeError):
        with StagedFolder(out) as tmp:
            (tmp / "index.md").write_text("half")
            raise RuntimeError("stage crashed")
    assert (out / "index.md").read_text() == "old" and (out / "plan.csv").exists()
    with StagedFolder(out) as tmp:
        (tmp / "index.md").write_text("new")
    assert (out / "index.md").read_text() == "new" and not (out / "plan.csv").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["report"]          # no hidden leftovers
    assert oct(os.stat(out).st_mode & 0o777) == "0o755"


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)], ids=["SIGTERM", "SIGINT"])
def test_interrupted_run_leaves_no_partial_files(tmp_path, sig, code, fast_run_problem):
    """The signal reaches the job's whole process group (a terminal's Ctrl-C) while the plan's figures
    are with the worker: exit 128 + signal, one line, the worker stopped and reaped, the earlier report
    kept (tests/test_interrupts.py: every stage, command and solver)."""
    out = tmp_path / "report"
    out.mkdir()
    (out / "index.md").write_text("earlier report")
    proc = subprocess.Popen([sys.executable, "-m", "shoulder_ctrl.cli", "run", str(fast_run_problem), "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    from shoulder_ctrl.pipeline import STAGES
    names = [name for name, _ in STAGES]
    after_plan = f"[{names.index('plan') + 1}/{len(names)}] plan:"     # printed when the plan stage ends
    seen = []
    for line in proc.stderr:               # inside the stages: the plan's figures are with the worker
        seen.append(line)
        if line.startswith(after_plan):
            break
    assert seen and seen[-1].startswith(after_plan), seen
    children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children")       # Linux (CONFIG_PROC_CHILDREN)
    workers = [int(p) for p in children.read_text().split()] if children.exists() else []
    assert workers or not children.exists()             # the figure worker runs beside the stages
    os.killpg(proc.pid, sig)
    _, err = proc.communicate(timeout=HANG_S)
    assert proc.returncode == code, err[-2000:]
    assert [s for s in err.splitlines() if not s.startswith("[")] == [f"error: interrupted by {sig.name}"], err
    for pid in workers:                                  # stopped with the run, not orphaned
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report"], list(tmp_path.iterdir())
    assert (out / "index.md").read_text() == "earlier report"
    assert not list(out.rglob("*.part"))


# ----------------------------------------------------------------------------- every shipped problem
@pytest.fixture(scope="module")
def schema():
    jsonschema = pytest.importorskip("jsonschema")
    s = json.loads(SCHEMA.read_text())
    jsonschema.Draft202012Validator.check_schema(s)
    return jsonschema.Draft202012Validator(s)


#: the shipped problems meant to fail, with the criteria they fail on purpose (by stage); each says why in a
#: comment at the top of its file and in its description (the report's first line)
#: shipped problems declared to fail and the (stage, criterion) pairs they fail on; none since the selection
#: closed the loop (zhang2015_with_arm, which failed the tune criteria with its own drives, passes with the
#: drives the main job picks; its file says so)
MEANT_TO_FAIL: dict = {}


def _check_opening(page: str, verdicts: list) -> None:
    """The decision opens with the verdict, then every failing, then every warning criterion, each with
    its stage, number and threshold."""
    block = page[page.index("## Decision"):page.index("## Stages")]
    lines = [ln for ln in block.splitlines()[1:] if ln.strip()]
    status = "fail" if any(v["status"] == "fail" for v in verdicts) else (
        "warn" if any(v["status"] == "warn" for v in verdicts) else "pass")
    assert lines[0].startswith("**Verdict: "), lines[:3]
    bullets = []
    for ln in lines[1:]:
        if ln.startswith("- **fail**") or ln.startswith("- **warn**") or ln.endswith("criteria:") or ln.startswith(
                "Warnings"):
            bullets.append(ln)
            continue
        break
    expected = [v for v in verdicts if v["status"] in ("fail", "warn")]
    got = [ln for ln in bullets if ln.startswith("- **")]
    assert len(got) == len(expected), (bullets, expected)
    for ln, v in zip(got, expected):          # fails first, then warnings, each with number and threshold
        thr = "" if v["threshold"] is None else f", threshold {v['threshold']:.4g}"
        val = "n/a" if v["value"] is None else f"{v['value']:.4g}"
        assert ln.startswith(f"- **{v['status']}** {v['stage']}: `{v['name']}` = {val}{thr} ("), (ln, v)
    if status == "pass":
        assert lines[1].startswith("Every criterion passes"), lines[:3]


@pytest.mark.slow
@pytest.mark.parametrize("problem", sorted(PROBLEMS.glob("*.toml")), ids=lambda p: p.stem)
def test_run_on_every_shipped_problem(problem, tmp_path, schema):
    out = tmp_path / "report"
    env = dict(os.environ, PYTHONWARNINGS="always")          # every Python warning shown, in children too
    res = subprocess.run([sys.executable, "-m", "shoulder_ctrl.cli", "run", str(problem), "--out", str(out),
                          "--no-figures"], capture_output=True, text=True, timeout=HANG_S, cwd=ROOT, env=env)
    assert "Traceback" not in res.stderr, res.stderr[-2000:]
    assert res.returncode in (0, 1), res.stderr
    warned = [ln for ln in res.stderr.splitlines() if "Warning:" in ln or "warnings.warn" in ln]
    assert not warned, warned[:5]
    summary = json.loads((out / "summary.json").read_text())
    errors = [f"{e.json_path}: {e.message[:200]}" for e in schema.iter_errors(summary)]
    assert not errors, errors[:5]
    # the exit code follows from the verdicts it printed
    assert (res.returncode == 0) == (summary["status"] != "fail" and summary["success"])
    assert f"verdict: {summary['decision']['status']}" in res.stdout
    for v in summary["decision"]["verdicts"]:
        if v["value"] is not None and v["status"] in ("pass", "fail"):
            better = v["value"] >= v["threshold"] if ">=" in v["rule"] else v["value"] <= v["threshold"]
            assert better == (v["status"] == "pass"), v
    stages = {k: summary[k]["status"] for k in ("analysis", "plan", "tune", "simulate", "select-motors")}
    # the gains are designed for, verified with and simulated with the problem's own [sensors]
    sensing = load_problem(problem).sensing
    if stages["tune"] != "skipped":
        assert summary["tune"]["target"]["delay_ticks"] == sensing.delay_ticks
        assert summary["tune"]["target"]["velocity_filter_hz"] == sensing.velocity_cutoff
        assert summary["tune"]["verification"]["counts_per_rev"] == list(sensing.counts_per_rev)
    if stages["simulate"] != "skipped":
        assert summary["simulate"]["sensing"].startswith(f"encoders {sensing.counts_per_rev[0]:g} counts/rev, "
                                                         f"{sensing.delay_ticks} tick")
    page = (out / "index.md").read_text()
    assert page.index("## Decision") < page.index("## Stages")
    if stages["simulate"] != "skipped":   # the table's last column is whether the run completed; the page says
        sim = page[page.index("Closed-loop simulation"):]             # which run the tracking criterion judges
        assert "| saturated fraction | run |" in sim and "| ok |" not in sim
        v = next(v for v in summary["simulate"]["verdicts"] if v["name"] == "max_tracking_error_deg")
        assert f"judges the pd_feedforward run (the controller the deploy bundle exports): **{v['status']}**" in sim
    for name, status in stages.items():
        if status == "skipped":
            assert summary[name]["skipped"]
    # each stage's status follows from its verdicts, and the decision lists them all, worst first
    from shoulder_ctrl.criteria import worst
    from types import SimpleNamespace
    every = []
    for name, status in stages.items():
        vs = summary[name]["verdicts"]
        assert all(v["stage"] == name for v in vs), vs
        if status in ("fail", "warn"):
            assert vs and worst(SimpleNamespace(status=v["status"]) for v in vs) == status, (name, status, vs)
        elif status == "pass":
            assert not [v for v in vs if v["status"] in ("fail", "warn")], (name, vs)
        every += vs
    order = {"fail": 0, "warn": 1, "pass": 2, "skipped": 3}
    listed = summary["decision"]["verdicts"]
    assert sorted(map(json.dumps, listed)) == sorted(map(json.dumps, every))
    assert [order[v["status"]] for v in listed] == sorted(order[v["status"]] for v in listed)
    _check_opening(page, listed)
    # shipped problems pass their own criteria, or are declared meant to fail and fail on exactly those
    failing = {(v["stage"], v["name"]) for v in listed if v["status"] == "fail"}
    prob = load_problem(problem)
    if problem.stem in MEANT_TO_FAIL:
        assert res.returncode == 1 and failing == MEANT_TO_FAIL[problem.stem], failing
        assert problem.read_text().startswith("# MEANT TO FAIL"), "say why at the top of the file"
        assert "MEANT TO FAIL" in prob.description
        first = page.split("\n## ")[0]                  # the report's opening line names it
        assert "MEANT TO FAIL" in first
    else:
        assert res.returncode == 0 and summary["status"] in ("pass", "warn"), (failing, res.stdout[-1500:])
    # the deploy bundle: the closed loop in C gives the report's figures to 1e-6 deg (or says why it was not built)
    deploy = summary.get("deploy", {})
    if deploy.get("status") not in (None, "skipped"):
        assert deploy["checks"], deploy
        for c in deploy["checks"]:
            assert c["status"] in ("match", "not built"), c
            if c["status"] == "match":
                assert max(c["abs_difference"].values()) <= 1e-6, c

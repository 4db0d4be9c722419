"""The main job (issue 11): verdicts that follow from their numbers, a decision block that validates
against the documented schema, every shipped problem runs, the report folder is replaced whole."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from shoulder_ctrl.problem import load_problem

from conftest import PAPER_PROBLEM, PROBLEMS, ROOT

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
    with pytest.raises(ProblemFileError, match=r"criteria\.phase_margn_deg: unknown criterion \(did you mean "
                                               r"'phase_margin_deg'\?\)"):
        shoulder_ctrl.load_problem(f)


# ----------------------------------------------------------------------------- the report folder
def test_out_naming_a_file_is_refused_before_any_work(tmp_path):
    target = tmp_path / "afile"
    target.write_text("keep me")
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-m", "shoulder_ctrl.cli", "run", str(PAPER_PROBLEM), "--out", str(target)],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "--out" in lines[0] and "not a folder" in lines[0]
    assert time.perf_counter() - t0 < 30 and target.read_text() == "keep me"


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


def test_interrupted_run_leaves_no_partial_files(tmp_path):
    out = tmp_path / "report"
    out.mkdir()
    (out / "index.md").write_text("earlier report")
    proc = subprocess.Popen([sys.executable, "-m", "shoulder_ctrl.cli", "run", str(PAPER_PROBLEM), "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seen = []
    for line in proc.stderr:               # inside the stages: the plan's figures are with the worker
        seen.append(line)
        if line.startswith("[2/5] plan:"):
            break
    assert seen and seen[-1].startswith("[2/5] plan:"), seen
    children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children")       # Linux (CONFIG_PROC_CHILDREN)
    workers = [int(p) for p in children.read_text().split()] if children.exists() else []
    assert workers or not children.exists()             # the figure worker runs beside the stages
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode != 0
    assert "Traceback" not in err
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


@pytest.mark.slow
@pytest.mark.parametrize("problem", sorted(PROBLEMS.glob("*.toml")), ids=lambda p: p.stem)
def test_run_on_every_shipped_problem(problem, tmp_path, schema):
    out = tmp_path / "report"
    res = subprocess.run([sys.executable, "-m", "shoulder_ctrl.cli", "run", str(problem), "--out", str(out),
                          "--no-figures"], capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert "Traceback" not in res.stderr, res.stderr[-2000:]
    assert res.returncode in (0, 1), res.stderr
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
    for name, status in stages.items():
        if status == "skipped":
            assert summary[name]["skipped"]

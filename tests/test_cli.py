"""The command line: exit codes, one-line errors on stderr, outputs."""

import json

from typer.testing import CliRunner

from shoulder_ctrl.cli import app
from conftest import PAPER_PROBLEM

runner = CliRunner()


def test_analyze_writes_summary_and_series(tmp_path):
    out = tmp_path / "an"
    res = runner.invoke(app, ["analyze", str(PAPER_PROBLEM), "--dt", "0.01", "--out", str(out),
                              "--json", str(tmp_path / "s.json")])
    assert res.exit_code == 0, res.output
    s = json.loads((tmp_path / "s.json").read_text())
    assert len(s["max_abs_joint_rate"]) == 3 and len(s["max_abs_torque"]) == 3
    assert set(s["inertia_range"]) >= {"D11", "D22", "D33", "D12", "D13", "D23"}
    assert [round(v, 3) for v in s["paper_grid"]["max_abs_joint_rate"]] == [5.371, 3.628, 4.689]
    assert (out / "analysis.csv").is_file() and (out / "fig4_joint_rates.png").is_file()


def test_bad_problem_file_exits_2_with_one_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(PAPER_PROBLEM.read_text().replace("l1 = 0.080", "l1 = -1"))
    res = runner.invoke(app, ["analyze", str(bad), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "mass_model.l1 = -1: must be > 0" in lines[0]
    assert "Traceback" not in res.output
    assert not (tmp_path / "o").exists()   # nothing written for bad input


def test_bad_argument_exits_2(tmp_path):
    res = runner.invoke(app, ["analyze", str(PAPER_PROBLEM), "--dt", "-1", "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "--dt = -1 s: must be > 0" in res.stderr


def test_run_writes_report(tmp_path):
    out = tmp_path / "report"
    res = runner.invoke(app, ["run", str(PAPER_PROBLEM), "--out", str(out)])
    summary = json.loads((out / "summary.json").read_text())
    # the exit code follows the run's verdict (issue 11): 0 when nothing fails, 1 when a criterion fails
    assert res.exit_code == (1 if summary["status"] == "fail" else 0), res.output
    assert summary["analysis"]["success"] is True
    page = (out / "index.md").read_text()
    assert "fig4_joint_rates.png" in page and "| quantity |" in page

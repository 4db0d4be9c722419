"""The layout's rules (issue 10): rendering only in report/ (and the CLI), a CLI that starts without
the numeric libraries, the public API importable from each package."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import HANG_S

PACKAGE = Path(__file__).resolve().parents[1] / "shoulder_ctrl"
#: modules allowed to draw figures, write Markdown or write files: the renderers and the CLI on top
RENDERERS = ("report/", "cli.py")
#: the export package writes C sources, a Makefile and a README by design (its product is files)
WRITERS = RENDERERS + ("export/",)
#: the main job composes computation and rendering: it may call the renderers, never draw itself
COMPOSERS = ("pipeline.py",)


def _modules():
    return sorted(p for p in PACKAGE.rglob("*.py"))


def _rel(p: Path) -> str:
    return p.relative_to(PACKAGE).as_posix()


def _imports(tree) -> set[str]:
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            mod = node.module or ""
            names.add(("." * node.level) + mod)
            names |= {("." * node.level) + mod + "." + a.name for a in node.names}
    return names


@pytest.mark.parametrize("path", _modules(), ids=_rel)
def test_only_report_draws_or_writes_markdown(path):
    rel = _rel(path)
    if rel.startswith(RENDERERS):
        return
    tree = ast.parse(path.read_text(encoding="utf-8"))
    imports = _imports(tree)
    assert not [i for i in imports if i.split(".")[0] == "matplotlib"], f"{rel} imports matplotlib"
    report = [i for i in imports if i.lstrip(".").startswith("report") or ".report" in i]
    # a module whose product is files (the C export) may use the atomic writers, nothing else of report/
    if rel.startswith(WRITERS):
        report = [i for i in report if not i.rsplit(".", 1)[-1] in ("report", "writers", "write_text", "write_json",
                                                                     "write_csv", "write_bytes")]
    assert not report or rel in COMPOSERS, f"{rel} imports the renderers: {report}"
    calls = {n.func.attr if isinstance(n.func, ast.Attribute) else getattr(n.func, "id", "")
             for n in ast.walk(tree) if isinstance(n, ast.Call)}
    assert not calls & {"markdown_table", "savefig", "new_figure", "save_figure"}, f"{rel} renders"
    if not rel.startswith(WRITERS):
        writes = calls & {"write_text", "write_bytes", "write_csv", "write_json", "savetxt"}
        assert not writes, f"{rel} writes files: {writes}"


def test_a_module_that_draws_is_caught(tmp_path):
    """The rule above can fail: a module that imports matplotlib is flagged."""
    tree = ast.parse("import matplotlib.pyplot as plt\nfrom ..report import markdown_table\n")
    imports = _imports(tree)
    assert "matplotlib.pyplot" in imports and "..report.markdown_table" in imports


@pytest.mark.parametrize("path", [p for p in _modules() if p.name != "catalog.toml"], ids=_rel)
def test_no_module_is_much_over_600_lines(path):
    n = len(path.read_text(encoding="utf-8").splitlines())
    assert n <= 700, f"{_rel(path)} has {n} lines"


def test_cli_help_imports_no_numeric_library():
    code = ("import sys; from shoulder_ctrl.cli import main; rc = main(['--help']); "
            "heavy = [m for m in ('numpy', 'casadi', 'scipy', 'matplotlib', 'toppra', 'control', 'osqp', 'dask') "
            "if m in sys.modules]; print('HEAVY', heavy); sys.exit(rc)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=HANG_S)
    assert res.returncode == 0, res.stderr
    assert "HEAVY []" in res.stdout, res.stdout[-300:]


def test_version_and_short_help():
    from shoulder_ctrl import __version__
    res = subprocess.run([sys.executable, "-m", "shoulder_ctrl.cli", "--version"], capture_output=True, text=True,
                         timeout=HANG_S)
    assert res.returncode == 0 and res.stdout.strip() == f"shoulder-ctrl {__version__}"
    res = subprocess.run([sys.executable, "-m", "shoulder_ctrl.cli", "plan", "-h"], capture_output=True, text=True,
                         timeout=HANG_S)
    assert res.returncode == 0 and "--method" in res.stdout


@pytest.mark.parametrize("argv, option", [
    (["plan", "--bogus", "x"], "--bogus"),
    (["plan"], "problem"),
    (["plan", "problems/zhang2015_shoulder.toml", "--rate", "abc"], "--rate"),
    (["nope"], "nope"),
])
def test_usage_errors_are_one_line_exit_2(argv, option):
    res = subprocess.run([sys.executable, "-m", "shoulder_ctrl.cli", *argv], capture_output=True, text=True,
                         timeout=HANG_S, cwd=PACKAGE.parent)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and option in lines[0], res.stderr
    assert "Traceback" not in res.stderr


def test_public_api_stays_importable():
    import shoulder_ctrl
    from shoulder_ctrl import timing, tuning, simulation, motors, report  # noqa: F401
    assert callable(shoulder_ctrl.load_problem) and callable(shoulder_ctrl.build_model)
    assert callable(timing.plan) and callable(tuning.tune) and callable(simulation.simulate)
    assert callable(motors.run_study) and callable(motors.select) and callable(report.write_report)

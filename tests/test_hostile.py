"""Hostile input on the loading side (issue 9): every bad file is one clean line, never a traceback.

The corpus comes from :mod:`hostile_corpus`. Each case is loaded through the library loader
(``load_problem`` / ``load_scenario``) with warnings turned into errors; it must either load or
raise a :class:`~shoulder_ctrl.errors.ShoulderCtrlError` whose message is one line of at most
300 characters naming the file and the key path. A deterministic sample runs by default, the
whole corpus with ``-m slow``, and ~30 rejected cases through the real command line.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pytest

import hostile_corpus as hc
from shoulder_ctrl.config import MAX_SHOWN, _fmt, read_toml, safe_stem
from shoulder_ctrl.errors import MAX_MESSAGE_CHARS, ProblemFileError, ShoulderCtrlError, printable
from shoulder_ctrl.motion import ExpressionError, parse_motion
from shoulder_ctrl.problem import load_problem
from shoulder_ctrl.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
CORPUS = hc.corpus()
_SHIPPED = {p.stem for p in (ROOT / "problems").glob("*.toml")} | {p.stem for p in (ROOT / "sims").glob("*.toml")}
_IS_KEY = ["/" in c.label and c.label.split("/")[0] in _SHIPPED for c in CORPUS]   # one pass: was O(n^2), ~20 s
KEY_CASES = [c for c, key in zip(CORPUS, _IS_KEY) if key]
TARGETED = [c for c, key in zip(CORPUS, _IS_KEY) if not key]
#: every targeted case and every 6th key mutation (deterministic)
SAMPLE = TARGETED + KEY_CASES[::6]


def check_case(case: hc.Case, folder: Path) -> str:
    """Load one case; return "load" or "reject", or raise AssertionError describing the failure."""
    entry = case.write(folder)
    loader = load_problem if case.kind == "problem" else load_scenario
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            loader(entry)
    except ShoulderCtrlError as exc:
        msg = str(exc)
        assert "\n" not in msg and "\r" not in msg, f"{case.label}: message is not one line: {msg!r}"
        # the list of every key a table allows comes from its schema, not from the input: it counts
        # towards the printer's bound, the rest of the message towards 300 characters
        own = msg.split("known here: ")[0]
        assert len(own) <= 300, f"{case.label}: message has {len(own)} characters: {msg[:120]!r}..."
        assert len(msg) <= MAX_MESSAGE_CHARS and msg == printable(msg), f"{case.label}: not printable: {msg!r}"
        assert Path(case.entry).name in msg, f"{case.label}: message does not name the file: {msg}"
        assert not case.key or case.key in msg, f"{case.label}: message does not name {case.key}: {msg}"
        assert case.expect != "load", f"{case.label}: must load, but: {msg}"
        return "reject"
    assert case.expect != "reject", f"{case.label}: loaded, but must be refused"
    return "load"


def _run(cases, tmp_path):
    failures, counts = [], {"load": 0, "reject": 0}
    for i, case in enumerate(cases):
        folder = tmp_path / str(i)
        folder.mkdir()
        try:
            counts[check_case(case, folder)] += 1
        except AssertionError as exc:
            failures.append(str(exc))
        except BaseException as exc:     # anything else escaping the loader is a failure
            failures.append(f"{case.label}: {type(exc).__name__}: {str(exc)[:200]}")
    print(f"hostile corpus: {len(cases)} cases, {counts['load']} clean loads, {counts['reject']} clean "
          f"rejections, {len(failures)} failures")
    assert not failures, f"{len(failures)} of {len(cases)} cases failed:\n" + "\n".join(failures[:30])


def test_corpus_sample(tmp_path):
    _run(SAMPLE, tmp_path)


@pytest.mark.slow
def test_full_corpus(tmp_path):
    _run(CORPUS, tmp_path)


def test_corpus_covers_every_shipped_file():
    stems = {c.label.split("/")[0] for c in KEY_CASES}
    assert stems == {p.stem for p in (ROOT / "problems").glob("*.toml")} | {p.stem for p in (ROOT / "sims").glob("*.toml")}
    assert len(CORPUS) > 3000


# ----------------------------------------------------------------------------- names
@pytest.mark.parametrize("name", hc.HOSTILE_NAMES + ["plan:topp", "é", "a" * 500])
def test_safe_stem_is_a_plain_file_name(name):
    stem = safe_stem(name)
    assert stem and len(stem) <= 64 and not stem.startswith(".")
    assert all(ch.isascii() and (ch.isalnum() or ch in "._-") for ch in stem)
    assert Path(stem).name == stem and stem not in (".", "..")


def test_safe_stem_keeps_plain_names():
    assert safe_stem("paper_computed_torque") == "paper_computed_torque"
    assert safe_stem("sim_pd_feedforward") == "sim_pd_feedforward"


@pytest.mark.parametrize("name, rule", [("", "must not be empty"), ("a\nb", "control characters"),
                                         ("a\u0000b", "control characters"), ("x" * 300, "at most 200"),
                                         ("  ", "blank")])
def test_bad_names_are_refused_at_load(tmp_path, name, rule):
    p = tmp_path / "s.toml"
    p.write_text(f"name = {hc._value(name)}\nproblem = \"{(ROOT / 'problems' / 'zhang2015_shoulder.toml').as_posix()}\"\n"
                 "[controller]\nkind = \"computed_torque\"\n")
    with pytest.raises(ProblemFileError, match=rule) as info:
        load_scenario(p)
    assert str(info.value).startswith(f"{p}: name = ") and "\n" not in str(info.value)


def test_simulate_writes_a_hostile_name_inside_out(tmp_path):
    """name = "../../escaped" names the run; its files are written under safe_stem(name) inside --out."""
    sc = tmp_path / "case" / "s.toml"
    sc.parent.mkdir()
    sc.write_text(f'name = "../../escaped"\nproblem = "{(ROOT / "problems" / "zhang2015_shoulder.toml").as_posix()}"\n'
                  'duration = 0.05\n[controller]\nkind = "computed_torque"\nkp = 900\nkd = 60\n')
    out = tmp_path / "case" / "deep" / "out"
    res = subprocess.run([sys.executable, "-m", "shoulder_ctrl.cli", "simulate", str(sc), "--out", str(out)],
                         capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    written = {p.name for p in out.iterdir()}
    stem = safe_stem("../../escaped")
    assert "/" not in stem and f"{stem}.csv" in written and f"{stem}.json" in written
    outside = [p for p in tmp_path.rglob("*escaped*") if out not in p.parents]
    assert not outside


# ----------------------------------------------------------------------------- CSV
def test_csv_content_is_never_echoed(tmp_path):
    (tmp_path / "p").mkdir()
    (tmp_path / "p" / "m.csv").write_text("SECRET-LINE,with,private,data\n1,2,3,4\n")
    text = (ROOT / "problems" / "zhang2015_shoulder.toml").read_text()
    start = text.index("[motion]")
    end = text.index("[path]")
    (tmp_path / "p" / "p.toml").write_text(text[:start] + '[motion]\nkind = "table"\ncsv = "m.csv"\n\n' + text[end:])
    with pytest.raises(ProblemFileError) as info:
        load_problem(tmp_path / "p" / "p.toml")
    msg = str(info.value)
    assert "SECRET" not in msg and "line 1 is not a header" in msg and "motion.csv = 'm.csv'" in msg


@pytest.mark.parametrize("value, rule", [("/etc/passwd", "not an absolute path"),
                                          ("../outside.csv", "inside this file's folder")])
def test_csv_outside_the_folder_is_refused(tmp_path, value, rule):
    (tmp_path / "outside.csv").write_text(hc._GOOD_CSV)
    (tmp_path / "p").mkdir()
    p = tmp_path / "p" / "s.toml"
    p.write_text(f'problem = "{(ROOT / "problems" / "zhang2015_shoulder.toml").as_posix()}"\n'
                 f'[reference]\nkind = "csv"\nfile = "{value}"\n[controller]\nkind = "computed_torque"\n')
    with pytest.raises(ProblemFileError, match=rule) as info:
        load_scenario(p)
    assert "reference.file" in str(info.value) and "root:" not in str(info.value)


# ----------------------------------------------------------------------------- expressions
@pytest.mark.parametrize("text, rule", [
    ("1/0", "divides by zero"), ("0**-1", "divides by zero"), ("9**9**9", "overflows"),
    ("(-1)**0.5", "not a finite real number"), ("sin()", "0 arguments: it takes 1"),
    ("sin(t,t)", "2 arguments: it takes 1"), ("atan2(t)", "1 arguments: it takes 2"),
    ("+".join(["t"] * 3000), "at most 2000"), ("-" * 100_000 + "t", "at most 2000"),
    ("-" * 60 + "t", "nested more than 50"), ("t/0", "not finite at t = 0"),
    ("log(0)", "out of its domain"), ("sqrt(-1)", "out of its domain"),
    ("1e999*t", "not a finite real number"),
    ("open('x')", "calls unknown function 'open', which is not an allowed function \\(allowed: sin, cos"),
    ("t.real", "attribute access"),
])
def test_hostile_expressions_are_refused_with_the_rule(text, rule):
    with pytest.raises(ExpressionError, match=rule) as info:
        parse_motion({"alpha": "0", "beta": text, "gamma": "0"}, "t", [0.0, 0.5, 1.0])
    assert info.value.key == "beta" and "Call(" not in str(info.value) and "\n" not in str(info.value)


def test_expression_finite_check_names_the_first_bad_time():
    with pytest.raises(ExpressionError, match=r"value is not finite at t = 2"):
        parse_motion({"alpha": "1/(t-2)", "beta": "0", "gamma": "0"}, "t", [0.0, 1.0, 2.0, 3.0])


# ----------------------------------------------------------------------------- messages
def test_long_values_are_cut():
    shown = _fmt("a" * 1_048_576)
    assert shown.endswith("...' (1048576 characters)") and len(shown) <= MAX_SHOWN + 30
    assert len(_fmt(list(range(10_000)))) <= MAX_SHOWN + 30


def test_duplicate_key_is_named(tmp_path):
    p = tmp_path / "a.toml"
    p.write_text("[actuators]\nmax_speed = 1\nmax_speed = 2\n")
    with pytest.raises(ProblemFileError, match="key 'max_speed' is defined twice"):
        read_toml(p)


def test_byte_order_mark_is_accepted(tmp_path):
    p = tmp_path / "p.toml"
    p.write_bytes(b"\xef\xbb\xbf" + (ROOT / "problems" / "zhang2015_shoulder.toml").read_bytes())
    assert load_problem(p).name == "zhang2015_shoulder"


def test_deep_nesting_is_one_line(tmp_path):
    p = tmp_path / "p.toml"
    p.write_text("x = " + "[" * 100_000 + "]" * 100_000 + "\n")
    with pytest.raises(ProblemFileError, match="nested too deeply"):
        read_toml(p)


def test_typos_get_a_did_you_mean(tmp_path):
    text = (ROOT / "problems" / "zhang2015_shoulder.toml").read_text()
    p = tmp_path / "p.toml"
    p.write_text(text.replace("max_torque =", "max_torqe ="))
    with pytest.raises(ProblemFileError, match=r"actuators.max_torque: required key is missing; "
                                               r"did you mean 'max_torque'\? \(found 'max_torqe'\)"):
        load_problem(p)
    p.write_text(text.replace("max_speed = 6.0", "max_speed = 6.0\nmax_acceleraton = 3"))
    with pytest.raises(ProblemFileError, match=r"actuators.max_acceleraton: unknown key \(did you mean "
                                               r"'max_acceleration'\? known here: (.*)\)$") as info:
        load_problem(p)
    from shoulder_ctrl.problem import ACTUATOR_KEYS
    assert info.value.args[0].split("known here: ")[1][:-1].split(", ") == sorted(ACTUATOR_KEYS)


@pytest.mark.parametrize("table, typo, nearest", [("timing", "torque_headrom", "torque_headroom"),
                                                   ("timing", "max_jerkk", "max_jerk"),
                                                   ("selection", "thermal_binz", "thermal_bins"),
                                                   ("sensors", "delay_tick", "delay_ticks")])
def test_unknown_keys_list_every_key_of_the_table(tmp_path, table, typo, nearest):
    """Issue 19: the [timing] typo torque_headrom listed only the keys the loader had read so far."""
    from shoulder_ctrl.motors.study import SELECTION_KEYS
    from shoulder_ctrl.problem import SENSOR_KEYS
    from shoulder_ctrl.timing.options import TIMING_KEYS
    keys = {"timing": TIMING_KEYS, "selection": SELECTION_KEYS, "sensors": SENSOR_KEYS}[table]
    text = (ROOT / "problems" / "zhang2015_shoulder.toml").read_text()
    p = tmp_path / "p.toml"
    p.write_text(text.replace(f"[{table}]", f"[{table}]\n{typo} = 1", 1) if f"[{table}]" in text
                 else text + f"\n[{table}]\n{typo} = 1\n")
    with pytest.raises(ProblemFileError) as info:
        load_problem(p)
    msg = str(info.value)
    assert msg.startswith(f"{p}: {table}.{typo}: unknown key (did you mean {nearest!r}? known here: ")
    assert msg.split("known here: ")[1][:-1].split(", ") == sorted(keys)


def test_scenario_and_problem_are_told_apart():
    with pytest.raises(ProblemFileError, match="this is a scenario file, not a problem"):
        load_problem(ROOT / "sims" / "paper_computed_torque.toml")
    with pytest.raises(ProblemFileError, match="this is a problem file, not a scenario"):
        load_scenario(ROOT / "problems" / "zhang2015_shoulder.toml")


# ----------------------------------------------------------------------------- whole-file validation
@pytest.mark.parametrize("extra, match", [
    ('\n[timing]\ngrid_points = 1000000000\n', r"timing.grid_points = 1000000000: must be <= 100000"),
    ('\n[timing]\ncheck_rate = 1e12\n', r"timing.check_rate = 1e\+12: must be <= 100000"),
    ('selection = 3\n', r"^[^ ]*p.toml: selection = 3: must be a table"),
    ('\n[selection]\nobjective = "cheapest-ever"\n', r"selection.objective"),
])
def test_every_table_is_validated_at_load(tmp_path, extra, match):
    p = tmp_path / "p.toml"
    text = (ROOT / "problems" / "zhang2015_shoulder.toml").read_text()
    if extra.startswith("\n[timing]\n"):        # the shipped file has a [timing] table: add the key to it
        from hostile_corpus import with_timing
        p.write_text(with_timing(text, extra[len("\n[timing]\n"):].strip()))
    else:
        p.write_text(extra + text if extra.startswith("selection") else text + extra)
    with pytest.raises(ShoulderCtrlError, match=match):
        load_problem(p)


def test_a_broken_path_is_refused_at_load(tmp_path):
    p = tmp_path / "p.toml"
    p.write_text((ROOT / "problems" / "zhang2015_shoulder.toml").read_text().replace(
        'alpha = "pi/6*sin(2*pi*s)"', 'alpha = "pi/6*sin(2*pi*t)"'))
    with pytest.raises(ProblemFileError, match=r"path.alpha = .*unknown name 't'"):
        load_problem(p)


def test_simulation_work_is_bounded_at_load(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(f'problem = "{(ROOT / "problems" / "zhang2015_shoulder.toml").as_posix()}"\n'
                 '[controller]\nkind = "computed_torque"\n[control]\nrate = 1e5\nsubsteps = 1000\n')
    with pytest.raises(ProblemFileError, match=r"integration steps: must be at most 2e\+07"):
        load_scenario(p)


# ----------------------------------------------------------------------------- the command line
def _cli_sample() -> list[hc.Case]:
    """~30 cases the library refuses, chosen deterministically across the kinds of input."""
    pick = [c for c in TARGETED if c.expect == "reject"][::4]
    pick += [c for c in KEY_CASES if c.label.endswith((":nan", ":huge"))][::25]
    return pick[:30]


@pytest.mark.parametrize("count", [6, pytest.param(30, marks=pytest.mark.slow)])
def test_cli_refuses_hostile_files_in_one_line(tmp_path, count):
    """``analyze FILE --out D``: exit 2, one stderr line, no traceback, nothing written outside D. The 6
    run as real processes, the 30 through the CLI's entry point in this process (see
    :func:`run_cli_in_process`; RuntimeWarnings as errors either way)."""
    env = dict(os.environ, PYTHONWARNINGS="error::RuntimeWarning")
    cases = _cli_sample()[::30 // count][:count]
    assert len(cases) == count
    failures = []
    for i, case in enumerate(cases):
        folder = tmp_path / str(i)
        folder.mkdir()
        entry = case.write(folder)
        before = {p for p in folder.rglob("*")}
        out = folder / "out"
        args = ["analyze", str(entry), "--out", str(out)]
        if count <= 6:
            res = subprocess.run([sys.executable, "-m", "shoulder_ctrl.cli", *args],
                                 capture_output=True, text=True, timeout=300, cwd=folder, env=env)
        else:
            res = run_cli_in_process(args, folder, warnings_as_errors=(RuntimeWarning,))
        lines = res.stderr.strip().splitlines()
        new = {p for p in folder.rglob("*")} - before
        stray = [p for p in new if p != out and out not in p.parents]
        if res.returncode != 2 or len(lines) != 1 or "Traceback" in res.stderr + res.stdout or stray:
            failures.append(f"{case.label}: exit {res.returncode}, stderr {res.stderr[-300:]!r}, stray {stray}")
    assert not failures, "\n".join(failures)


# ----------------------------------------------------------------------------- simulation work
def test_integration_steps_count_substeps():
    from shoulder_ctrl.config import MAX_INTEGRATION_STEPS
    from shoulder_ctrl.errors import InputError
    from shoulder_ctrl.simulation.settings import SimulationSettings
    assert SimulationSettings(control_rate=1000.0, substeps=4).integration_steps(2.0) == 8000
    s = SimulationSettings(control_rate=1e6, substeps=1000)       # 1e5 ticks only: the substeps make it 1e8
    with pytest.raises(InputError, match=r"^control.rate = 1e\+06 Hz x substeps = 1000 over duration = 0.1 s is "
                                         r"1e\+08 integration steps: must be at most 2e\+07"):
        s.integration_steps(0.1)
    assert s.integration_steps(MAX_INTEGRATION_STEPS / 1e9) == MAX_INTEGRATION_STEPS
    with pytest.raises(InputError, match="duration = inf s: must be finite"):
        s.integration_steps(float("inf"))


def test_a_planned_reference_is_bounded_after_planning(tmp_path):
    """``kind = "plan"``: the duration is known only after planning; refused then, before any allocation."""
    from shoulder_ctrl.errors import InputError
    from shoulder_ctrl.scenario import run_scenario
    p = tmp_path / "s.toml"
    p.write_text(f'problem = "{(ROOT / "problems" / "zhang2015_shoulder.toml").as_posix()}"\n'
                 '[reference]\nkind = "plan"\nmethod = "topp"\n'
                 '[controller]\nkind = "computed_torque"\nkp = 900\nkd = 60\n[control]\nrate = 1e5\nsubsteps = 1000\n')
    sc = load_scenario(p)                   # the span is unknown at load
    with pytest.raises(InputError, match=r"^control.rate = 100000 Hz x substeps = 1000 over duration = [0-9.]+ s is "
                                         r"[0-9.e+]+ integration steps: must be at most 2e\+07"):
        run_scenario(sc, compile=False)


# ----------------------------------------------------------------------------- command-line options
CLI_CASES = hc.cli_cases()


def _cli_option_sample() -> list[hc.CliCase]:
    """Two cases per command, deterministic: an option value (rotating through the values) and an
    output path (--out or --json)."""
    pick = []
    for k, cmd in enumerate(hc.CLI_OPTIONS):
        mine = [c for c in CLI_CASES if c.argv[0] == cmd]
        values = [c for c in mine if c.option not in ("--out", "--json")]
        outputs = [c for c in mine if c.option in ("--out", "--json")]
        pick += [values[k % len(values)]] if values else []
        pick += [outputs[k % len(outputs)]]
    return pick


def _read_only_folder(tmp_path: Path) -> Path:
    """A folder this user cannot create anything in (/sys for root, whom permissions do not stop)."""
    if os.geteuid() == 0:
        return Path("/sys")
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    return ro


def _shipped_files() -> set:
    return {(p, p.stat().st_mtime_ns) for d in ("problems", "sims") for p in (ROOT / d).rglob("*")}


class _Ran:
    """What a command line gave: exit code, stdout, stderr."""

    def __init__(self, returncode: int, stdout: str, stderr: str):
        self.returncode, self.stdout, self.stderr = returncode, stdout, stderr


def run_cli_in_process(args, cwd: Path, *, warnings_as_errors=()) -> _Ran:
    """``shoulder-ctrl ARGS`` through :func:`shoulder_ctrl.cli.main` in this process, from ``cwd``: the
    same entry point as the installed script, without a Python start and the package's imports per case
    (a subprocess per case cost 1-3 s, most of the hostile corpus's 12 min on a loaded machine). An
    exception escaping ``main`` is a traceback the user would see: it is returned as one, on stderr."""
    import contextlib
    import io
    import traceback
    from shoulder_ctrl import cli, interrupts
    out, err = io.StringIO(), io.StringIO()
    here = os.getcwd()
    try:
        os.chdir(cwd)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), warnings.catch_warnings():
            for category in warnings_as_errors:
                warnings.simplefilter("error", category)
            try:
                code = cli.main(list(args))
            except SystemExit as exc:                 # what the script would exit with
                code = exc.code if isinstance(exc.code, int) else 1
            except BaseException:                     # noqa: BLE001 - shown as the traceback it would be
                traceback.print_exc()
                code = 1
    finally:
        os.chdir(here)
        interrupts.reset()
    return _Ran(code, out.getvalue(), err.getvalue())


def check_cli_case(case: hc.CliCase, tmp: Path, *, subprocess_run: bool = False) -> str:
    """Run one hostile command line (in this process, or as a real ``python -m shoulder_ctrl.cli``
    process with ``subprocess_run``); return '' or what went wrong."""
    (tmp / "f").write_text("a file, not a folder\n")
    case.write(tmp)
    ro = _read_only_folder(tmp)
    before = set(tmp.rglob("*"))
    out = tmp / "out"
    shipped = _shipped_files()
    t0 = time.monotonic()
    if subprocess_run:
        try:
            res = subprocess.run([sys.executable, "-m", "shoulder_ctrl.cli", *case.args(tmp, ro)], capture_output=True,
                                 text=True, timeout=CLI_TIMEOUT_S, cwd=tmp)
        except subprocess.TimeoutExpired:
            return f"{case.label}: still running after {CLI_TIMEOUT_S} s"
    else:
        res = run_cli_in_process(case.args(tmp, ro), tmp)
    lines = res.stderr.strip().splitlines()
    stray = [p for p in set(tmp.rglob("*")) - before if p != out and out not in p.parents]
    problems = []
    if res.returncode != 2:
        problems.append(f"exit {res.returncode}")
    named = case.named(tmp, ro)
    if len(lines) != 1 or not lines[0].startswith("error: ") or named not in lines[0]:
        problems.append(f"stderr is not one line naming {named}")
    if "SECRET" in res.stderr + res.stdout:
        problems.append("a file's content echoed")
    if len(res.stderr) > 400:
        problems.append(f"{len(res.stderr)} characters on stderr")
    if "Traceback" in res.stderr + res.stdout or "Warning" in res.stderr:
        problems.append("a traceback or warning")
    if stray or _shipped_files() != shipped:
        problems.append(f"wrote outside --out: {sorted(map(str, stray))[:3]}")
    if problems:
        return f"{case.label}: {', '.join(problems)} ({time.monotonic() - t0:.1f} s): {res.stderr[-300:]!r}"
    return ""


#: a refused command line must end well within this, s (a clean refusal takes a few seconds)
CLI_TIMEOUT_S = 120


def _run_cli(cases, tmp_path, *, subprocess_run: bool = False):
    failures = []
    for i, case in enumerate(cases):
        tmp = tmp_path / str(i)
        tmp.mkdir()
        failures.append(check_cli_case(case, tmp, subprocess_run=subprocess_run))
    failures = [f for f in failures if f]
    print(f"hostile command lines: {len(cases)} cases, {len(cases) - len(failures)} clean refusals, "
          f"{len(failures)} failures")
    assert not failures, f"{len(failures)} of {len(cases)} command lines failed:\n" + "\n".join(failures[:30])


def _registered() -> dict:
    """command -> {option: takes a value} of the Typer app as the installed script builds it."""
    import typer
    from shoulder_ctrl.cli import app
    group = typer.main.get_command(app)     # (typer may vendor its click: options told by their param_type_name)
    return {name: {o: not p.is_flag for p in cmd.params if p.param_type_name == "option"
                   for o in (*p.opts, *p.secondary_opts)} for name, cmd in group.commands.items()}


def test_cli_corpus_covers_every_command_and_option():
    """Every command the app registers has hostile cases for --out (and --json where it has one) and for
    every option that takes a value; a new command or option without cases fails here."""
    registered = _registered()
    commands = {c.argv[0] for c in CLI_CASES}
    assert commands == set(registered) and set(hc.CLI_OPTIONS) == set(registered)
    for cmd in commands:
        labels = [c.label for c in CLI_CASES if c.argv[0] == cmd]
        assert any("--out=<a file>" in x for x in labels) and any("/proc/x" in x for x in labels)
        assert any("read-only" in x for x in labels)
        covered = {c.option for c in CLI_CASES if c.argv[0] == cmd} | set(hc.CLI_NAMED_AS)
        for option, takes_value in registered[cmd].items():
            if option in hc.CLI_EXEMPT:
                assert not takes_value, f"{cmd} {option}: exempt but takes a value"
                continue
            assert takes_value, f"{cmd} {option}: a flag not in hostile_corpus.CLI_EXEMPT"
            assert option in covered or hc.CLI_NAMED_AS.get(option, option) in covered, \
                f"{cmd} {option} has no hostile case (hostile_corpus.CLI_OPTIONS / CLI_TEXT / CLI_TUPLES)"
    assert {c.argv[0] for c in CLI_CASES if c.option == "--json"} == set(hc.JSON_COMMANDS)
    assert set(hc.JSON_COMMANDS) == {cmd for cmd, opts in registered.items() if "--json" in opts}
    assert {c.argv[0] for c in _cli_option_sample()} == set(registered)


def test_cli_option_sample(tmp_path):
    """Two hostile command lines per command as real processes (``python -m shoulder_ctrl.cli``, as the
    installed script runs): exit 2, one line naming the option, nothing from a child process."""
    _run_cli(_cli_option_sample(), tmp_path, subprocess_run=True)


@pytest.mark.slow
def test_cli_option_corpus(tmp_path):
    """Every hostile command line of :func:`hostile_corpus.cli_cases` (~390), through the CLI's entry
    point in this process (the sample above runs the same checks as processes)."""
    _run_cli(CLI_CASES, tmp_path)


# ----------------------------------------------------------------------------- generated code (issue 19)
HOSTILE_C_NAME = 'x */ int injected_token(void) { return system("touch pwned"); } /* \\ ??/ é'


def test_comment_text_is_inert_in_any_comment():
    from shoulder_ctrl.export.c_sources import MAX_COMMENT_CHARS, comment_text
    for text in (HOSTILE_C_NAME, "*/*/*/", "/*/", "a\nb\rc\0d\\", "*" * 10 + "/" * 10, "x" * 5000):
        out = comment_text(text)
        assert "*/" not in out and "/*" not in out and "??" not in out and "\\" not in out
        assert len(out) <= MAX_COMMENT_CHARS
        assert all(0x20 <= ord(ch) < 0x7f for ch in out)
    assert comment_text("paper_pd_feedforward (t in s)") == "paper_pd_feedforward (t in s)"


def _strip_c_comments(text: str) -> str:
    """The C text outside /* */ comments and string literals (what the compiler reads as code)."""
    import re
    return re.sub(r'/\*.*?\*/|"(?:\\.|[^"\\])*"', " ", text, flags=re.S)


def test_export_of_a_hostile_name_compiles_without_the_injected_code(tmp_path):
    """The scenario's name reaches shc.h / shc.c only as inert comment text: the C compiles and holds
    no symbol from the name, and every number in the header is a plain literal (no np.float64(...))."""
    import re
    import shutil
    from shoulder_ctrl.export import export_controller
    sc = tmp_path / "s.toml"
    src = (ROOT / "sims" / "paper_encoders_4096.toml").read_text()       # encoders: counts go into shc.h
    sc.write_text(f"name = {hc._value(HOSTILE_C_NAME)}\n"
                  + "\n".join(ln for ln in src.splitlines() if not ln.startswith("name ="))
                  .replace('"../problems/', f'"{(ROOT / "problems").as_posix()}/'))
    result = export_controller(sc, tmp_path / "out")
    header, source = ((tmp_path / "out" / f"shc.{e}").read_text() for e in ("h", "c"))
    for text in (header, source, (tmp_path / "out" / "Makefile").read_text()):
        assert "injected_token" not in _strip_c_comments(text) and "??/" not in text
        assert "np.float64" not in text
    assert "np.float64" not in (tmp_path / "out" / "README.md").read_text()
    assert "injected_token" in header            # the name is there, but only inside a comment
    assert "encoders (4096, 4096, 4096 counts/rev" in header
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler")
    obj = tmp_path / "shc.o"
    res = subprocess.run([cc, "-std=c99", "-c", "-Werror=implicit-function-declaration", str(tmp_path / "out" / "shc.c"),
                          "-I", str(tmp_path / "out"), "-o", str(obj)], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    nm = subprocess.run(["nm", str(obj)], capture_output=True, text=True)
    if nm.returncode == 0:
        assert "injected_token" not in nm.stdout and not re.search(r"\bsystem\b", nm.stdout)
    assert not (tmp_path / "pwned").exists() and result.success

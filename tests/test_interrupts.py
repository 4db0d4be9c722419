"""SIGINT and SIGTERM stop every command (issue 19): exit 130 / 143, one line on stderr and no
traceback (nor one from a child), the earlier output byte for byte, no staging folder or ``.part``
file, no process left behind.

Each case starts the real command line in a session of its own (a shell's job: a terminal's Ctrl-C
reaches its whole process group) with ``SHOULDER_CTRL_TEST_SIGNAL_AT``, which makes the process
signal its group at a named point (:func:`shoulder_ctrl.interrupts.point`: inside an IPOPT
iteration, before a toppra or ruckig solve, a C compiler running, a stage starting, a file about
to be written, ...), an event, not a moment guessed with a sleep. The stop is timed from the
process's ``test: SIGxxx at ...`` mark to its exit against a loose ceiling (the stops measured take
well under a second), and each case checks that the work after the point never happened (the next
stage line, the next file).
"""

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from conftest import HANG_S, PAPER_PROBLEM, PROBLEMS, ROOT

P2P = PROBLEMS / "shoulder_point_to_point.toml"
SCENARIO = ROOT / "sims" / "paper_computed_torque.toml"
#: seconds from the signal to the process's end, at most: loose (load), the measured stops take < 1 s
CEILING_S = 10.0
CODES = {"INT": 130, "TERM": 143}


def _session_processes(sid: int) -> list[int]:
    """Living processes still in session ``sid`` (the command and every child it started). A zombie
    is dead: a killed compiler's own children (cc1, as) are left to PID 1 to reap."""
    left = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                if os.getsid(int(entry)) == sid and not _describe(int(entry)).startswith(f"{entry} state Z"):
                    left.append(int(entry))
            except (ProcessLookupError, PermissionError):
                pass
    return left


def _describe(pid: int) -> str:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")[:120]
    except OSError:
        return f"{pid} (gone)"
    return f"{pid} state {stat.rsplit(')', 1)[1].split()[0]}: {cmd}"


def _earlier_output(folder: Path, report: bool = True) -> dict:
    """An earlier output in ``folder`` (a report: index.md and summary.json); its bytes by name."""
    folder.mkdir(parents=True, exist_ok=True)
    names = ["index.md", "summary.json", "plan.csv", "plan.json"] if report else \
        ["plan.csv", "plan.json", "analysis.csv", "shc.c", "export.json", "sim.csv"]
    for name in names:
        (folder / name).write_text(f"earlier {name}\n")
    return _snapshot(folder)


def _snapshot(folder: Path) -> dict:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _interrupted(args, cwd: Path, at: str, sig: str = "INT", env: dict | None = None):
    """Run ``shoulder-ctrl ARGS`` signalled with SIG at the point ``at``; check the common promises and
    return the stderr lines before the mark and those after it."""
    environ = {k: v for k, v in os.environ.items() if not k.startswith("SHOULDER_CTRL_TEST_")}
    environ.update(env or {}, SHOULDER_CTRL_TEST_SIGNAL_AT=at, SHOULDER_CTRL_TEST_SIGNAL=sig)
    with open(cwd / "stdout.txt", "w") as stdout:
        proc = subprocess.Popen([sys.executable, "-m", "shoulder_ctrl.cli", *map(str, args)], cwd=cwd, env=environ,
                                stdout=stdout, stderr=subprocess.PIPE, text=True, start_new_session=True)
        before, after, marked = [], [], None
        for line in proc.stderr:
            if line.startswith("test: SIG") and marked is None:
                marked = time.monotonic()
                continue
            (before if marked is None else after).append(line.rstrip("\n"))
        proc.wait(HANG_S)
    ended = time.monotonic()
    left = _session_processes(proc.pid)
    assert marked is not None, f"the point {at!r} was never reached: {before[-5:]}"
    assert proc.returncode == CODES[sig], (proc.returncode, before[-5:], after)
    assert after == [f"error: interrupted by SIG{sig}"], after           # one line, no traceback, no warning
    assert not any("Traceback" in s or "WARNING" in s or "Fatal" in s for s in before), before
    assert ended - marked < CEILING_S, ended - marked
    assert not left, f"processes left behind: {[_describe(pid) for pid in left]}"
    hidden = [p for p in cwd.rglob(".*") if p.name not in (".", "..")]
    assert not hidden, f"staging folders or .part files left: {hidden}"
    return before, after


# ------------------------------------------------------------------------------ run, every stage
@pytest.mark.parametrize("at, sig, done", [
    ("stage:analysis", "INT", 0),
    # select-motors runs second (issue 20: the drive first) and plans the reference cycle itself: the first
    # toppra and IPOPT work of the run is its own
    ("toppra", "TERM", 1),                  # the torque-only warm start of the smooth plan
    ("ipopt:smooth_topp*", "INT", 1),       # inside an IPOPT iteration (issue 19's report)
    ("ipopt:smooth_topp*", "TERM", 1),
    ("stage:select-motors", "INT", 1),
    ("stage:plan", "TERM", 2),
    ("stage:tune", "TERM", 3),
    ("stage:simulate", "INT", 4),
    ("stage:deploy", "INT", 5),              # the C build of deploy/ (interrupts.run) follows
], ids=lambda v: str(v))
def test_run_stops_in_every_stage_and_keeps_the_earlier_report(tmp_path, at, sig, done, fast_run_problem):
    out = tmp_path / "report"
    earlier = _earlier_output(out)
    before, _ = _interrupted(["run", fast_run_problem, "--out", out, "--no-figures"], tmp_path, at, sig)
    stages = [s for s in before if s.startswith("[")]
    assert len(stages) == done, stages                    # the stage signalled never finished
    assert _snapshot(out) == earlier
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report", "stdout.txt"]


def test_run_stops_while_the_figure_worker_starts(tmp_path):
    """The worker (a python -c child) is still importing when Ctrl-C reaches the job's process group:
    it is in a group of its own, prints nothing, and is killed and reaped by the run."""
    out = tmp_path / "report"
    earlier = _earlier_output(out)
    _interrupted(["run", PAPER_PROBLEM, "--out", out], tmp_path, "figures", "INT")
    assert _snapshot(out) == earlier


# ------------------------------------------------------------------------ plan, every method
@pytest.mark.parametrize("method, problem, at, sig", [
    ("topp", PAPER_PROBLEM, "toppra", "INT"),
    ("casadi", PAPER_PROBLEM, "ipopt:convex_topp", "TERM"),
    ("smooth", PAPER_PROBLEM, "ipopt:smooth_topp*", "INT"),
    ("collocation", P2P, "ipopt:min_time_p2p", "TERM"),
    ("ruckig", PAPER_PROBLEM, "ruckig", "INT"),
], ids=lambda v: v if isinstance(v, str) and "/" not in v else None)
def test_plan_stops_in_every_method(tmp_path, method, problem, at, sig):
    out = tmp_path / "plan"
    earlier = _earlier_output(out, report=False)
    _interrupted(["plan", problem, "--method", method, "--out", out, "--json", out / "plan.json"], tmp_path, at, sig)
    assert _snapshot(out) == earlier


def test_plan_interrupted_while_writing_leaves_the_earlier_files(tmp_path):
    """The signal falls between two of its files (plan.csv written, the figures not yet): every file
    is as it was (the command's files go into place together at its end)."""
    out = tmp_path / "plan"
    earlier = _earlier_output(out, report=False)
    _interrupted(["plan", PAPER_PROBLEM, "--method", "topp", "--out", out], tmp_path, "write:plan_torque.png", "TERM")
    assert _snapshot(out) == earlier


def test_compiler_is_killed_and_the_cache_keeps_no_part_file(tmp_path):
    """A cold cache: Ctrl-C reaches the C compilers too; none is left, none is reported as a cache
    failure (no CacheWarning line), no half library in the cache."""
    cache = tmp_path / "cache"
    before, _ = _interrupted(["plan", PAPER_PROBLEM, "--method", "topp", "--out", tmp_path / "plan"], tmp_path,
                             "compile", "INT", env={"SHOULDER_CTRL_CACHE": str(cache)})
    assert not any("warning" in s.lower() for s in before), before
    assert not (tmp_path / "plan").exists()
    assert not [p.name for p in cache.rglob("*") if p.suffix == ".so"]


# -------------------------------------------------------------------------- the other commands
def test_analyze_tune_simulate_export_stop(tmp_path):
    for args, at, sig in [
        (["analyze", PAPER_PROBLEM, "--out", "OUT", "--json", "OUT/summary.json"], "write:analysis.csv", "INT"),
        (["tune", PAPER_PROBLEM, "--out", "OUT"], "tune:PD design per joint", "TERM"),
        (["simulate", SCENARIO, "--out", "OUT"], "simulate:progress", "INT"),
        (["export", SCENARIO, "--out", "OUT"], "write:shc.c", "TERM"),
    ]:
        case = tmp_path / args[0]
        case.mkdir()
        out = case / "out"
        earlier = _earlier_output(out, report=False)
        _interrupted([str(a).replace("OUT", str(out)) for a in args], case, at, sig)
        assert _snapshot(out) == earlier, args[0]


def test_select_motors_on_a_dask_scheduler_stops(tmp_path):
    distributed = pytest.importorskip("distributed")
    out = tmp_path / "motors"
    earlier = _earlier_output(out, report=False)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp",
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        _interrupted(["select-motors", PAPER_PROBLEM, "--cycle", "motion", "--scheduler", cluster.scheduler_address,
                      "--out", out], tmp_path, "dask", "TERM")
    assert _snapshot(out) == earlier


def test_select_motors_thread_runner_stops(tmp_path):
    """The local runner's worker threads (never reached by a signal) stop at their next block and
    the queued blocks are dropped: ``select`` raises Interrupted, and no thread is left."""
    script = textwrap.dedent(f"""
        import sys, threading
        sys.path.insert(0, {str(ROOT)!r})
        from shoulder_ctrl import interrupts
        from shoulder_ctrl.problem import load_problem
        import shoulder_ctrl.motors as mo
        interrupts.install()
        problem = load_problem({str(PAPER_PROBLEM)!r})
        cyc = mo.duty_cycle(problem, "motion", dt=5e-3)
        try:
            mo.select(problem, None, [cyc], mo.SizingOptions(chunk_size=8), workers=2)
        except interrupts.Interrupted as exc:
            print("stopped", exc.signum, [t.name for t in threading.enumerate() if t is not threading.main_thread()])
    """)
    env = {k: v for k, v in os.environ.items() if not k.startswith("SHOULDER_CTRL_TEST_")}
    env.update(SHOULDER_CTRL_TEST_SIGNAL_AT="sizing", SHOULDER_CTRL_TEST_SIGNAL="INT")
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=HANG_S,
                         start_new_session=True)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.strip() == f"stopped {int(signal.SIGINT)} []", res.stdout
    assert "Traceback" not in res.stderr

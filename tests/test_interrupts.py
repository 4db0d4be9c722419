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

With ``SHOULDER_CTRL_TEST_NATIVE_HANG=1`` the signalled thread then blocks for good in native code
(a long MUMPS factorisation that never ends): only the watchdog thread can end those processes, so
these cases are timed by nothing; without the watchdog they fail by the ``HANG_S`` guard.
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


@pytest.mark.parametrize("sig", ["INT", "TERM"])
def test_run_stops_while_the_forked_child_evaluates(tmp_path, sig):
    """The selection's closed loop on both cores (issue 20): the signal reaches the process group right
    after the fork, the child evaluating its configurations (SIGINT ignored there, SIGTERM its default)
    and the parent starting its own: the run kills and reaps the child, which prints nothing."""
    out = tmp_path / "report"
    earlier = _earlier_output(out)
    before, _ = _interrupted(["run", PAPER_PROBLEM, "--out", out, "--no-figures"], tmp_path, "closed-loop:forked", sig)
    assert [s for s in before if s.startswith("[")] == [s for s in before if s.startswith("[1/")]    # analysis
    assert _snapshot(out) == earlier
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report", "stdout.txt"]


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
    cache, tmp = tmp_path / "cache", tmp_path / "tmp"
    tmp.mkdir()
    before, _ = _interrupted(["plan", PAPER_PROBLEM, "--method", "topp", "--out", tmp_path / "plan"], tmp_path,
                             "compile", "INT", env={"SHOULDER_CTRL_CACHE": str(cache), "TMPDIR": str(tmp)})
    assert not any("warning" in s.lower() for s in before), before
    assert not (tmp_path / "plan").exists()
    assert not [p.name for p in cache.rglob("*") if p.suffix == ".so"]
    assert not list(tmp.iterdir())           # the private folder, the killed compiler's cc*.s files in it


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


# ------------------------------------------------------------------ a long native call (the watchdog)
HANG_ENV = "SHOULDER_CTRL_TEST_NATIVE_HANG"


def _hung(args, cwd: Path, at: str, sig: str, env: dict | None = None):
    """Run ``ARGS`` (a Python command line) in a session of its own, signalled at the point ``at``
    whose thread then hangs in native code for good (``SHOULDER_CTRL_TEST_NATIVE_HANG``): only the
    watchdog can end it. Returns (exit code, stderr lines, processes left in the session); the
    timeout is the failure guard only (without the watchdog the process never ends)."""
    environ = {k: v for k, v in os.environ.items() if not k.startswith("SHOULDER_CTRL_TEST_")}
    environ.update(env or {}, SHOULDER_CTRL_TEST_SIGNAL_AT=at, SHOULDER_CTRL_TEST_SIGNAL=sig, **{HANG_ENV: "1"})
    proc = subprocess.Popen(args, cwd=cwd, env=environ, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    try:
        _, err = proc.communicate(timeout=HANG_S)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        raise
    return proc.returncode, err.splitlines(), _session_processes(proc.pid)


@pytest.mark.parametrize("at, sig", [("ipopt:*", "INT"), ("ipopt:*", "TERM"),
                                     ("stage:plan", "INT")])   # two stages' files in the staged folder
def test_run_stuck_in_a_native_call_is_ended_by_the_watchdog(tmp_path, at, sig, fast_run_problem):
    """Issue 19: one IPOPT iteration (a MUMPS factorisation) can last a minute, and Python runs its
    signal handler only when the main thread is back in bytecode. Here the main thread never comes
    back (a mutex locked twice inside the iteration callback, the GIL released): the watchdog
    thread ends the run, with figures on (a figure worker is running), the staged report folder
    in the making and the earlier report in place."""
    out = tmp_path / "report"
    earlier = _earlier_output(out)
    _ended_by_the_watchdog(["run", fast_run_problem, "--out", out], tmp_path, at, sig)
    assert _snapshot(out) == earlier
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report"]     # no .report.*.tmp, no .part


def test_run_stuck_while_the_forked_child_evaluates(tmp_path):
    """The parent stuck for good in native code right after the fork (issue 20): the watchdog's clean-ups
    kill the child (interrupts.on_abort), no process is left, the earlier report stays."""
    out = tmp_path / "report"
    earlier = _earlier_output(out)
    _ended_by_the_watchdog(["run", PAPER_PROBLEM, "--out", out, "--no-figures"], tmp_path, "closed-loop:forked", "INT")
    assert _snapshot(out) == earlier


def test_plan_stuck_while_writing_leaves_no_part_file(tmp_path):
    """Stuck between two files of ``plan`` (plan.csv under its ``.part`` name, the figures not yet
    drawn): the watchdog removes the batch's ``.part`` files, the earlier files stay."""
    out = tmp_path / "plan"
    earlier = _earlier_output(out, report=False)
    _ended_by_the_watchdog(["plan", PAPER_PROBLEM, "--method", "topp", "--out", out], tmp_path,
                           "write:plan_torque.png", "TERM")
    assert _snapshot(out) == earlier
    assert not [p for p in tmp_path.rglob("*") if p.name.startswith(".")]


def test_compiler_stuck_is_ended_with_no_cache_leftover(tmp_path):
    """A cold cache, the signal while the first C compiler runs (in the main thread), which then stays
    stuck: the compiler is killed, and no half library, no ``.part`` file in the cache and no
    private compile folder in the temporary folder are left (the interpreter's own clean-up of a
    TemporaryDirectory never runs after ``os._exit``)."""
    cache, tmp = tmp_path / "cache", tmp_path / "tmp"
    tmp.mkdir()
    _ended_by_the_watchdog(["plan", PAPER_PROBLEM, "--method", "topp", "--out", tmp_path / "plan"], tmp_path,
                           "compile", "INT", env={"SHOULDER_CTRL_CACHE": str(cache), "TMPDIR": str(tmp)})
    assert not (tmp_path / "plan").exists()
    assert not [p.name for p in cache.rglob("*") if p.suffix == ".so" or p.name.startswith(".")]
    assert not list(tmp.iterdir())


def _ended_by_the_watchdog(args, cwd: Path, at: str, sig: str, env: dict | None = None) -> None:
    """``shoulder-ctrl ARGS`` hung at ``at`` (:func:`_hung`) ends as any interrupted command: 128 + the
    signal, the one line last on stderr, no traceback, no process left."""
    code, err, left = _hung([sys.executable, "-m", "shoulder_ctrl.cli", *map(str, args)], cwd, at, sig, env)
    assert f"test: SIG{sig} at " in "\n".join(err), err
    assert code == CODES[sig], (code, err[-5:])
    assert err[-1] == f"error: interrupted by SIG{sig}", err[-5:]
    assert err.index(err[-1]) == len(err) - 1                  # one such line
    assert not any("Traceback" in s or "Fatal" in s or "WARNING" in s for s in err), err
    assert not left, f"processes left behind: {[_describe(pid) for pid in left]}"


def test_abort_runs_every_clean_up_and_exits_128_plus_the_signal(tmp_path):
    """The watchdog's end of a stuck process, alone (no CasADi): every registered clean-up runs,
    newest first, a failing one does not stop the others, a finished block's clean-up is gone, the
    buffered stdout is flushed, the one line is the last on stderr."""
    script = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(ROOT)!r})
        from pathlib import Path
        from shoulder_ctrl import interrupts
        interrupts.install(watchdog=True)
        log = Path(sys.argv[1])
        def mark(text):
            with log.open("a") as fh:
                fh.write(text + "\\n")
        def fail():
            raise OSError("a failing clean-up")
        with interrupts.on_abort(lambda: mark("finished block")):
            pass
        interrupts.register(lambda: mark("first"))
        interrupts.register(fail)
        with interrupts.on_abort(lambda: mark("last")), interrupts.native():   # as inside a solve
            print("buffered", end="")
            interrupts.point("here")
    """)
    log = tmp_path / "log.txt"
    environ = {k: v for k, v in os.environ.items() if not k.startswith("SHOULDER_CTRL_TEST_")}
    environ.update(SHOULDER_CTRL_TEST_SIGNAL_AT="here", SHOULDER_CTRL_TEST_SIGNAL="TERM", **{HANG_ENV: "1"})
    res = subprocess.run([sys.executable, "-c", script, str(log)], capture_output=True, text=True, env=environ,
                         timeout=HANG_S, start_new_session=True)
    assert res.returncode == 143, res.stderr
    assert res.stdout == "buffered"
    assert res.stderr.splitlines() == ["test: SIGTERM at here", "error: interrupted by SIGTERM"], res.stderr
    assert log.read_text().splitlines() == ["last", "first"]


def test_abort_waits_for_an_open_deferred_block(tmp_path):
    """A report's swap (a :func:`deferred` block) is never cut by the watchdog while it goes on: here
    the block is still open when the grace period ends (its thread waits on an event); a helper
    thread lets it end only once the watchdog waits for it, and the block's last act (a marker file)
    is seen by the clean-up; then the main thread hangs for good."""
    script = textwrap.dedent(f"""
        import sys, threading
        sys.path.insert(0, {str(ROOT)!r})
        from pathlib import Path
        from shoulder_ctrl import interrupts
        interrupts.install(watchdog=True)
        marker, log = Path(sys.argv[1]), Path(sys.argv[2])
        interrupts.register(lambda: log.write_text("swap done" if marker.exists() else "cut in the swap"))
        go = threading.Event()

        def release():                   # the watchdog waits on the deferred block: let the block end
            while not interrupts._deferred_done._waiters:
                threading.Event().wait(0.01)
            go.set()

        try:
            with interrupts.deferred():
                interrupts.point("here")     # the signal: held back by the block
                threading.Thread(target=release, daemon=True).start()
                go.wait()
                marker.write_text("renamed")
        except interrupts.Interrupted:       # raised at the block's end; then stuck on the way out
            interrupts._hang_natively()
    """)
    marker, log = tmp_path / "marker", tmp_path / "log.txt"
    environ = {k: v for k, v in os.environ.items() if not k.startswith("SHOULDER_CTRL_TEST_")}
    environ.update(SHOULDER_CTRL_TEST_SIGNAL_AT="here")
    res = subprocess.run([sys.executable, "-c", script, str(marker), str(log)], capture_output=True, text=True,
                         env=environ, timeout=HANG_S, start_new_session=True)
    assert res.returncode == 130, res.stderr
    assert res.stderr.splitlines() == ["test: SIGINT at here", "error: interrupted by SIGINT"], res.stderr
    assert log.read_text() == "swap done"


def test_sizing_thread_stuck_is_ended_in_the_join(tmp_path):
    """A local sizing runner's worker thread stuck for good in native code when the signal comes: the
    main thread raises and then waits in the pool's join (a deferred block, held for good); the
    watchdog's wait for the block is bounded, it ends the process anyway."""
    script = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(ROOT)!r})
        from shoulder_ctrl import interrupts
        from shoulder_ctrl.problem import load_problem
        import shoulder_ctrl.motors as mo
        interrupts.install(watchdog=True)
        problem = load_problem({str(PAPER_PROBLEM)!r})
        cyc = mo.duty_cycle(problem, "motion", dt=5e-3)
        try:
            mo.select(problem, None, [cyc], mo.SizingOptions(chunk_size=8), workers=2)
        finally:
            print("never here: the join waits for good", file=sys.stderr)
    """)
    environ = {k: v for k, v in os.environ.items() if not k.startswith("SHOULDER_CTRL_TEST_")}
    environ.update(SHOULDER_CTRL_TEST_SIGNAL_AT="sizing", SHOULDER_CTRL_TEST_SIGNAL="TERM", **{HANG_ENV: "1"})
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=environ,
                         timeout=HANG_S, start_new_session=True)
    assert res.returncode == 143, res.stderr[-2000:]
    assert res.stderr.splitlines()[-2:] == ["test: SIGTERM at sizing", "error: interrupted by SIGTERM"], res.stderr


def test_main_in_process_leaves_no_watchdog_and_the_wakeup_fd_as_it_was(monkeypatch):
    """``cli.main`` starts the watchdog (its thread, the wakeup fd on its socket) and stops it on the
    way out, twice in a row: the caller's wakeup fd back, no thread, no file descriptor left."""
    import socket
    import threading
    from shoulder_ctrl import cli
    name = "shoulder_ctrl-interrupt-watchdog"
    seen = []

    def app(**kwargs):
        fd = signal.set_wakeup_fd(-1)            # read it ...
        signal.set_wakeup_fd(fd)                 # ... and put it back
        seen.append((fd, [t.name for t in threading.enumerate()].count(name)))
        return 0

    monkeypatch.setattr(cli, "app", app)
    reader, writer = socket.socketpair()
    writer.setblocking(False)
    try:
        signal.set_wakeup_fd(writer.fileno())    # the caller's own (as an asyncio loop would set)
        fds = sorted(os.listdir("/proc/self/fd"))
        assert cli.main(["analyze"]) == 0 and cli.main(["analyze"]) == 0
        assert sorted(os.listdir("/proc/self/fd")) == fds
        assert signal.set_wakeup_fd(-1) == writer.fileno()
    finally:
        signal.set_wakeup_fd(-1)
        reader.close()
        writer.close()
    assert len(seen) == 2 and all(fd not in (-1, writer.fileno()) and n == 1 for fd, n in seen), seen
    assert name not in [t.name for t in threading.enumerate()]


def test_install_twice_keeps_one_watchdog():
    """The command line installs before its imports (``armed=False``) and again in ``main``: one
    thread, one socket pair; :func:`uninstall` puts back the wakeup fd found by the first."""
    import threading
    from shoulder_ctrl import interrupts
    name = "shoulder_ctrl-interrupt-watchdog"
    fds = sorted(os.listdir("/proc/self/fd"))
    try:
        interrupts.install(armed=False, watchdog=True)
        during = signal.set_wakeup_fd(-1)
        signal.set_wakeup_fd(during)
        interrupts.install(watchdog=True)
        assert signal.set_wakeup_fd(during) == during
        assert [t.name for t in threading.enumerate()].count(name) == 1
        assert len(os.listdir("/proc/self/fd")) == len(fds) + 2         # the one socket pair
    finally:
        interrupts.uninstall()
    assert signal.set_wakeup_fd(-1) == -1
    assert name not in [t.name for t in threading.enumerate()]
    assert sorted(os.listdir("/proc/self/fd")) == fds

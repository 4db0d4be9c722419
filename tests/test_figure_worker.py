"""Figures drawn by worker processes while the main job computes (issue 13): the same PNG bytes as
drawn in the caller, errors raised at the block's end, a dead worker's figures drawn in the
caller, nothing written after an interrupted block, and the caller's ``__main__`` never re-run."""

import os
import signal
import subprocess
import sys
import textwrap
from collections import deque
from concurrent import futures

import numpy as np
import pytest

from shoulder_ctrl.report import figures as F
from shoulder_ctrl.report.analysis import draw_lines
from shoulder_ctrl.report.worker import DrawingError

from conftest import HANG_S, ROOT


def _data(k: int) -> dict:
    t = np.linspace(0.0, 1.0, 400)
    return {"series": [(t, np.sin((j + 1 + k) * t)) for j in range(3)], "ylabel": "y (1)", "title": f"case {k}"}


@pytest.fixture
def workers(monkeypatch):
    """One figure worker for the test (a fresh pool, closed afterwards)."""
    F._shutdown()
    monkeypatch.setattr(F, "WORKERS", 1)
    yield
    F._shutdown(cancel=True)


def _drawn_by_the_worker():
    """Inside the block: wait until the worker has answered every pending drawing (the caller draws
    none of them itself before the block's end); HANG_S only stops a hang."""
    _, not_done = futures.wait([e[0] for e in F._PENDING], timeout=HANG_S)
    assert not not_done


def test_worker_png_bytes_equal_the_callers(tmp_path, workers):
    here = tmp_path / "here"
    here.mkdir()
    for k in range(3):
        F.render_figure(draw_lines, _data(k), here / f"f{k}.png")        # outside the block: in the caller
    there = tmp_path / "there"
    there.mkdir()
    with F.background_figures():
        (proc,) = F._pool()._procs
        os.kill(proc.pid, signal.SIGSTOP)         # the worker cannot draw: what is on disk was drawn here
        try:
            for k in range(3):
                F.render_figure(draw_lines, _data(k), there / f"f{k}.png")
            F.wait_figures()                      # inside the block: does not wait
            assert not list(there.iterdir())      # handed over, not drawn in the caller
            assert len(F._PENDING) == 3 and not any(e[0].done() for e in F._PENDING)
        finally:
            os.kill(proc.pid, signal.SIGCONT)
        _drawn_by_the_worker()
    for k in range(3):
        assert (there / f"f{k}.png").read_bytes() == (here / f"f{k}.png").read_bytes()
    assert F._PENDING == []


BAD = {"series": "not a list of pairs", "ylabel": "y", "title": "t"}
UNPACK = r"ValueError: not enough values to unpack"


def test_drawing_error_in_the_worker_is_raised_at_the_blocks_end(tmp_path, workers):
    with pytest.raises(DrawingError, match=rf"^drawing bad\.png failed in the figure worker: {UNPACK}"):
        with F.background_figures():
            F.render_figure(draw_lines, _data(0), tmp_path / "good.png")
            F.render_figure(draw_lines, BAD, tmp_path / "bad.png")
            _drawn_by_the_worker()
    assert (tmp_path / "good.png").is_file() and not (tmp_path / "bad.png").exists()


def test_drawing_error_in_the_caller_names_the_figure_too(tmp_path, workers):
    """With the worker gone every drawing is the caller's: its error has the worker's form."""
    with pytest.raises(DrawingError, match=rf"^drawing bad\.png failed in the caller: {UNPACK}") as info:
        with F.background_figures():
            for p in F._pool()._procs:
                p.kill()
                p.wait()
            F.render_figure(draw_lines, _data(0), tmp_path / "good.png")
            F.render_figure(draw_lines, BAD, tmp_path / "bad.png")
    assert isinstance(info.value.__cause__, ValueError)
    assert (tmp_path / "good.png").is_file() and not (tmp_path / "bad.png").exists()


def test_drawing_error_of_a_slow_worker_names_the_figure(tmp_path, workers):
    """The failure seen on a loaded machine: the worker still busy when the block ends, so the caller
    draws the queued (bad) figure; the message must not depend on who drew it."""
    with pytest.raises(DrawingError, match=rf"^drawing bad\.png failed in (the figure worker|the caller): {UNPACK}"):
        with F.background_figures():
            (proc,) = F._pool()._procs
            os.kill(proc.pid, signal.SIGSTOP)
            try:
                F.render_figure(draw_lines, _data(0), tmp_path / "good.png")
                F.render_figure(draw_lines, BAD, tmp_path / "bad.png")
            finally:
                os.kill(proc.pid, signal.SIGCONT)
    assert (tmp_path / "good.png").is_file() and not (tmp_path / "bad.png").exists()


def test_dead_worker_figures_are_drawn_in_the_caller(tmp_path, workers):
    with F.background_figures():
        pool = F._pool()
        for p in pool._procs:
            p.kill()
            p.wait()
        for k in range(3):
            F.render_figure(draw_lines, _data(k), tmp_path / f"f{k}.png")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f0.png", "f1.png", "f2.png"]


def test_a_closed_worker_exits_at_once_without_the_interpreters_teardown(tmp_path, workers):
    """Once the caller closes its pipe the worker ends with status 0 and without running the interpreter's
    teardown (no exit hook runs: matplotlib's and numpy's teardown cost the caller's exit 0.3 s, as it
    waits for the worker): a hook the worker registered while drawing never writes its file."""
    marker = tmp_path / "teardown-ran"
    hook = f"__import__('atexit').register(lambda: open({str(marker)!r}, 'w').close())"
    with pytest.raises(DrawingError, match="failed in the figure worker"):      # eval's result is no Figure
        with F.background_figures():
            (proc,) = F._pool()._procs
            F.render_figure(eval, hook, tmp_path / "none.png")
            _drawn_by_the_worker()
    F._shutdown()                       # closes the pipe and waits for the worker to exit
    assert proc.returncode == 0
    assert not marker.exists()


def test_interrupted_block_writes_nothing_afterwards(tmp_path, workers):
    with pytest.raises(KeyboardInterrupt):
        with F.background_figures():
            pool = F._pool()
            F.render_figure(draw_lines, _data(0), tmp_path / "f0.png")
            _drawn_by_the_worker()
            os.kill(pool._procs[0].pid, signal.SIGSTOP)       # f1 is handed to it (in progress), the rest queued
            for k in range(1, 8):
                F.render_figure(draw_lines, _data(k), tmp_path / f"f{k}.png")
            raise KeyboardInterrupt
    assert all(p.poll() is not None for p in pool._procs)     # the workers were killed and reaped
    for t in pool._threads:                                    # and their feeders ended: no writer is left
        t.join(HANG_S)
        assert not t.is_alive()
    assert F._PENDING == [] and pool._queue == deque()          # and the caller draws nothing later
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f0.png"]


def test_figures_off_or_no_workers_start_no_process(tmp_path, monkeypatch):
    F._shutdown()
    with F.figures_enabled(False), F.background_figures():
        F.render_figure(draw_lines, _data(0), tmp_path / "f.png")
    assert F._POOL is None and not list(tmp_path.iterdir())
    monkeypatch.setattr(F, "WORKERS", 0)
    with F.background_figures():
        F.render_figure(draw_lines, _data(0), tmp_path / "f.png")
    assert F._POOL is None and (tmp_path / "f.png").is_file()


def test_unguarded_user_script_is_not_rerun_by_the_worker(tmp_path):
    """A script without ``if __name__ == "__main__"`` runs once (multiprocessing's spawn would
    re-import it in every worker)."""
    marker = tmp_path / "runs.txt"
    script = tmp_path / "study.py"
    script.write_text(textwrap.dedent(f"""
        import numpy as np
        from pathlib import Path
        from shoulder_ctrl.report import figures as F
        from shoulder_ctrl.report.analysis import draw_lines
        with open({str(marker)!r}, "a") as f:
            f.write("run\\n")
        t = np.linspace(0, 1, 50)
        with F.background_figures():
            F.render_figure(draw_lines, {{"series": [(t, t)], "ylabel": "y", "title": "t"}},
                            Path({str(tmp_path)!r}) / "f.png")
    """))
    env = dict(os.environ, SHOULDER_CTRL_FIGURE_WORKERS="1", PYTHONPATH=str(ROOT))
    res = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=HANG_S, env=env)
    assert res.returncode == 0, res.stderr
    assert "Traceback" not in res.stderr
    assert marker.read_text() == "run\n" and (tmp_path / "f.png").is_file()


@pytest.mark.parametrize("raw, n", [("0", 0), ("2", 2), ("", 1), (" 1 ", 1)])
def test_worker_count_from_the_environment(monkeypatch, raw, n):
    monkeypatch.setenv("SHOULDER_CTRL_FIGURE_WORKERS", raw)
    assert F._workers_from_env() == n


@pytest.mark.parametrize("raw", ["two", "-1", "1.5", "9" * 400])
def test_unusable_worker_count_warns_once_and_draws_in_the_caller(monkeypatch, raw):
    monkeypatch.setenv("SHOULDER_CTRL_FIGURE_WORKERS", raw)
    with pytest.warns(RuntimeWarning, match=r"SHOULDER_CTRL_FIGURE_WORKERS = .*must be an integer in \[0, 4\]; "
                                            r"drawing figures in this process") as rec:
        assert F._workers_from_env() == 0
    assert len(rec) == 1 and repr(raw[:40]) in str(rec[0].message) and len(str(rec[0].message)) < 200


@pytest.mark.parametrize("raw", ["5", "64", "65"])
def test_a_large_worker_count_is_capped_with_one_warning(monkeypatch, raw):
    """Issue 19: 64 workers made 65 processes and 8.2 GB; the count is capped at MAX_WORKERS."""
    monkeypatch.setenv("SHOULDER_CTRL_FIGURE_WORKERS", raw)
    with pytest.warns(RuntimeWarning, match=rf"SHOULDER_CTRL_FIGURE_WORKERS = '{raw}': must be an integer in "
                                            r"\[0, 4\] \(each worker is a process\); using 4") as rec:
        assert F._workers_from_env() == F.MAX_WORKERS == 4
    assert len(rec) == 1

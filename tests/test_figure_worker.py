"""Figures drawn by worker processes while the main job computes (issue 13): the same PNG bytes as
drawn in the caller, errors raised at the block's end, a dead worker's figures drawn in the
caller, nothing written after an interrupted block, and the caller's ``__main__`` never re-run."""

import os
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from shoulder_ctrl.report import figures as F
from shoulder_ctrl.report.analysis import draw_lines

from conftest import ROOT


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


def test_worker_png_bytes_equal_the_callers(tmp_path, workers):
    here = tmp_path / "here"
    here.mkdir()
    for k in range(3):
        F.render_figure(draw_lines, _data(k), here / f"f{k}.png")        # outside the block: in the caller
    there = tmp_path / "there"
    there.mkdir()
    t0 = time.perf_counter()
    with F.background_figures():
        for k in range(3):
            F.render_figure(draw_lines, _data(k), there / f"f{k}.png")
        submitted = time.perf_counter() - t0
        F.wait_figures()                          # inside the block: does not wait
    for k in range(3):
        assert (there / f"f{k}.png").read_bytes() == (here / f"f{k}.png").read_bytes()
    assert submitted < 1.0                        # handed over, not drawn (one figure takes ~0.1 s)
    assert F._PENDING == []


def test_drawing_error_is_raised_at_the_blocks_end(tmp_path, workers):
    bad = {"series": "not a list of pairs", "ylabel": "y", "title": "t"}
    with pytest.raises(Exception, match="drawing bad.png failed in the figure worker"):
        with F.background_figures():
            F.render_figure(draw_lines, _data(0), tmp_path / "good.png")
            F.render_figure(draw_lines, bad, tmp_path / "bad.png")
            time.sleep(3.0)            # let the worker take both (the caller would draw queued ones itself)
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


def test_interrupted_block_writes_nothing_afterwards(tmp_path, workers):
    with pytest.raises(KeyboardInterrupt):
        with F.background_figures():
            procs = list(F._pool()._procs)
            for k in range(8):
                F.render_figure(draw_lines, _data(k), tmp_path / f"f{k}.png")
            raise KeyboardInterrupt
    assert all(p.poll() is not None for p in procs)          # the workers were stopped
    before = sorted(p.name for p in tmp_path.iterdir())
    time.sleep(1.0)
    assert sorted(p.name for p in tmp_path.iterdir()) == before
    assert len(before) < 8 and not [n for n in before if not n.endswith(".png")]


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
    res = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120, env=env)
    assert res.returncode == 0, res.stderr
    assert "Traceback" not in res.stderr
    assert marker.read_text() == "run\n" and (tmp_path / "f.png").is_file()


@pytest.mark.parametrize("raw, n", [("0", 0), ("2", 2), ("", 1), (" 1 ", 1)])
def test_worker_count_from_the_environment(monkeypatch, raw, n):
    monkeypatch.setenv("SHOULDER_CTRL_FIGURE_WORKERS", raw)
    assert F._workers_from_env() == n


@pytest.mark.parametrize("raw", ["two", "-1", "65", "1.5"])
def test_unusable_worker_count_warns_once_and_draws_in_the_caller(monkeypatch, raw):
    monkeypatch.setenv("SHOULDER_CTRL_FIGURE_WORKERS", raw)
    with pytest.warns(RuntimeWarning, match=r"SHOULDER_CTRL_FIGURE_WORKERS = .*must be an integer in \[0, 64\]") as rec:
        assert F._workers_from_env() == 0
    assert len(rec) == 1 and repr(raw) in str(rec[0].message)

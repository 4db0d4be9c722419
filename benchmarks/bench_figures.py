"""Benchmark of the main job's figures (issue 13): time to render every figure of ``shoulder-ctrl run``.

The stage results of the problem (analysis, plan, tune, simulate, select-motors) are computed
once; then every stage's renderer (``report.analysis.analysis_section``, ``report.timing.plan_report``,
``report.tuning.tuning_report``, ``report.simulation.stage_report``, ``report.motors.selection_report``)
writes its files into a fresh folder, with figures and without (``figures_enabled(False)``, which
still writes the CSV / JSON / Markdown). Median of ``--repeat`` renders. The same is measured in the
same run on the code of a git revision (default ``HEAD``, exported with ``git archive``) in a child
process, as the baseline. Run:

    python3 benchmarks/bench_figures.py [problems/zhang2015_shoulder.toml] [--baseline HEAD] [--repeat 3]

CPU (issue 20): the baseline and this tree (figures drawn in the renderer's process) are two
children that build once and then render in alternation (ABBA ...), so the load of a shared
machine drifts over both alike; each render starts with matplotlib's mathtext cache empty, as a
figure worker's single pass does, and its process CPU time is measured with and without figures
('figures CPU': the difference, the drawing alone).
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def build(problem_path: str) -> dict:
    """Compute every stage's result of the main job on ``problem_path`` (no file written)."""
    from shoulder_ctrl.analysis import analyze, paper_grid_analysis
    from shoulder_ctrl.motors import stage_study, study_settings
    from shoulder_ctrl.problem import load_problem
    from shoulder_ctrl.simulation import simulate_controllers
    from shoulder_ctrl.simulation.stage import realistic_sensors
    from shoulder_ctrl.timing import model_for, plan
    from shoulder_ctrl.tuning import tune_and_verify
    problem = load_problem(problem_path)
    problem.model.compile()
    res = {"problem": problem}
    if problem.motion is not None:
        res["analysis"] = (analyze(problem), paper_grid_analysis(problem))
    timing = plan(problem)
    res["plan"] = (timing, model_for(problem))
    traj = timing.trajectory if timing.success else None
    tuning = tune_and_verify(problem, trajectory=traj)
    res["tune"] = tuning
    res["simulate"] = simulate_controllers(problem, traj, tuning.gains(), extra_time=0.5,
                                           sensors=realistic_sensors(tuning))
    res["motors"] = stage_study(problem, study_settings(problem), traj)
    return res


def _accepted(func, **kw) -> dict:
    """The keyword arguments of ``kw`` that ``func`` takes (a baseline revision may take fewer)."""
    params = inspect.signature(func).parameters
    return {k: v for k, v in kw.items() if k in params}


def render(res: dict, out_dir: Path) -> list[Path]:
    """Every stage renderer of the main job into ``out_dir``; returns the files written."""
    from shoulder_ctrl.report.motors import selection_report
    from shoulder_ctrl.report.simulation import stage_report
    from shoulder_ctrl.report.timing import plan_report
    from shoulder_ctrl.report.tuning import tuning_report
    from shoulder_ctrl.report.analysis import analysis_section
    problem = res["problem"]
    reports = []
    if "analysis" in res:
        reports.append(analysis_section(res["analysis"][0], out_dir, res["analysis"][1]))
    # what the main job passes (the problem's limits, the tracking criterion), where this tree takes it
    plan_kw = _accepted(plan_report, actuators=problem.actuators)
    reports.append(plan_report(res["plan"][0], res["plan"][1], out_dir, **plan_kw))
    reports.append(tuning_report(res["tune"], out_dir))
    sim_kw = _accepted(stage_report, actuators=problem.actuators)
    if "verdicts" in inspect.signature(stage_report).parameters:
        from shoulder_ctrl.decision import tracking_verdicts
        sim_kw["verdicts"] = tracking_verdicts(problem, res["simulate"])
    reports.append(stage_report(res["simulate"], out_dir, **sim_kw))
    reports.append(selection_report(res["motors"], out_dir))
    wait = getattr(__import__("shoulder_ctrl.report.figures", fromlist=["x"]), "wait_figures", None)
    if wait is not None:          # the asynchronous renderer: every figure on disk before the clock stops
        wait()
    return [f for r in reports for f in r.files]


def measure(problem_path: str, repeat: int, keep: str | None = None) -> dict:
    """Build once, then render ``repeat`` times with and without figures; times in s."""
    from shoulder_ctrl.report.figures import figures_enabled
    t0 = time.perf_counter()
    res = build(problem_path)
    build_s = time.perf_counter() - t0
    out = {"build_s": build_s, "with_figures_s": [], "without_figures_s": [], "cpu_with_figures_s": []}
    for _ in range(repeat):
        for key, enabled in (("with_figures_s", True), ("without_figures_s", False)):
            d = Path(tempfile.mkdtemp(prefix="bench_fig_"))
            try:
                with figures_enabled(enabled):
                    t0, c0 = time.perf_counter(), time.process_time()
                    render(res, d)
                    out[key].append(time.perf_counter() - t0)
                    if enabled:
                        out["cpu_with_figures_s"].append(time.process_time() - c0)
                if enabled:
                    pngs = sorted(p.name for p in d.rglob("*.png"))
                    out["n_figures"] = len(pngs)
                    out["png_bytes"] = sum(p.stat().st_size for p in d.rglob("*.png"))
                    if keep:
                        shutil.copytree(d, keep, dirs_exist_ok=True)
            finally:
                shutil.rmtree(d, ignore_errors=True)
    shutdown = getattr(__import__("shoulder_ctrl.report.figures", fromlist=["x"]), "_shutdown", None)
    if shutdown is not None:      # the figure workers' CPU time, per render, once they have exited
        shutdown()
    out["worker_cpu_per_render_s"] = resource.getrusage(resource.RUSAGE_CHILDREN).ru_utime / repeat
    return out


def _clear_text_caches() -> None:
    """Empty matplotlib's mathtext parse cache (a figure worker parses each label once per job)."""
    try:
        from matplotlib.mathtext import MathTextParser
        MathTextParser._parse_cached.cache_clear()
    except (ImportError, AttributeError):
        pass


def render_once(res: dict, enabled: bool) -> dict:
    """One render into a fresh folder: wall clock and process CPU (s), figures and PNG bytes."""
    from shoulder_ctrl.report.figures import figures_enabled
    _clear_text_caches()
    d = Path(tempfile.mkdtemp(prefix="bench_fig_"))
    try:
        with figures_enabled(enabled):
            t0, c0 = time.perf_counter(), time.process_time()
            render(res, d)
            out = {"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0}
        pngs = list(d.rglob("*.png"))
        out.update(n_figures=len(pngs), png_bytes=sum(p.stat().st_size for p in pngs))
        return out
    finally:
        shutil.rmtree(d, ignore_errors=True)


def serve(problem_path: str) -> None:
    """Build once, print ``READY``, then per ``render`` line on stdin print ``RESULT {json}`` of one
    render with figures and one without (:func:`render_once`); stop at ``quit`` or end of input."""
    res = build(problem_path)
    print("READY", flush=True)
    for line in sys.stdin:
        if line.strip() != "render":
            break
        print("RESULT " + json.dumps({"with": render_once(res, True), "without": render_once(res, False)}),
              flush=True)


class Server:
    """A :func:`serve` child on the package in ``tree`` (figures drawn in its own process)."""

    def __init__(self, tree: Path, problem: str):
        env = dict(os.environ, PYTHONPATH=str(tree), MPLBACKEND="Agg", SHOULDER_CTRL_FIGURE_WORKERS="0")
        code = ("import sys; sys.path.insert(0, %r); sys.path.insert(0, %r); import bench_figures as b; "
                "b.serve(%r)" % (str(ROOT / "benchmarks"), str(tree), problem))
        self.tree = tree
        self.proc = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, env=env, text=True,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        self._expect("READY")

    def _expect(self, tag: str) -> str:
        for line in self.proc.stdout:
            if line.startswith(tag):
                return line[len(tag):].strip()
        raise RuntimeError(f"benchmark child in {self.tree} stopped (exit {self.proc.wait()})")

    def render(self) -> dict:
        self.proc.stdin.write("render\n")
        self.proc.stdin.flush()
        return json.loads(self._expect("RESULT"))

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.stdin.close()
            self.proc.wait()


def interleaved(trees: dict, problem: str, repeat: int) -> dict:
    """``repeat`` renders of each tree (name -> package folder), alternating ABBA; per tree the list
    of :func:`serve` results."""
    servers = {}
    try:
        for name, tree in trees.items():
            servers[name] = Server(tree, problem)
        names = list(servers)
        out = {n: [] for n in names}
        for r in range(repeat):
            for n in (names if r % 2 == 0 else names[::-1]):
                out[n].append(servers[n].render())
        return out
    finally:
        for srv in servers.values():
            srv.close()


def child(tree: Path, problem: str, repeat: int, keep: str | None, workers: int | None = None) -> dict:
    """:func:`measure` in a child process on the package in ``tree`` (``workers``: figure processes)."""
    env = dict(os.environ, PYTHONPATH=str(tree), MPLBACKEND="Agg")
    if workers is not None:
        env["SHOULDER_CTRL_FIGURE_WORKERS"] = str(workers)
    code = ("import json, sys; sys.path.insert(0, %r); sys.path.insert(0, %r); import bench_figures as b; "
            "print('RESULT ' + json.dumps(b.measure(%r, %d, %r)))"
            % (str(ROOT / "benchmarks"), str(tree), problem, repeat, keep))
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True)
    line = [x for x in p.stdout.splitlines() if x.startswith("RESULT ")]
    if p.returncode or not line:
        raise RuntimeError(f"benchmark child in {tree} failed:\n{p.stderr[-3000:]}")
    return json.loads(line[-1][len("RESULT "):])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("problem", nargs="?", default="problems/zhang2015_shoulder.toml")
    ap.add_argument("--baseline", default="HEAD", help="git revision of the baseline ('' to skip it)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--keep", default=None, help="copy the rendered folder (this tree) there")
    ap.add_argument("--no-workers", action="store_true", help="skip the 2-worker wall-clock row")
    args = ap.parse_args()
    rows = {}
    trees = {}
    tmp = Path(tempfile.mkdtemp(prefix="bench_fig_base_"))
    try:
        if args.baseline:
            arch = subprocess.run(["git", "archive", args.baseline], cwd=ROOT, capture_output=True, check=True)
            subprocess.run(["tar", "-x", "-C", str(tmp)], input=arch.stdout, check=True)
            trees[f"baseline ({args.baseline})"] = tmp
        trees["this tree, in-process"] = ROOT
        cpu = interleaved(trees, args.problem, args.repeat)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"Process CPU of rendering every stage of the main job on {args.problem} (s): median of "
          f"{args.repeat} renders per tree, the trees alternating (ABBA), mathtext cache emptied per render")
    print(f"  {'code':26s} {'figures':>8s} {'PNG MB':>7s} {'CPU with':>9s} {'without':>8s} {'figures CPU':>12s} "
          f"{'change':>8s}   figures CPU per render")
    base_fig = None
    for name, runs in cpu.items():
        w = statistics.median(r["with"]["cpu_s"] for r in runs)
        wo = statistics.median(r["without"]["cpu_s"] for r in runs)
        figs = [r["with"]["cpu_s"] - r["without"]["cpu_s"] for r in runs]
        f = statistics.median(figs)
        base_fig = f if base_fig is None else base_fig
        print(f"  {name:26s} {runs[0]['with']['n_figures']:8d} {runs[0]['with']['png_bytes'] / 1e6:7.2f} "
              f"{w:9.2f} {wo:8.2f} {f:12.2f} "
              f"{100 * (f / base_fig - 1):+7.0f}%   " + " ".join(f"{x:.2f}" for x in figs))
    if args.no_workers:
        return
    rows["this tree, in-process"] = child(ROOT, args.problem, args.repeat, None, workers=0)
    rows["this tree, 2 workers"] = child(ROOT, args.problem, args.repeat, args.keep, workers=2)
    print(f"Rendering every stage of the main job on {args.problem}: median of {args.repeat} "
          f"(s, wall clock; {os.cpu_count()} cores); the stage results built once per tree")
    print("  'without': CSV / JSON / Markdown only (the baseline still builds its figures' artists there);"
          " 'speed-up': of 'with figures' against the first row; 'CPU': the renderer's process plus its"
          " figure workers, per render (the wall clock is inflated by other work on a shared machine)")
    print(f"  {'code':26s} {'figures':>8s} {'with figures':>13s} {'without':>9s} {'difference':>11s} "
          f"{'CPU':>6s} {'PNG MB':>7s} {'build':>7s} {'speed-up':>9s}")
    base = None
    for name, r in rows.items():
        w, wo = statistics.median(r["with_figures_s"]), statistics.median(r["without_figures_s"])
        base = w if base is None else base
        cpu = statistics.median(r["cpu_with_figures_s"]) + r["worker_cpu_per_render_s"]
        print(f"  {name:26s} {r['n_figures']:8d} {w:13.2f} {wo:9.2f} {w - wo:11.2f} {cpu:6.2f} "
              f"{r['png_bytes'] / 1e6:7.2f} "
              f"{r['build_s']:7.1f} {base / w:8.1f}x")


if __name__ == "__main__":
    main()

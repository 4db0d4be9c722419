"""Benchmark of the main job: ``shoulder-ctrl run problems/zhang2015_shoulder.toml``, warm and cold cache.

Target (issue 13): <= 6 s warm, <= 15 s cold (with figures). Each case runs the command line in a
child process, with and without ``--no-figures``, on a warm cache (the user's, warmed by one
untimed run first) and on a cold one (``SHOULDER_CTRL_CACHE`` pointed at a fresh temporary
folder each run). The baseline is the package at git revision ``--baseline`` (default ``daf9704``,
the tree before this work) exported with ``git archive`` into a temporary folder and run the same
way with ``PYTHONPATH`` pointing at it, interleaved with the current tree's runs so both see the
same load. Each tree's package is byte-compiled first (:func:`compile_tree`). Prints medians of the wall time, of the child's CPU time (user + system) and of each
stage's time as the run prints it on stderr (``[i/5] stage: status in X s``). Run:

    python benchmarks/bench_run.py [--repeats 3] [--cold-repeats 1] [--baseline REF | --baseline-tree DIR | --no-baseline]
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import shutil
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PROBLEM = ROOT / "problems" / "zhang2015_shoulder.toml"
STAGE_LINE = re.compile(r"^\[(\d+)/\d+\] ([\w-]+): \w+ in ([0-9.]+) s")


def export_tree(ref: str, dest: Path) -> Path:
    """``git archive ref`` unpacked into ``dest``; returns ``dest``."""
    data = subprocess.run(["git", "-C", str(ROOT), "archive", ref], check=True, capture_output=True).stdout
    archive = dest / "tree.tar"
    archive.write_bytes(data)
    with tarfile.open(archive) as tar:
        tar.extractall(dest, filter="data")
    archive.unlink()
    return dest


def compile_tree(tree: Path) -> None:
    """Byte-compile ``tree``'s package (``__pycache__``, git-ignored), as ``pip install .`` does for an
    installed one: with ``PYTHONDONTWRITEBYTECODE`` set (this machine's environment) every run would
    otherwise compile the package's ~32,000 lines again (0.45 s a run, measured), which an installed
    ``shoulder-ctrl`` never does."""
    import compileall
    compileall.compile_dir(str(tree / "shoulder_ctrl"), quiet=1)


def run_once(tree: Path, figures: bool, cache: Path | None, out: Path) -> dict:
    """One ``run`` in a child process: wall s, CPU s (user + system of the child) and stage times."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    if cache is not None:
        env["SHOULDER_CTRL_CACHE"] = str(cache)
    argv = [sys.executable, "-m", "shoulder_ctrl.cli", "run", str(PROBLEM), "--out", str(out)]
    if not figures:
        argv.append("--no-figures")
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(argv, env=env, cwd=tree, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode not in (0, 1):          # 1: the run's verdict is "fail" (a result, not an error)
        raise RuntimeError(f"run failed in {tree} (exit {proc.returncode}): {proc.stderr[-2000:]}")
    stages = {m.group(2): float(m.group(3)) for m in map(STAGE_LINE.match, proc.stderr.splitlines()) if m}
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"wall": wall, "cpu": cpu, "stages": stages, "loop": closed_loop_seconds(out)}


def closed_loop_seconds(out: Path) -> float:
    """The selection's closed loop (issue 20 item 4) as the run measured it (summary.json's
    select-motors.closed_loop.elapsed_s), NaN when it did not run (an older tree, or switched off)."""
    import json
    try:
        loop = json.loads((out / "summary.json").read_text()).get("select-motors", {}).get("closed_loop")
    except (OSError, ValueError):
        return float("nan")
    return float(loop["elapsed_s"]) if loop else float("nan")


def median_of(runs: list[dict]) -> dict:
    """Medians of wall, CPU and each stage over ``runs``."""
    names = list(runs[0]["stages"])
    return {"wall": statistics.median(r["wall"] for r in runs), "cpu": statistics.median(r["cpu"] for r in runs),
            "stages": {n: statistics.median(r["stages"].get(n, float("nan")) for r in runs) for n in names},
            "loop": statistics.median(r.get("loop", float("nan")) for r in runs), "n": len(runs)}


def fmt(m: dict) -> str:
    stages = "  ".join(f"{n} {v:.1f}" for n, v in m["stages"].items())
    return f"{m['wall']:6.1f} s wall, {m['cpu']:6.1f} s CPU (n={m['n']})  [{stages}]  closed loop {m['loop']:.1f} s"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="warm runs per case (median)")
    ap.add_argument("--cold-repeats", type=int, default=1, help="cold runs per case (median)")
    ap.add_argument("--baseline", default="daf9704", help="git revision of the baseline")
    ap.add_argument("--no-baseline", action="store_true", help="measure the current tree only")
    ap.add_argument("--baseline-tree", type=Path, default=None,
                    help="a folder holding the baseline's shoulder_ctrl/ and problems/ instead of --baseline "
                         "(e.g. this tree with some files as they were)")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench_run_"))
    try:
        trees = {"now": ROOT}
        if args.baseline_tree is not None:
            trees[f"baseline {args.baseline_tree.name}"] = args.baseline_tree.resolve()
        elif not args.no_baseline:
            trees[f"baseline {args.baseline}"] = export_tree(args.baseline, Path(tempfile.mkdtemp(dir=work)))
        for tree in trees.values():                   # byte-compiled as `pip install .` leaves the package
            compile_tree(tree)
        out = work / "out"
        print(f"load average at start: {os.getloadavg()[0]:.2f}", flush=True)
        for tree in trees.values():                   # warm the user's cache for each tree (untimed)
            run_once(tree, False, None, out)
        results: dict[tuple, list] = {}
        for cache_kind, repeats in (("warm", args.repeats), ("cold", args.cold_repeats)):
            for _ in range(repeats):
                for figures in (True, False):
                    for label, tree in trees.items():   # interleaved: both trees see the same load
                        cache = Path(tempfile.mkdtemp(dir=work)) if cache_kind == "cold" else None
                        r = run_once(tree, figures, cache, out)
                        results.setdefault((cache_kind, figures, label), []).append(r)
                        print(f"  {cache_kind} {'figures' if figures else '--no-figures':13s} {label:18s} "
                              f"{r['wall']:6.1f} s wall {r['cpu']:6.1f} s CPU", flush=True)
                        if cache is not None:
                            shutil.rmtree(cache, ignore_errors=True)
        print(f"load average at end: {os.getloadavg()[0]:.2f}")
        print("\nshoulder-ctrl run problems/zhang2015_shoulder.toml (target: <= 6 s warm, <= 15 s cold, with figures)")
        for (cache_kind, figures, label), runs in results.items():
            print(f"{cache_kind:4s} {'figures' if figures else '--no-figures':13s} {label:18s} {fmt(median_of(runs))}")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()

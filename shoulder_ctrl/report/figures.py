"""Matplotlib figures: a fixed-layout figure factory, envelope decimation, and a renderer that
draws figures from pure data in worker processes.

This module (and the other modules of :mod:`shoulder_ctrl.report`) is the only place in the
package that imports matplotlib.

Rendering cost (issue 13): a figure is laid out once with fixed margins in inches
(:func:`new_figure`, no constrained layout, which re-measures every tick label several times), its
long series are cut to a min / max envelope of about :data:`MAX_POINTS` points (:func:`decimate`:
peaks are kept, the figure cannot show more), and it is drawn by
:func:`render_figure` from a module-level function of pure data (numpy arrays, numbers, strings),
which runs in a small process pool (forked, :data:`WORKERS` processes) while the caller goes on;
:func:`wait_figures` joins them (every stage renderer does before it returns its files).
"""

from __future__ import annotations

import atexit
import os
import sys
from concurrent.futures import Future, ProcessPoolExecutor
from contextlib import contextmanager
from contextvars import ContextVar
from pathlib import Path
from typing import Callable

import numpy as np

from .writers import _atomic_write

#: whether :func:`save_figure` writes PNG files (``shoulder-ctrl run --no-figures`` turns it off)
_FIGURES: ContextVar[bool] = ContextVar("shoulder_ctrl_figures", default=True)

#: PNG resolution, dots per inch (an 8-inch figure is 800 pixels wide)
DPI = 100
#: zlib level of the PNG files (1: about a third of the encoding time of the default 6, files ~1.3x larger)
PNG_COMPRESSION = 1
#: points per line a figure keeps (:func:`decimate`): a min and a max per pixel column and more
MAX_POINTS = 2000
#: worker processes of :func:`render_figure` (``SHOULDER_CTRL_FIGURE_WORKERS``; 0 draws in the caller)
#: default 0: forking a process that runs BLAS, CasADi and Dask threads can deadlock the child, and two
#: workers were no faster than one process under load (benchmarks/bench_figures.py); opt in with the variable
def _workers_from_env() -> int:
    """``SHOULDER_CTRL_FIGURE_WORKERS`` as a count; an unusable value draws in the caller, with one warning."""
    raw = os.environ.get("SHOULDER_CTRL_FIGURE_WORKERS", "0").strip() or "0"
    try:
        n = int(raw)
    except ValueError:
        n = -1
    if not 0 <= n <= 64:
        import warnings
        warnings.warn(f"SHOULDER_CTRL_FIGURE_WORKERS = {raw!r}: must be an integer in [0, 64]; "
                      "drawing figures in this process", RuntimeWarning, stacklevel=2)
        return 0
    return n


WORKERS = _workers_from_env()

_POOL: ProcessPoolExecutor | None = None
_POOL_PID: int | None = None
_PENDING: list[Future] = []


@contextmanager
def figures_enabled(enabled: bool):
    """Within the block, :func:`save_figure` writes PNGs only if ``enabled`` (studies skip the drawing)."""
    token = _FIGURES.set(bool(enabled))
    try:
        yield
    finally:
        _FIGURES.reset(token)


def figures_on() -> bool:
    """Whether figures are drawn in the current context (see :func:`figures_enabled`)."""
    return _FIGURES.get()


def _pyplot():
    import matplotlib
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    return plt


def save_figure(fig, path: Path) -> Path:
    """Save a matplotlib figure as PNG (:data:`DPI`), atomically, and close it (only close it when
    figures are off). Returns ``path``."""
    plt = _pyplot()
    if not _FIGURES.get():
        plt.close(fig)
        return Path(path)
    try:
        return _atomic_write(path, lambda p: fig.savefig(p, format="png", dpi=DPI,
                                                         pil_kwargs={"compress_level": PNG_COMPRESSION}))
    finally:
        plt.close(fig)


def new_figure(nrows: int = 1, ncols: int = 1, *, figsize=None, left: float = 0.8, right: float = 0.2,
               bottom: float = 0.55, top: float = 0.4, hspace: float | None = None, wspace: float = 0.75, **kw):
    """A matplotlib figure of ``nrows x ncols`` axes (shape (nrows, ncols)) on the Agg backend, with a
    fixed layout.

    Parameters
    ----------
    nrows, ncols : int
    figsize : (float, float), optional
        Inches; default 8 wide, 2.6 per row + 0.6.
    left, right, bottom, top : float
        Margins, inches (room for tick labels, axis labels and the title).
    hspace, wspace : float
        Gaps between rows / columns, inches (room for a title and x label / a y label); ``hspace``
        defaults to 0.35 with ``sharex`` (no inner x labels), else 0.8.
    **kw
        Passed to ``plt.subplots`` (e.g. ``sharex``).
    """
    plt = _pyplot()
    w, h = figsize or (8, 2.6 * nrows + 0.6)
    kw.pop("layout", None)
    # a fixed title height: matplotlib's automatic one measures the top tick labels at every draw
    with plt.rc_context({"axes.titley": 1.0, "axes.titlepad": 5.0}):
        fig, ax = plt.subplots(nrows, ncols, squeeze=False, figsize=(w, h), **kw)
    hspace = (0.35 if kw.get("sharex") else 0.8) if hspace is None else hspace
    cell_h = max((h - bottom - top - hspace * (nrows - 1)) / nrows, 0.1)
    cell_w = max((w - left - right - wspace * (ncols - 1)) / ncols, 0.1)
    fig.subplots_adjust(left=left / w, right=1 - right / w, bottom=bottom / h, top=1 - top / h,
                        hspace=hspace / cell_h, wspace=wspace / cell_w)
    return fig, ax


def decimate(x, *ys, n: int = MAX_POINTS):
    """Cut series to a min / max envelope of about ``n`` points, keeping every peak.

    Parameters
    ----------
    x : array_like, shape (N,)
        Abscissa (e.g. time, s), increasing.
    *ys : array_like, shape (N,) or (N, K)
        Ordinates on the same abscissa.
    n : int
        Points per series (about): ``n // 2`` buckets, each giving its minimum and its maximum.

    Returns
    -------
    tuple of ndarray
        ``(x, y1, ...)`` at the union of every series' (and column's) bucket minima and maxima, in
        order; unchanged when ``N <= n``. With many series pass them one at a time
        (:func:`decimate_columns`) to keep each near ``n`` points.
    """
    x = np.asarray(x, float)
    ys = [np.asarray(y, float) for y in ys]
    N = len(x)
    if N <= n or n < 4:
        return (x, *ys)
    edges = np.linspace(0, N, n // 2 + 1).astype(int)
    cols = [y.reshape(N, -1)[:, k] for y in ys for k in range(y.reshape(N, -1).shape[1])] or [x]
    idx = np.unique(np.concatenate([_envelope_indices(c, edges) for c in cols]))
    return (x[idx], *(y[idx] for y in ys))


def _envelope_indices(y: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Indices of each bucket's minimum and maximum of ``y`` (shape (N,)), in increasing order,
    the first and last sample included."""
    N = len(y)
    buckets = len(edges) - 1
    width = int(np.ceil(N / buckets))
    pad = buckets * width - N
    bad = ~np.isfinite(y)
    lo_src = np.where(bad, np.inf, y)
    hi_src = np.where(bad, -np.inf, y)
    # equal-width buckets on a padded copy (the padding never wins a min or a max)
    lo = np.concatenate([lo_src, np.full(pad, np.inf)]).reshape(buckets, width)
    hi = np.concatenate([hi_src, np.full(pad, -np.inf)]).reshape(buckets, width)
    base = np.arange(buckets) * width
    imin = base + np.argmin(lo, axis=1)
    imax = base + np.argmax(hi, axis=1)
    idx = np.unique(np.concatenate([[0, N - 1], imin, imax, np.flatnonzero(bad)]))
    return idx[idx < N]


def decimate_columns(x, y, n: int = MAX_POINTS) -> list[tuple[np.ndarray, np.ndarray]]:
    """:func:`decimate` each column of ``y`` (shape (N, K)) against ``x`` (shape (N,)): K pairs (x_k, y_k)."""
    y = np.asarray(y, float).reshape(len(x), -1)
    return [decimate(x, y[:, k], n=n) for k in range(y.shape[1])]


def _draw_and_save(draw: Callable, data, path: str) -> str:
    """Worker side: ``draw(data) -> Figure``, saved as PNG at ``path``."""
    return str(save_figure(draw(data), Path(path)))


def _pool() -> ProcessPoolExecutor | None:
    global _POOL, _POOL_PID
    if WORKERS <= 0 or sys.platform == "win32":
        return None
    if _POOL is None or _POOL_PID != os.getpid():
        import multiprocessing as mp
        _pyplot()      # imported once here, inherited by the forked workers
        try:
            ctx = mp.get_context("fork")
        except ValueError:
            return None
        _POOL, _POOL_PID = ProcessPoolExecutor(WORKERS, mp_context=ctx), os.getpid()
        atexit.register(_shutdown)
    return _POOL


def _shutdown():
    global _POOL
    if _POOL is not None and _POOL_PID == os.getpid():
        _POOL.shutdown(wait=True, cancel_futures=False)
    _POOL = None


def render_figure(draw: Callable, data, path: Path) -> Path:
    """Draw ``draw(data)`` (a module-level function of pure, picklable data returning a Figure) into
    the PNG ``path``; nothing when figures are off (:func:`figures_enabled`).

    In a worker process when :data:`WORKERS` > 0 (returns at once; :func:`wait_figures` joins),
    otherwise in the caller. Returns ``path``.
    """
    path = Path(path)
    if not _FIGURES.get():
        return path
    pool = _pool()
    if pool is None:
        save_figure(draw(data), path)
        return path
    try:
        _PENDING.append(pool.submit(_draw_and_save, draw, data, str(path)))
    except RuntimeError:          # a broken or shut-down pool: draw here
        save_figure(draw(data), path)
    return path


def wait_figures() -> None:
    """Wait until every figure submitted by :func:`render_figure` is on disk; re-raise a drawing error."""
    global _POOL
    errors = []
    while _PENDING:
        fut = _PENDING.pop(0)
        try:
            fut.result()
        except Exception as exc:      # every figure is waited for before the first error is raised
            errors.append(exc)
    if errors:
        if any(type(e).__name__ == "BrokenProcessPool" for e in errors):
            _POOL = None
        raise errors[0]

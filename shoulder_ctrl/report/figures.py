"""Matplotlib figures: a fixed-layout figure factory, envelope decimation, and a renderer that
draws figures from pure data in a worker process while the computation goes on.

This module (and the other modules of :mod:`shoulder_ctrl.report`) is the only place in the
package that imports matplotlib.

Rendering cost (issue 13): a figure is laid out once with fixed margins in inches
(:func:`new_figure`, no constrained layout, which re-measures every tick label several times), its
long series are cut to a min / max envelope of about :data:`MAX_POINTS` points (:func:`decimate`:
peaks are kept, the figure cannot show more), and it is drawn by :func:`render_figure` from a
module-level function of pure data (numpy arrays, numbers, strings). Inside
:func:`background_figures` (the main job, ``shoulder-ctrl run``) those drawings go to
:data:`WORKERS` worker processes (started with ``spawn``: a fresh interpreter, so no thread of
the caller's BLAS or CasADi is inherited), which draw one stage's figures while the caller
computes the next stage; the block's end waits for every file. Elsewhere figures are drawn in
the caller, and :func:`wait_figures` is a no-op.

Drawing cost (issue 20): a figure of :func:`new_figure` applies the report's tick choices when it
is drawn (:func:`report_ticks`): a linear axis still on matplotlib's default locator gets at most
one major tick per :data:`TICK_SPACING_IN` and builds no Tick for a value outside its view (each
Tick is five artists, 0.5-1 ms of CPU); a log axis labels its ticks in plain text
(``10⁻³``, ``2×10¹``: Unicode superscripts) instead of mathtext, which parses every label with
pyparsing. A figure is drawn with the garbage collector paused (:func:`draw_figure`) and its PNG
written with unfiltered rows (:func:`_write_png`, the pixels ``savefig`` writes).
"""

from __future__ import annotations

import atexit
import os
import sys
from concurrent.futures import Future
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
#: zlib level of the PNG files (1: about a third of the encoding time of the default 6, files ~1.3x larger);
#: the rows are stored unfiltered (:func:`_write_png`)
PNG_COMPRESSION = 1
#: points per line a figure keeps (:func:`decimate`): a min and a max per pixel column and more
MAX_POINTS = 2000
#: the least distance between two major ticks of a linear axis, inches, along x and along y (x tick
#: labels are wider than tall). matplotlib's default packs up to 10 ticks, one per 3 (x) / 2 (y) tick
#: label heights (0.42 / 0.28 in at 10 pt); each Tick costs 0.5-1 ms of CPU to build and draw
TICK_SPACING_IN = {"x": 0.5, "y": 0.4}
#: worker processes of :func:`background_figures` (``SHOULDER_CTRL_FIGURE_WORKERS``, default 1;
#: 0 draws in the caller). One worker uses the second core of a two-core machine while the caller
#: computes; more compete with the computation for the cores (benchmarks/bench_run.py)
#: the most figure workers: each is a Python process with matplotlib (~130 MB); 64 made 65 processes
#: and 8.2 GB (issue 19)
MAX_WORKERS = 4


def _workers_from_env() -> int:
    """``SHOULDER_CTRL_FIGURE_WORKERS`` as a count, at most :data:`MAX_WORKERS`; an unusable value draws in
    the caller, a larger one is capped, each with one warning naming the variable."""
    import warnings
    raw = os.environ.get("SHOULDER_CTRL_FIGURE_WORKERS", "1").strip() or "1"
    try:
        n = int(raw)
    except ValueError:
        n = -1
    if n > MAX_WORKERS and len(raw) <= 20:
        warnings.warn(f"SHOULDER_CTRL_FIGURE_WORKERS = {raw!r}: must be an integer in [0, {MAX_WORKERS}] (each "
                      f"worker is a process); using {MAX_WORKERS}", RuntimeWarning, stacklevel=2)
        return MAX_WORKERS
    if not 0 <= n <= MAX_WORKERS:
        warnings.warn(f"SHOULDER_CTRL_FIGURE_WORKERS = {raw[:40]!r}: must be an integer in [0, {MAX_WORKERS}]; "
                      "drawing figures in this process", RuntimeWarning, stacklevel=2)
        return 0
    return n


WORKERS = _workers_from_env()

_POOL = None
_POOL_PID: int | None = None
#: figures submitted to the pool and not yet joined: (future, draw, data, path)
_PENDING: list[tuple[Future, Callable, object, Path]] = []
#: whether render_figure may hand drawings to the pool (inside background_figures)
_BACKGROUND: ContextVar[bool] = ContextVar("shoulder_ctrl_background_figures", default=False)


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
        rgba = _render(fig)
        return _atomic_write(path, lambda p: _write_png(p, rgba, DPI))
    finally:
        plt.close(fig)


def _render(fig) -> np.ndarray:
    """The figure drawn by Agg at :data:`DPI`, as ``fig.savefig(format="png", dpi=DPI)`` draws it with
    matplotlib's default savefig settings: RGBA pixels, shape (height, width, 4), uint8."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)
    fig.set_dpi(DPI)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())


def _write_png(path: Path, rgba: np.ndarray, dpi: float) -> None:
    """Write RGBA pixels (shape (height, width, 4), uint8) as a PNG file at ``dpi`` (pHYs) with
    matplotlib's Software text, every row unfiltered (filter type 0) and deflated at
    :data:`PNG_COMPRESSION`. Pillow, which ``savefig`` uses, picks a filter per row by trying all five:
    that took two thirds of its encoding time, for files only ~7 % smaller on these figures."""
    import struct
    import zlib

    import matplotlib

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))

    h, w, _ = rgba.shape
    rows = np.empty((h, 4 * w + 1), np.uint8)
    rows[:, 0] = 0                                   # filter type None
    rows[:, 1:] = rgba.reshape(h, 4 * w)
    ppm = int(dpi / 0.0254 + 0.5)                     # pixels per metre, as Pillow rounds them
    software = f"Matplotlib version{matplotlib.__version__}, https://matplotlib.org/"
    with open(path, "wb") as fh:
        fh.write(b"\x89PNG\r\n\x1a\n"
                 + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 6, 0, 0, 0))   # 8-bit RGBA
                 + chunk(b"tEXt", b"Software\0" + software.encode("latin-1"))
                 + chunk(b"pHYs", struct.pack(">IIB", ppm, ppm, 1))
                 + chunk(b"IDAT", zlib.compress(rows, PNG_COMPRESSION))
                 + chunk(b"IEND", b""))


@contextmanager
def _collector_paused():
    """Python's cyclic garbage collector off within the block (back on after, if it was on): a
    figure allocates ~10^5 tracked objects that live until it is closed, and the collector's
    automatic passes over them and over every imported module's objects took ~10 % of the drawing
    CPU (issue 20); the figure's garbage is collected in one pass once the block is left."""
    import gc
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


def draw_figure(draw: Callable, data, path: Path) -> Path:
    """``save_figure(draw(data), path)`` with the garbage collector paused (:func:`_collector_paused`):
    how every figure of :func:`render_figure` is drawn, here or in a worker. Returns ``path``."""
    with _collector_paused():
        return save_figure(draw(data), Path(path))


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
        fig, ax = plt.subplots(nrows, ncols, squeeze=False, figsize=(w, h), FigureClass=_figure_class(), **kw)
    hspace = (0.35 if kw.get("sharex") else 0.8) if hspace is None else hspace
    cell_h = max((h - bottom - top - hspace * (nrows - 1)) / nrows, 0.1)
    cell_w = max((w - left - right - wspace * (ncols - 1)) / ncols, 0.1)
    fig.subplots_adjust(left=left / w, right=1 - right / w, bottom=bottom / h, top=1 - top / h,
                        hspace=hspace / cell_h, wspace=wspace / cell_w)
    return fig, ax


_FIGURE_CLASS = None


def _figure_class():
    """The Figure class of :func:`new_figure`: a matplotlib Figure that applies :func:`report_ticks`
    whenever it is drawn (saved, or measured by a test), after the drawing function has set its
    axes' scales, limits and locators."""
    global _FIGURE_CLASS
    if _FIGURE_CLASS is None:
        from matplotlib.figure import Figure

        class ReportFigure(Figure):
            def draw(self, renderer):
                report_ticks(self)
                return super().draw(renderer)

        ReportFigure.__qualname__ = "ReportFigure"      # picklable by name (module __getattr__)
        _FIGURE_CLASS = ReportFigure
    return _FIGURE_CLASS


def report_ticks(fig) -> None:
    """The report's tick choices on every 2-D axes of ``fig`` (colorbars aside), where the figure
    kept matplotlib's defaults: a linear axis on the default ``AutoLocator`` gets a
    :class:`SparseLocator`; a log axis' ``LogFormatterSciNotation`` (major and minor) becomes a
    :class:`PlainLogFormatter` with the same settings. Idempotent; a figure's own locator or
    formatter is kept."""
    from matplotlib.ticker import AutoLocator, LogFormatterSciNotation
    _build_tickers()
    for ax in fig.axes:
        if ax.name != "rectilinear" or ax.get_label() == "<colorbar>":
            continue
        for axis in (ax.xaxis, ax.yaxis):
            scale = axis.get_scale()
            if scale == "linear" and type(axis.get_major_locator()) is AutoLocator:
                axis.set_major_locator(SparseLocator(TICK_SPACING_IN[axis.axis_name]))
            elif scale == "log":
                base = axis.get_transform().base
                for get, put in ((axis.get_major_formatter, axis.set_major_formatter),
                                 (axis.get_minor_formatter, axis.set_minor_formatter)):
                    f = get()
                    if type(f) is LogFormatterSciNotation:
                        put(PlainLogFormatter(base, labelOnlyBase=f.labelOnlyBase,
                                              minor_thresholds=f.minor_thresholds))


def __getattr__(name):
    # ReportFigure, SparseLocator and PlainLogFormatter subclass matplotlib classes: built on first
    # access (also by pickle, which finds a class by module and name)
    if name == "ReportFigure":
        return _figure_class()
    if name in ("SparseLocator", "PlainLogFormatter"):
        _build_tickers()
        return globals()[name]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


#: superscript digits and minus (DejaVu Sans has them all)
_SUPERSCRIPT = str.maketrans("-0123456789", "\u207b\u2070\u00b9\u00b2\u00b3\u2074\u2075\u2076\u2077\u2078\u2079")


def plain_log_label(label: str) -> str:
    """A mathtext label of matplotlib's log formatter as plain text: ``$\\mathdefault{10^{-3}}$`` ->
    ``10⁻³``, ``$\\mathdefault{2\\times10^{1}}$`` -> ``2×10¹``, ``$\\mathdefault{1}$`` -> ``1``; any
    other string unchanged."""
    import re
    m = re.fullmatch(r"\$\\mathdefault\{(.*)\}\$", label)
    if m is None:
        return label
    body = m.group(1).replace("\\times", "\u00d7")
    return re.sub(r"\^\{(-?\d+)\}", lambda e: e.group(1).translate(_SUPERSCRIPT), body)


def _build_tickers() -> None:
    """Define :class:`SparseLocator` and :class:`PlainLogFormatter` (once): they subclass matplotlib's
    tickers, and this module does not import matplotlib until a figure is drawn."""
    if "SparseLocator" in globals():
        return
    import matplotlib.ticker as ticker

    class SparseLocator(ticker.MaxNLocator):
        """matplotlib's ``AutoLocator`` (steps 1, 2, 2.5, 5, 10) with at most one major tick per
        ``spacing_in`` inches of the axis (at most 9 intervals, at least 2), returning only the
        ticks inside the view: matplotlib builds a Tick for every value a locator returns, drawn or
        not."""

        def __init__(self, spacing_in: float):
            super().__init__(nbins=9, steps=[1, 2, 2.5, 5, 10])
            self.spacing_in = float(spacing_in)

        def __call__(self):
            vmin, vmax = self.axis.get_view_interval()
            ax = self.axis.axes
            length = (ax.bbox.width if self.axis.axis_name == "x" else ax.bbox.height) / ax.figure.dpi
            self.set_params(nbins=int(min(max(length // self.spacing_in, 2), 9)))
            locs = self.tick_values(vmin, vmax)
            lo, hi = min(vmin, vmax), max(vmin, vmax)
            tol = 1e-9 * (hi - lo)
            return locs[(locs >= lo - tol) & (locs <= hi + tol)]

    class PlainLogFormatter(ticker.LogFormatterSciNotation):
        """matplotlib's log tick labels (the same ticks labelled, the same numbers) in plain text
        (:func:`plain_log_label`): no mathtext parse, which costs several ms per distinct label."""

        def __call__(self, x, pos=None):
            return plain_log_label(super().__call__(x, pos))

    for cls in (SparseLocator, PlainLogFormatter):
        cls.__qualname__ = cls.__name__                 # picklable by name
    globals().update(SparseLocator=SparseLocator, PlainLogFormatter=PlainLogFormatter)


def legend_outside(ax, side: str = "right", *, gap: float = 0.08, **kw):
    """A legend beside the axes, never over its data (issue 19): ``side="right"``, its top left
    corner ``gap`` inches right of the axes' top right corner; ``side="below"``, centred under the
    axes, its top ``gap`` inches below the axes' bottom edge (pass a gap that clears the tick
    labels and the x label, about 0.5 in). The figure's margins must leave the room
    (:func:`new_figure`'s ``right`` / ``bottom`` / ``wspace`` / ``hspace``). ``**kw`` go to
    ``ax.legend`` (fontsize, ncol, title, handles). Returns the Legend."""
    from matplotlib.transforms import offset_copy
    if side == "right":
        tr = offset_copy(ax.transAxes, ax.figure, x=gap, y=0.0, units="inches")
        return ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), bbox_transform=tr, borderaxespad=0.0, **kw)
    if side == "below":
        tr = offset_copy(ax.transAxes, ax.figure, x=0.0, y=-gap, units="inches")
        return ax.legend(loc="upper center", bbox_to_anchor=(0.5, 0.0), bbox_transform=tr, borderaxespad=0.0, **kw)
    raise ValueError(f"side = {side!r}: must be 'right' or 'below'")


def wrap_text(text: str, width_in: float, fontsize: float) -> str:
    """``text`` broken at spaces into lines that fit ``width_in`` inches at ``fontsize`` points (a
    character of DejaVu Sans averages under 0.6 em; a title that fits is not cut at the canvas)."""
    import textwrap
    chars = max(int(width_in * 72.0 / (0.6 * fontsize)), 10)
    return textwrap.fill(text, chars, break_long_words=False, break_on_hyphens=False)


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


def _warm_worker() -> None:
    """Worker initialiser: import matplotlib (Agg) and every stage renderer before the first figure."""
    _pyplot()
    import importlib
    for name in ("analysis", "timing", "tuning", "simulation", "motors"):
        importlib.import_module(f"{__package__}.{name}")


def _pool():
    """The :class:`~shoulder_ctrl.report.worker.FigurePool` of this process (started on first use), or
    None when figures are drawn in the caller (:data:`WORKERS` = 0)."""
    global _POOL, _POOL_PID
    if WORKERS <= 0:
        return None
    if _POOL is None or _POOL_PID != os.getpid():
        from .worker import FigurePool
        try:
            _POOL = FigurePool(WORKERS)
        except OSError:            # no process can be started here: draw in the caller
            return None
        _POOL_PID = os.getpid()
        atexit.register(_shutdown)
    return _POOL


def _shutdown(cancel: bool = False):
    """Stop the pool: after its queue is drawn, or (``cancel``) at once, killing a drawing in progress."""
    global _POOL
    pool, _POOL = _POOL, None
    if pool is not None and _POOL_PID == os.getpid():
        pool.close(cancel=cancel)


@contextmanager
def background_figures():
    """Within the block, :func:`render_figure` hands drawings to the worker processes and returns at
    once; :func:`wait_figures` inside the block does not wait. Leaving the block normally waits
    until every figure is on disk (re-raising a drawing error); leaving it by an exception (or
    Ctrl-C) drops the queued drawings and stops the workers, so no file appears afterwards.
    Without figures (:func:`figures_enabled`) or workers it changes nothing."""
    if not _FIGURES.get() or _pool() is None:
        yield
        return
    token = _BACKGROUND.set(True)
    try:
        yield
    except BaseException:
        _BACKGROUND.reset(token)
        _PENDING.clear()
        _shutdown(cancel=True)
        raise
    _BACKGROUND.reset(token)
    _join()


def render_figure(draw: Callable, data, path: Path) -> Path:
    """Draw ``draw(data)`` (a module-level function of pure, picklable data returning a Figure) into
    the PNG ``path``; nothing when figures are off (:func:`figures_enabled`).

    Inside :func:`background_figures`, in a worker process (returns at once; the block's end joins),
    otherwise in the caller. Returns ``path``.
    """
    path = Path(path)
    if not _FIGURES.get():
        return path
    pool = _pool() if _BACKGROUND.get() else None
    if pool is None:
        draw_figure(draw, data, path)
        return path
    try:
        fut = pool.submit(draw, data, path)
    except RuntimeError:          # a closed pool: draw here
        draw_figure(draw, data, path)
        return path
    _PENDING.append((fut, draw, data, path))
    return path


def wait_figures() -> None:
    """Outside :func:`background_figures`: wait until every submitted figure is on disk (a no-op when
    figures are drawn in the caller). Inside the block: nothing (the block's end waits)."""
    if not _BACKGROUND.get():
        _join()


def _join() -> None:
    """Wait for every pending figure, drawing here (newest first) those no worker has started, so
    the caller's core draws too once its computation is done; one whose worker died is drawn here;
    re-raise a drawing error (a :class:`~.worker.DrawingError` naming the figure, wherever it was drawn)."""
    from .worker import DrawingError, WorkerDied
    errors = []
    pool = _POOL
    while _PENDING:
        item = pool.take_queued() if pool is not None else None
        if item is not None:                  # not started by a worker: draw it here
            fut, draw, data, path = item
            del _PENDING[next(k for k, e in enumerate(_PENDING) if e[0] is fut)]
        else:
            fut, draw, data, path = _PENDING.pop(0)
            try:
                fut.result()
                continue
            except WorkerDied:
                pass
            except Exception as exc:      # every figure is waited for before the first error is raised
                errors.append(exc)
                continue
        try:
            draw_figure(draw, data, path)
        except Exception as exc:
            errors.append(DrawingError(path, exc, "the caller"))
            errors[-1].__cause__ = exc
    if errors:
        raise errors[0]

"""Matplotlib figures: a non-interactive figure factory and an atomic PNG writer.

This module (and the other modules of :mod:`shoulder_ctrl.report`) is the only place in the
package that imports matplotlib.
"""

from __future__ import annotations

from pathlib import Path

from contextlib import contextmanager
from contextvars import ContextVar

from .writers import _atomic_write

#: whether :func:`save_figure` writes PNG files (``shoulder-ctrl run --no-figures`` turns it off)
_FIGURES: ContextVar[bool] = ContextVar("shoulder_ctrl_figures", default=True)


@contextmanager
def figures_enabled(enabled: bool):
    """Within the block, :func:`save_figure` writes PNGs only if ``enabled`` (studies skip the drawing)."""
    token = _FIGURES.set(bool(enabled))
    try:
        yield
    finally:
        _FIGURES.reset(token)


def save_figure(fig, path: Path) -> Path:
    """Save a matplotlib figure as PNG, atomically, and close it (only close it when figures are off)."""
    import matplotlib.pyplot as plt
    if not _FIGURES.get():
        plt.close(fig)
        return Path(path)

    def w(p: Path):
        fig.savefig(p, format="png", dpi=110)

    try:
        return _atomic_write(path, w)
    finally:
        plt.close(fig)


def new_figure(nrows: int = 1, ncols: int = 1, **kw):
    """A matplotlib figure on the non-interactive Agg backend."""
    import matplotlib
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    kw.setdefault("figsize", (8, 2.6 * nrows + 0.6))
    kw.setdefault("layout", "constrained")
    return plt.subplots(nrows, ncols, squeeze=False, **kw)

"""Matplotlib figures: a non-interactive figure factory and an atomic PNG writer.

This module (and the other modules of :mod:`shoulder_ctrl.report`) is the only place in the
package that imports matplotlib.
"""

from __future__ import annotations

from pathlib import Path

from .writers import _atomic_write


def save_figure(fig, path: Path) -> Path:
    """Save a matplotlib figure as PNG, atomically, and close it."""
    import matplotlib.pyplot as plt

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

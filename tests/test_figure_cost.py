"""The figures cheaper to draw, as readable (issue 20): log-axis labels in plain text that read as the
numbers they stand for, linear axes with at most one major tick per ``TICK_SPACING_IN`` and no tick
outside the view, a figure's own locator kept, and the garbage collector paused while a figure is
drawn and restored after (also after a failed drawing).
"""

from __future__ import annotations

import gc
import re

import numpy as np
import pytest

pytest.importorskip("matplotlib")

_FROM_SUPERSCRIPT = str.maketrans("\u207b\u2070\u00b9\u00b2\u00b3\u2074\u2075\u2076\u2077\u2078\u2079", "-0123456789")


def _read(label: str) -> float:
    """The number a plain log label stands for: ``10⁻³``, ``2×10¹``, ``1``; anything else fails."""
    m = re.fullmatch(r"(?:(\d+)\u00d7)?10([\u207b\u2070\u00b9\u00b2\u00b3\u2074-\u2079]+)|(\d+(?:\.\d+)?)", label)
    assert m, f"label {label!r} is not a plain number"
    if m.group(3) is not None:
        return float(m.group(3))
    coeff = float(m.group(1)) if m.group(1) else 1.0
    return coeff * 10.0 ** int(m.group(2).translate(_FROM_SUPERSCRIPT))


def _drawn(axis, which: str = "both"):
    """(location, label text) of the ticks the axis draws with a label."""
    lo, hi = sorted(axis.get_view_interval())
    ticks = (axis.get_major_ticks() if which in ("major", "both") else []) + \
        (axis.get_minor_ticks() if which in ("minor", "both") else [])
    out = []
    for t in ticks:
        loc = t.get_loc()
        if loc is not None and lo * (1 - 1e-9) <= loc <= hi * (1 + 1e-9) and t.label1.get_visible():
            out.append((loc, t.label1.get_text()))
    return out


@pytest.mark.parametrize("ylim, minor_labels", [((1e-9, 3.0), False), ((15.0, 60.0), True)])
def test_log_labels_read_as_their_numbers(ylim, minor_labels):
    """Every labelled tick of a log axis (decades over nine decades; 2×10¹ .. 6×10¹ within one) reads
    as its location, in plain text (no mathtext '$'), on the same ticks matplotlib labels."""
    import matplotlib.pyplot as plt
    from shoulder_ctrl.report.figures import new_figure
    fig, ax = new_figure()
    a = ax[0, 0]
    a.semilogy([0, 1], ylim)
    a.set_ylim(*ylim)
    try:
        fig.canvas.draw()
        labelled = [(loc, s) for loc, s in _drawn(a.yaxis) if s]
        assert len(labelled) >= 3, labelled
        for loc, s in labelled:
            assert "$" not in s
            assert _read(s) == pytest.approx(loc, rel=1e-12), (loc, s)
        assert any("\u00d7" in s for _, s in labelled) == minor_labels, labelled
    finally:
        plt.close(fig)


def test_plain_log_label_forms():
    """matplotlib's three mathtext forms of a log label and a passthrough."""
    from shoulder_ctrl.report.figures import plain_log_label
    assert plain_log_label(r"$\mathdefault{10^{-3}}$") == "10\u207b\u00b3"
    assert plain_log_label(r"$\mathdefault{2\times10^{12}}$") == "2\u00d710\u00b9\u00b2"
    assert plain_log_label(r"$\mathdefault{1}$") == "1"
    assert plain_log_label("") == "" and plain_log_label("0.5") == "0.5"


def test_linear_axis_ticks_spaced_and_in_view():
    """A linear axis on the default locator: ticks only inside the view, at least TICK_SPACING_IN
    apart (x and y), still at least two, and the labels the data's round numbers."""
    import matplotlib.pyplot as plt
    from shoulder_ctrl.report.figures import TICK_SPACING_IN, new_figure
    fig, ax = new_figure(3, 1, sharex=True, figsize=(9, 8))
    try:
        for k, a in enumerate(ax[:, 0]):
            a.plot(np.linspace(0, 1.1, 50), (k + 1) * 7.3 * np.sin(np.linspace(0, 6, 50)))
        fig.canvas.draw()
        for a in ax[:, 0]:
            for axis, size in ((a.xaxis, a.bbox.width), (a.yaxis, a.bbox.height)):
                lo, hi = sorted(axis.get_view_interval())
                locs = np.array([t.get_loc() for t in axis.get_major_ticks()])
                assert len(axis.majorTicks) == len(locs)           # no Tick built for a value out of view
                assert ((locs >= lo) & (locs <= hi)).all(), (locs, lo, hi)
                assert len(locs) >= 2
                gap_in = np.diff(locs).min() / (hi - lo) * size / fig.dpi
                assert gap_in >= TICK_SPACING_IN[axis.axis_name], (axis.axis_name, locs)
        labels = [t.label1.get_text() for t in ax[2, 0].xaxis.get_major_ticks()]
        assert labels and all(re.fullmatch(r"\d\.\d", s) for s in labels), labels
    finally:
        plt.close(fig)


def test_a_figures_own_ticks_are_kept():
    """Category ticks, fixed ticks and a figure's own locator are not replaced."""
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MultipleLocator
    from shoulder_ctrl.report.figures import new_figure
    fig, ax = new_figure(1, 3, figsize=(12, 3))
    try:
        ax[0, 0].bar(["R_th1", "R_th2", "tau_w"], [1.0, 2.0, 3.0])
        ax[0, 1].plot([0, 10], [0, 1])
        ax[0, 1].set_xticks([0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10])
        ax[0, 2].plot([0, 10], [0, 1])
        ax[0, 2].yaxis.set_major_locator(MultipleLocator(0.05))
        fig.canvas.draw()
        assert [t.get_text() for t in ax[0, 0].get_xticklabels()] == ["R_th1", "R_th2", "tau_w"]
        assert list(ax[0, 1].get_xticks()) == list(range(11))
        assert isinstance(ax[0, 2].yaxis.get_major_locator(), MultipleLocator)
    finally:
        plt.close(fig)


def _probe(d: dict):
    """A drawing that records whether the collector runs while it draws (or fails if asked)."""
    from shoulder_ctrl.report.figures import new_figure
    d["collector_on"] = gc.isenabled()
    if d.get("fail"):
        raise ValueError("failed drawing")
    fig, ax = new_figure()
    ax[0, 0].plot([0, 1], [0, 1])
    return fig


@pytest.mark.parametrize("enabled_before", [True, False])
def test_draw_figure_pauses_the_collector_and_restores_it(tmp_path, enabled_before):
    from shoulder_ctrl.report.figures import draw_figure
    was = gc.isenabled()
    try:
        (gc.enable if enabled_before else gc.disable)()
        d = {}
        assert draw_figure(_probe, d, tmp_path / "a.png") == tmp_path / "a.png"
        assert (tmp_path / "a.png").stat().st_size > 0
        assert d["collector_on"] is False and gc.isenabled() is enabled_before
        with pytest.raises(ValueError, match="failed drawing"):
            draw_figure(_probe, {"fail": True}, tmp_path / "b.png")
        assert gc.isenabled() is enabled_before and not (tmp_path / "b.png").exists()
    finally:
        (gc.enable if was else gc.disable)()


def test_png_file_holds_the_pixels_savefig_writes(tmp_path):
    """save_figure's own PNG writer (rows unfiltered): the same pixels, size, mode, DPI and Software
    text as matplotlib's savefig through Pillow, on a figure with lines, text, a log axis and a legend."""
    from PIL import Image
    from shoulder_ctrl.report.figures import DPI, new_figure, save_figure
    figs = []
    for _ in range(2):
        fig, ax = new_figure(2, 1, figsize=(5, 4))
        ax[0, 0].semilogy(np.linspace(0, 1, 200), np.exp(10 * np.linspace(0, 1, 200)), label="exp")
        ax[0, 0].legend()
        ax[1, 0].plot([0, 1], [0, 1], color="tab:red", alpha=0.5)
        ax[1, 0].set(title="a title", xlabel="time t (s)")
        figs.append(fig)
    save_figure(figs[0], tmp_path / "ours.png")
    figs[1].savefig(tmp_path / "pillow.png", format="png", dpi=DPI)
    import matplotlib.pyplot as plt
    plt.close(figs[1])
    with Image.open(tmp_path / "ours.png") as a, Image.open(tmp_path / "pillow.png") as b:
        assert (a.format, a.mode, a.size) == (b.format, b.mode, b.size) == ("PNG", "RGBA", (500, 400))
        assert a.info["dpi"] == b.info["dpi"] and a.info["Software"] == b.info["Software"]
        assert np.array_equal(np.asarray(a), np.asarray(b))


def test_report_figure_pickles_like_a_matplotlib_figure():
    """The Figure and ticker subclasses are found by name: a drawn figure pickles and redraws with the
    same tick labels (matplotlib figures are picklable; a local class would not be)."""
    import pickle

    import matplotlib.pyplot as plt
    from shoulder_ctrl.report.figures import new_figure
    fig, ax = new_figure(2, 1)
    ax[0, 0].semilogy([1, 2], [1, 1000])
    ax[1, 0].plot([0, 1], [0, 3])
    figs = [fig]
    try:
        fig.canvas.draw()
        copy = pickle.loads(pickle.dumps(fig))
        figs.append(copy)
        copy.canvas.draw()
        for a, b in zip(fig.axes, copy.axes):
            for axis_a, axis_b in ((a.xaxis, b.xaxis), (a.yaxis, b.yaxis)):
                assert _drawn(axis_a) == _drawn(axis_b)
                assert type(axis_a.get_major_locator()) is type(axis_b.get_major_locator())
    finally:
        for f in figs:
            plt.close(f)

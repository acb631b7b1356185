"""The report's figures have no overlapping text, at the size and resolution they are saved.

Every figure ``compare.build_report`` saves is laid out at its savefig resolution and every
drawn text (suptitle, titles, axis labels, tick labels inside the view, legend entries,
annotations) is checked against every other for overlapping boxes; the saved files are
the ones the report embeds. Cases as the demo has them: experiment and simulation against
smooth and rough walls, long case labels, trajectory segments and classification examples.
"""

import itertools

import pytest
from matplotlib.figure import Figure
from matplotlib.text import Text

from compare.report import ReportOptions, build_report
from compare.tracks import load_circulations

from test_compare_report import write_cases

#: Boxes may touch: an overlap of up to this many pixels in either direction is allowed.
TOLERANCE_PX = 1.0


def _tick_labels(fig: Figure) -> tuple[set, set]:
    """(every tick-label text of ``fig``'s axes, the ones drawn: current ticks in the view).

    An axis keeps spare tick objects from earlier layouts, visible but not drawn, and a
    tick label's ``axes`` may be unset, so the labels are taken from the axes.
    """
    held, drawn = set(), set()
    for ax in fig.axes:
        for axis, i in ((ax.xaxis, 0), (ax.yaxis, 1)):
            lo, hi = sorted(axis.get_view_interval())
            pad = 1e-9 * abs(hi - lo)
            visible = ax.get_visible()
            for minor in (False, True):
                drawn.update(t for t in axis.get_ticklabels(minor=minor)
                             if visible and lo - pad <= t.get_position()[i] <= hi + pad)
            for tick in axis.majorTicks + axis.minorTicks:     # after: the calls add ticks
                held.update((tick.label1, tick.label2))
    return held, drawn


def _drawn_texts(fig: Figure, renderer) -> list[tuple[str, object]]:
    """(text, window box) of every text of ``fig`` that is drawn and not empty."""
    held, drawn = _tick_labels(fig)
    out = []
    for t in fig.findobj(match=Text):
        if not (t.get_visible() and t.get_text().strip()):
            continue
        if t.axes is not None and not t.axes.get_visible():
            continue
        if t in held and t not in drawn:
            continue                                    # a spare or out-of-view tick
        out.append((t.get_text(), t.get_window_extent(renderer)))
    return out


def overlapping_texts(fig: Figure, dpi: float) -> list[tuple[str, str]]:
    """Pairs of drawn texts of ``fig`` whose boxes overlap at ``dpi``."""
    fig.set_dpi(dpi)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    texts = _drawn_texts(fig, renderer)
    pairs = []
    for (ta, a), (tb, b) in itertools.combinations(texts, 2):
        dx = min(a.x1, b.x1) - max(a.x0, b.x0)
        dy = min(a.y1, b.y1) - max(a.y0, b.y0)
        if dx > TOLERANCE_PX and dy > TOLERANCE_PX:
            pairs.append((ta, tb))
    return pairs


def test_overlap_check_finds_overlapping_titles():
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig = Figure(figsize=(4, 3))
    FigureCanvasAgg(fig)
    ax1, ax2 = fig.subplots(1, 2)
    ax1.set_title("a title far too long for its half of the figure", fontsize=9)
    ax2.set_title("and its neighbour", fontsize=9)
    assert overlapping_texts(fig, 110)
    ax1.set_title("short", fontsize=9)
    ax2.set_title("short too", fontsize=9)
    assert overlapping_texts(fig, 110) == []


@pytest.fixture(scope="module")
def saved_figures(tmp_path_factory):
    """Overlaps of every figure the report saves: file name -> overlapping pairs."""
    folder = tmp_path_factory.mktemp("figs")
    paths = write_cases(folder, n=6)
    data = load_circulations(paths, segments_per_case=3, rng=0)
    found = {}
    original = Figure.savefig

    def checked(fig, fname, *args, **kwargs):
        found[getattr(fname, "name", str(fname))] = overlapping_texts(
            fig, kwargs.get("dpi", fig.dpi))
        return original(fig, fname, *args, **kwargs)

    mp = pytest.MonkeyPatch()
    mp.setattr(Figure, "savefig", checked)
    try:
        build_report(data, folder / "rep", ReportOptions(n_resamples=100))
    finally:
        mp.undo()
    return found


def test_every_report_figure_is_checked(saved_figures):
    names = {n.rsplit("/", 1)[-1] for n in saved_figures}
    assert {"fig_trajectories.png", "fig_drift_vs_x.png", "fig_drift_vs_depth.png",
            "fig_periods.png", "fig_classification.png", "fig_definitions.png",
            "fig_drift_vs_conditions.png"} <= names


def test_report_figures_have_no_overlapping_text(saved_figures):
    bad = {name.rsplit("/", 1)[-1]: pairs for name, pairs in saved_figures.items() if pairs}
    assert not bad, "; ".join(f"{n}: {p[:3]}" for n, p in bad.items())

"""The figures' fixed layout and their one draw (docs/decisions/ground.md GND-8): a Figure of its own on an Agg canvas
(:func:`grid_figure`), kept for the next figure of its kind (:class:`FigurePool`), laid out by fixed margins in
inches (:class:`Margins`, :func:`layout`, the title measured: :func:`put_title`), drawn once and written as the PNG
(:func:`save_png`), which first reads from that draw what does not fit (:func:`misfits`) and falls back to
``tight_layout``. The run figures (:mod:`ground.figures`) and the campaign report's
(:mod:`ground.campaign.report`) are drawn so.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = ["DPI", "FigurePool", "Margins", "TRANSIENT_GID", "grid_figure", "layout", "misfits", "put_title", "save_png",
           "write_titled"]

LOG = logging.getLogger(__name__)

DPI = 110
"""The figures' resolution: the Figure is made at it, so the one draw is the PNG's."""
PNG_COMPRESS_LEVEL = 3
"""zlib level of the PNG (lossless at any level): 3 encodes in about 3/4 of the default 6's time. The PNG is RGB:
the figures are opaque (white face), and without the alpha channel it encodes in 5/6 of the time, ~10 % smaller."""
TITLE_TOP_IN = 0.08
FALLBACK_TOP_GAP_IN = 0.2
"""With tight_layout: between the lowest of the title and the figure legend and the top row."""
FIT_PAD_PX = 1.0
"""Extents closer than this (pixels) count as touching, not overlapping."""
TRANSIENT_GID = "events"
"""The gid of a figure text that a kept figure drops before its next use (ground.figures' event list)."""


class FigurePool:
    """Figures kept after their PNG is written, each to draw the next figure of its kind on: its Axes, their ticks
    and its canvas are built once (about a third of a figure's first draw), the artists of the last figure are
    removed and the data limits reset (:func:`_reset`). ``vtol-sim compare`` passes one pool to its five
    ``write_figures`` calls (each run's set and the compare set). Figures drawn on a kept figure are the same
    pixels as on a new one (tests/ground/test_figures.py, tests/ground/test_campaign_report_fast.py)."""

    def __init__(self) -> None:
        self._free: dict[tuple[Any, ...], list[tuple[Figure, Any]]] = {}
        self._lent: dict[int, tuple[tuple[Any, ...], Figure, Any]] = {}

    def figure(self, kind: tuple[Any, ...], make: Callable[[], tuple[Figure, Any]]) -> tuple[Figure, Any]:
        """A kept figure of ``kind``, reset, or a new one from ``make``; lent until :meth:`give_back`."""
        free = self._free.get(kind)
        if free:
            fig, axes = free.pop()
            _reset(fig)
        else:
            fig, axes = make()
        self._lent[id(fig)] = (kind, fig, axes)
        return fig, axes

    def give_back(self, fig: Figure) -> None:
        """Keep ``fig`` (its PNG written) for the next figure of its kind; a figure not lent by the pool is ignored."""
        lent = self._lent.pop(id(fig), None)
        if lent is not None:
            kind, fig, axes = lent
            self._free.setdefault(kind, []).append((fig, axes))


def grid_figure(nrows: int, ncols: int, figsize: tuple[float, float], *, kind: str, squeeze: bool = True,
                pool: FigurePool | None = None, dpi: float = DPI) -> tuple[Figure, Any]:
    """A Figure of its own on an Agg canvas at ``dpi`` (no pyplot: no global figure registry, no backend
    selection) and its grid of Axes sharing the x axis, as ``pyplot.subplots`` returns them; one of ``pool``'s
    figures of this ``kind`` and geometry when it has one (give it back once written: :meth:`FigurePool.give_back`).

    matplotlib is imported here, when the first figure is drawn, not with this module: ``vtol-sim run
    --no-figures`` and the campaign runs never pay its import.
    """

    def make() -> tuple[Figure, Any]:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        fig = Figure(figsize=figsize, dpi=dpi)
        FigureCanvasAgg(fig)
        return fig, fig.subplots(nrows, ncols, sharex=True, squeeze=squeeze)

    return pool.figure((kind, nrows, ncols, tuple(figsize), squeeze, dpi), make) if pool is not None else make()


def _reset(fig: Figure) -> None:
    """Back to the figure its drawing function starts from: no artists of the last figure, no legends, data
    limits empty and autoscaled, default y locator and formatter, no labels. The Axes and their ticks stay."""
    from matplotlib.ticker import AutoLocator, ScalarFormatter

    for legend in list(fig.legends):
        legend.remove()
    for text in [t for t in fig.texts if t.get_gid() == TRANSIENT_GID]:
        text.remove()
    for ax in fig.axes:
        for artist in [*ax.lines, *ax.collections, *ax.texts, *ax.patches]:
            artist.remove()
        if ax.get_legend() is not None:
            ax.get_legend().remove()
        ax.set_ylabel("")
        ax.set_xlabel("")
        ax.relim()
        ax.set_autoscale_on(True)
        ax.yaxis.set_major_locator(AutoLocator())
        ax.yaxis.set_major_formatter(ScalarFormatter())


@dataclass(frozen=True)
class Margins:
    """A fixed layout in inches: the room left of every column, right of the last, under the bottom row, between
    columns and rows, and between the title and the top row (:func:`write_titled`)."""

    left_in: float
    right_in: float
    bottom_in: float
    column_gap_in: float
    row_gap_in: float
    top_gap_in: float


def layout(fig: Figure, top_in: float, m: Margins) -> None:
    """The fixed layout ``m`` with ``top_in`` above the top row."""
    width_in, height_in = fig.get_size_inches()
    nrows, ncols = fig.axes[0].get_subplotspec().get_gridspec().get_geometry()
    axes_width_in = (width_in - m.left_in - m.right_in - (ncols - 1) * m.column_gap_in) / ncols
    axes_height_in = (height_in - top_in - m.bottom_in - (nrows - 1) * m.row_gap_in) / nrows
    fig.subplots_adjust(left=m.left_in / width_in, right=1.0 - m.right_in / width_in, bottom=m.bottom_in / height_in,
                        top=1.0 - top_in / height_in, wspace=m.column_gap_in / axes_width_in,
                        hspace=m.row_gap_in / axes_height_in)


def put_title(fig: Figure, text: str) -> float:
    """``text`` as the figure's title, :data:`TITLE_TOP_IN` under the top edge; inches from the top edge to its
    bottom (measured: one artist)."""
    height_in = fig.get_size_inches()[1]
    artist = fig.suptitle(text, y=1.0 - TITLE_TOP_IN / height_in, va="top")
    return TITLE_TOP_IN + artist.get_window_extent(fig.canvas.get_renderer()).height / fig.dpi


def write_titled(fig: Figure, text: str, path: Path, margins: Margins) -> Path:
    """A figure of :func:`grid_figure` with its panels drawn: ``text`` as the title on top, the panels on the fixed
    layout ``margins`` under it, one draw written as the PNG (:func:`misfits` checked; tight_layout if it does not
    fit)."""
    layout(fig, put_title(fig, text) + margins.top_gap_in, margins)
    return save_png(fig, path)


def misfits(fig: Figure) -> list[str]:
    """What of a drawn figure does not fit its layout: a label, tick label, offset text, panel title, the title or
    the legend outside the figure; a y label over the panel on its left; an offset text, a panel title, the title
    or the legend over a panel (the panel taken half a tick label higher, where its top y tick label reaches) or
    over each other.

    Read from the positions of the last draw (its text extents are cached), so it costs little next to the draw.
    """
    from matplotlib.transforms import Bbox

    renderer = fig.canvas.get_renderer()
    frame = fig.bbox.padded(FIT_PAD_PX)
    problems: list[str] = []

    def inside(box: Bbox, what: str) -> None:
        if not (frame.x0 <= box.x0 and box.x1 <= frame.x1 and frame.y0 <= box.y0 and box.y1 <= frame.y1):
            problems.append(f"{what} outside the figure")

    def overlap(a: Bbox, b: Bbox) -> bool:
        return (a.x0 < b.x1 - FIT_PAD_PX and b.x0 < a.x1 - FIT_PAD_PX and a.y0 < b.y1 - FIT_PAD_PX
                and b.y0 < a.y1 - FIT_PAD_PX)

    grid = {(ax.get_subplotspec().rowspan.start, ax.get_subplotspec().colspan.start): ax for ax in fig.axes}
    offsets: list[tuple[Axes, str, Bbox]] = []
    panels: list[tuple[Axes, str, Bbox]] = []
    titles: list[tuple[Axes, str, Bbox]] = []
    for (row, col), ax in grid.items():
        name = repr(ax.get_ylabel() or ax.get_title() or f"panel {row},{col}")
        if ax.title.get_visible() and ax.get_title():
            box = ax.title.get_window_extent(renderer)
            inside(box, f"title of {name}")
            titles.append((ax, name, box))
        label = ax.yaxis.label
        if label.get_visible() and label.get_text():
            box = label.get_window_extent(renderer)
            inside(box, f"y label {name}")
            left = grid.get((row, col - 1))
            if left is not None and box.x0 < left.bbox.x1 - FIT_PAD_PX:
                problems.append(f"y label {name} over the panel on its left")
        for axis in (ax.xaxis, ax.yaxis):
            if axis.offsetText.get_visible() and axis.offsetText.get_text():
                box = axis.offsetText.get_window_extent(renderer)
                inside(box, f"offset text of {name}")
                offsets.append((ax, name, box))
        if ax.get_subplotspec().is_last_row():
            if ax.xaxis.label.get_text():
                inside(ax.xaxis.label.get_window_extent(renderer), f"x label of {name}")
            low, high = sorted(ax.get_xlim())
            for tick in ax.xaxis.get_major_ticks():
                if low <= tick.get_loc() <= high and tick.label1.get_visible() and tick.label1.get_text():
                    inside(tick.label1.get_window_extent(renderer), f"x tick label of {name}")
        ticks = ax.yaxis.get_major_ticks()
        reach_px = 0.5 * ticks[0].label1.get_fontsize() * fig.dpi / 72.0 if ticks else 0.0
        panels.append((ax, name, Bbox.from_extents(ax.bbox.x0, ax.bbox.y0, ax.bbox.x1, ax.bbox.y1 + reach_px)))
    tops = [(f"title {t.get_text()[:40]!r}", t.get_window_extent(renderer)) for t in fig.texts if t.get_text()]
    tops += [("figure legend", legend.get_window_extent(renderer)) for legend in fig.legends]
    for k, (what, box) in enumerate(tops):
        inside(box, what)
        problems += [f"{what} over the {other}" for other, other_box in tops[k + 1:] if overlap(box, other_box)]
        problems += [f"{what} over the panel {name}" for _, name, panel in panels if overlap(box, panel)]
    for ax, name, box in offsets:
        problems += [f"offset text of {name} over the panel {other}" for other_ax, other, panel in panels
                     if other_ax is not ax and overlap(box, panel)]
        problems += [f"offset text of {name} over the {what}" for what, top in tops if overlap(box, top)]
    for k, (ax, name, box) in enumerate(titles):
        problems += [f"title of {name} over the panel {other}" for other_ax, other, panel in panels
                     if other_ax is not ax and overlap(box, panel)]
        problems += [f"title of {name} over the {what}" for what, top in tops if overlap(box, top)]
        problems += [f"title of {name} over the title of {other}" for _, other, other_box in titles[k + 1:]
                     if overlap(box, other_box)]
    return problems


def save_png(fig: Figure, path: Path) -> Path:
    """Draw ``fig`` once on its fixed layout and write the pixels of that draw as the PNG (``savefig`` would draw
    again); a figure whose labels do not fit (:func:`misfits`) is laid out by ``tight_layout`` and drawn again."""
    from PIL import Image

    fig.canvas.draw()
    problems = misfits(fig)
    if problems:
        LOG.info("%s: %s; laid out by tight_layout", path.name, problems[0])
        fig.tight_layout()  # it leaves room for the title, not for a figure legend under it
        renderer = fig.canvas.get_renderer()
        above_px = [artist.get_window_extent(renderer).y0 for artist in [*fig.texts, *fig.legends]]
        if above_px:
            top_px = min(above_px) - FALLBACK_TOP_GAP_IN * fig.dpi
            fig.subplots_adjust(top=min(fig.subplotpars.top, top_px / fig.bbox.height))
        fig.canvas.draw()
    width_px, height_px = fig.canvas.get_width_height()
    image = Image.frombuffer("RGBA", (width_px, height_px), fig.canvas.buffer_rgba(), "raw", "RGBA", 0, 1)
    image.convert("RGB").save(path, format="png", compress_level=PNG_COMPRESS_LEVEL, dpi=(fig.dpi, fig.dpi))
    return path

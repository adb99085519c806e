"""Figures on synthetic data: every PNG is written, non-trivial, for one run and for a comparison."""

from __future__ import annotations

from pathlib import Path

import logging

import pytest

from ground.figure_layout import misfits
from ground.figures import FigurePool, RunData, write_figures
from ground.flightlog import read_flight_log
from ground.truthlog import load_truth
from tests.ground.test_analysis import (
    PAPER,
    write_synthetic_tlog,
    write_synthetic_truth,
)

NAMES = ("states.png", "errors.png", "effectors.png", "virtual.png", "limits.png")


def test_single_and_compare_figures(tmp_path: Path) -> None:
    write_synthetic_tlog(tmp_path / "f.tlog", 120)
    write_synthetic_truth(tmp_path / "t.npy", 120)
    flight = read_flight_log(tmp_path / "f.tlog", 4)
    truth = load_truth(tmp_path / "t.npy")
    paths = write_figures([RunData("ca2", flight, truth)], PAPER, tmp_path / "one", title="syn ca2")
    assert [p.name for p in paths] == list(NAMES)
    runs = [RunData("ca1", flight, truth), RunData("ca2", flight, None), RunData("custom", flight, truth)]
    compare = write_figures(runs, PAPER, tmp_path, title="syn compare", prefix="compare_")
    assert [p.name for p in compare] == [f"compare_{n}" for n in NAMES]
    for path in paths + compare:
        data = path.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000, path


def _captured(monkeypatch, tmp_path: Path, runs, events, prefix: str = "") -> dict[str, object]:
    """Draw the figures, keeping each matplotlib Figure (by file name) instead of only its PNG."""
    import ground.figures as figures

    kept: dict[str, object] = {}
    real_save = figures.save_png

    def save(fig, path):  # noqa: ANN001, ANN202
        kept[path.name] = fig
        return real_save(fig, path)  # drawn there: text positions as in the PNG

    monkeypatch.setattr(figures, "save_png", save)
    write_figures(runs, PAPER, tmp_path, title="syn", prefix=prefix, events=events)
    return kept


def test_event_markers_on_every_time_axis(tmp_path: Path, monkeypatch) -> None:  # noqa: ANN001
    """A dotted line at each event on every time axis; the events' numbers above the top panels only, at 8 pt and
    clear of every panel (the limitation lanes included); the numbered list under the title, also 8 pt."""
    write_synthetic_tlog(tmp_path / "f.tlog", 120)
    write_synthetic_truth(tmp_path / "t.npy", 120)
    flight = read_flight_log(tmp_path / "f.tlog", 4)
    truth = load_truth(tmp_path / "t.npy")
    events = [(0.5, "position h 1010 m; pitch 2 deg"), (0.8, "thrust 1 off")]
    figs = _captured(monkeypatch, tmp_path, [RunData("ca2", flight, truth)], events)
    figs |= _captured(monkeypatch, tmp_path / "four", _synthetic(tmp_path)[1], events, "compare_")
    assert sorted(figs) == sorted(NAMES + tuple(f"compare_{n}" for n in NAMES))
    for name, fig in figs.items():
        renderer = fig.canvas.get_renderer()
        panels = [ax.bbox for ax in fig.axes]
        for ax in fig.axes:
            verticals = {round(line.get_xdata()[0], 6) for line in ax.get_lines()
                         if len(set(map(float, line.get_xdata()))) == 1 and line.get_linestyle() == ":"}
            assert {0.5, 0.8} <= verticals, (name, ax.get_ylabel())
            tags = [t for t in ax.texts if t.get_text()]
            if not ax.get_subplotspec().is_first_row():
                assert tags == [], (name, ax.get_ylabel())
                continue
            assert [t.get_text() for t in tags] == ["1", "2"], name
            for tag in tags:
                assert tag.get_fontsize() >= 8, name
                box = tag.get_window_extent(renderer)
                assert not any(_overlap(box, panel) for panel in panels), (name, tag.get_text())
        listed = [t for t in fig.texts if t.get_gid() == "events"]
        assert len(listed) == 1 and listed[0].get_fontsize() >= 8, name
        assert listed[0].get_text() == "events: (1) 0.5 s: position h 1010 m; pitch 2 deg   (2) 0.8 s: thrust 1 off"
        box = listed[0].get_window_extent(renderer)
        assert not any(_overlap(box, panel) for panel in panels), name
    actual = [line for line in figs["states.png"].axes[0].get_lines() if line.get_label() == "ca2 actual"]
    assert actual and actual[0].get_linestyle() == "-"  # one run alone: solid


def test_close_events_share_one_tag() -> None:
    from ground.figures import _event_groups

    events = [(5.0, "a"), (17.5, "b"), (18.0, "c"), (45.0, "d")]
    assert _event_groups(events, 80.0) == [(5.0, "1"), (17.5, "2,3"), (45.0, "4")]


def test_every_method_has_its_own_colour_and_line_style_in_one_table() -> None:
    from ground.styles import METHOD_STYLES, method_style

    assert len(METHOD_STYLES) == len({s.colour for s in METHOD_STYLES.values()}) == len(
        {str(s.linestyle) for s in METHOD_STYLES.values()})
    assert method_style("my_plugin") == method_style("my_plugin") and "my_plugin" not in METHOD_STYLES


def test_compare_figures_share_one_legend_and_limits_have_a_lane_per_method(tmp_path: Path, monkeypatch) -> None:  # noqa: ANN001
    write_synthetic_tlog(tmp_path / "f.tlog", 120)
    flight = read_flight_log(tmp_path / "f.tlog", 4)
    labels = ("pinv", "ca1", "ca2", "ca3")
    figs = _captured(monkeypatch, tmp_path, [RunData(label, flight, None) for label in labels], [], "compare_")
    for name, fig in figs.items():
        assert len(fig.legends) == 1, name  # one figure legend for every panel
        shown = {t.get_text().split(" ")[0] for t in fig.legends[0].get_texts()}
        assert shown == set(labels), name
    limits = figs["compare_limits.png"]
    for ax in limits.axes[:-1]:  # one axis per actuator, the last is CA_iter
        for k, label in enumerate(labels):
            ys = [y for line in ax.get_lines() if line.get_label() == label for y in line.get_ydata()]
            assert ys and min(ys) >= -k - 0.35 - 1e-12 and max(ys) <= -k + 0.35 + 1e-12, (ax.get_ylabel(), label)
        assert [t.get_text() for t in ax.get_yticklabels()] == list(labels)
    # Each method's traces in a (colour, dash pattern) of its own, so CA1 under CA2 (the same data here) still shows.
    from matplotlib.colors import to_rgba

    main_trace = {"", "actual", "command", "achieved"}  # what each figure draws in the method's style
    for name in ("compare_states.png", "compare_errors.png", "compare_effectors.png", "compare_virtual.png",
                 "compare_limits.png"):
        ax = figs[name].axes[-1 if name == "compare_limits.png" else 0]  # limits: the CA_iter panel
        drawn = {}
        for line in ax.get_lines():
            method, _, what = line.get_label().partition(" ")
            if method in labels and what in main_trace:
                drawn[method] = (to_rgba(line.get_color()), line._unscaled_dash_pattern)  # noqa: SLF001
        assert set(drawn) == set(labels), name
        assert len({colour for colour, _ in drawn.values()}) == len(labels), (name, drawn)
        assert len({str(dashes) for _, dashes in drawn.values()}) == len(labels), (name, drawn)
        assert drawn["ca1"][1] == (0, None) and drawn["ca2"][1] == (0.0, (5.0, 2.5)), name  # from the one table


def test_event_markers_of_acm1() -> None:
    from ground.acm_file import load_acm
    from ground.figures import event_markers

    markers = event_markers(load_acm(Path(__file__).resolve().parents[2] / "configs" / "acm" / "acm1.toml"))
    assert [t for t, _ in markers] == [5.0, 45.0]
    assert markers[0][1] == "position h 1050 m; pitch 5 deg"


def _overlap(a, b, pad_px: float = 0.5) -> bool:  # noqa: ANN001
    return a.x0 < b.x1 - pad_px and b.x0 < a.x1 - pad_px and a.y0 < b.y1 - pad_px and b.y0 < a.y1 - pad_px


def assert_nothing_clipped_or_overlapping(name: str, fig) -> None:  # noqa: ANN001
    """matplotlib's own measure of every panel's decorations (the tight bounding box tight_layout works from:
    tick labels, axis labels, offset texts): each panel's inside the figure, no two overlapping, and the title
    and the figure legend inside the figure, clear of every panel and of each other."""
    renderer = fig.canvas.get_renderer()
    frame = fig.bbox.padded(1.0)
    boxes = [(ax.get_ylabel(), ax.get_tightbbox(renderer)) for ax in fig.axes]
    boxes += [(f"text {t.get_text()[:20]!r}", t.get_window_extent(renderer)) for t in fig.texts]
    boxes += [("figure legend", legend.get_window_extent(renderer)) for legend in fig.legends]
    for k, (what, box) in enumerate(boxes):
        assert frame.x0 <= box.x0 and box.x1 <= frame.x1 and frame.y0 <= box.y0 and box.y1 <= frame.y1, (name, what)
        for other, other_box in boxes[k + 1:]:
            assert not _overlap(box, other_box), (name, what, other)


def _synthetic(tmp_path: Path) -> tuple[list[RunData], list[RunData]]:
    write_synthetic_tlog(tmp_path / "f.tlog", 120)
    write_synthetic_truth(tmp_path / "t.npy", 120)
    flight = read_flight_log(tmp_path / "f.tlog", 4)
    truth = load_truth(tmp_path / "t.npy")
    one = [RunData("ca2", flight, truth)]
    four = [RunData("pinv", flight, truth), RunData("ca1", flight, None), RunData("ca2", flight, truth),
            RunData("custom", flight, truth)]
    return one, four


EVENTS = [(0.5, "position h 1010 m; pitch 2 deg"), (0.8, "thrust 1 off")]


def test_the_fixed_layout_fits_every_figure(tmp_path: Path, monkeypatch, caplog) -> None:  # noqa: ANN001
    """One run and four: every figure keeps the fixed layout (no tight_layout fallback) and nothing is clipped
    or overlaps, by matplotlib's own bounding boxes."""
    import ground.figures as figures

    one, four = _synthetic(tmp_path)
    caplog.set_level(logging.INFO, logger="ground.figure_layout")
    figs = _captured(monkeypatch, tmp_path / "one", one, EVENTS)
    figs |= _captured(monkeypatch, tmp_path / "four", four, EVENTS, "compare_")
    assert len(figs) == 10 and not caplog.records, [r.getMessage() for r in caplog.records]
    for name, fig in figs.items():
        width_in, height_in = fig.get_size_inches()
        assert fig.subplotpars.left * width_in == pytest.approx(figures.LEFT_IN), name
        assert (1.0 - fig.subplotpars.right) * width_in == pytest.approx(figures.RIGHT_IN), name
        assert fig.subplotpars.bottom * height_in == pytest.approx(figures.BOTTOM_IN), name
        assert misfits(fig) == [], name
        assert_nothing_clipped_or_overlapping(name, fig)


@pytest.mark.parametrize(("squeeze", "compare"), [({"LEFT_IN": 0.15, "COLUMN_GAP_IN": 0.15}, False),
                                                 ({"TOP_GAP_IN": -0.4}, True)],
                         ids=["labels_off_the_left", "title_and_legend_over_the_panels"])
def test_a_layout_that_does_not_fit_is_found_and_laid_out_tightly(tmp_path: Path, monkeypatch, caplog,  # noqa: ANN001
                                                                   squeeze: dict[str, float], compare: bool) -> None:
    """Margins too small for the labels (y labels off the figure or over the panel on their left; the title and
    the compare legend over the top panels): misfits names it, and the figure is laid out by tight_layout instead."""
    import ground.figures as figures

    one, four = _synthetic(tmp_path)
    for key, value in squeeze.items():
        monkeypatch.setattr(figures, key, value)
    caplog.set_level(logging.INFO, logger="ground.figure_layout")
    prefix = "compare_" if compare else ""
    figs = _captured(monkeypatch, tmp_path, four if compare else one, EVENTS, prefix)
    fallen_back = {r.getMessage().split(":")[0] for r in caplog.records if "laid out by tight_layout" in r.getMessage()}
    assert fallen_back == set(figs) == {prefix + name for name in NAMES}, sorted(fallen_back)
    for name, fig in figs.items():
        assert misfits(fig) == [], name
        assert_nothing_clipped_or_overlapping(name, fig)
        data = (tmp_path / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000, name


def test_figures_drawn_on_kept_figures_are_the_same_pixels(tmp_path: Path) -> None:
    """A FigurePool's figures, after other figures of their kind (other runs, labels, events, truth or none), give
    the PNGs of new figures pixel for pixel: nothing of the last figure is left (errors are drawn on the states
    figure of the same call too)."""
    import numpy as np
    from matplotlib.image import imread

    one, four = _synthetic(tmp_path)
    fresh = write_figures(one, PAPER, tmp_path / "fresh", title="syn", events=EVENTS)
    fresh += write_figures(four, PAPER, tmp_path / "fresh", title="syn compare", prefix="compare_", events=EVENTS)
    pool = FigurePool()
    other = [RunData("ca1", one[0].flight, None)]
    write_figures(other, PAPER, tmp_path / "other", title="other run", events=[(0.3, "mode velocity")], pool=pool)
    write_figures(four[::-1], PAPER, tmp_path / "other", title="other compare", prefix="compare_", pool=pool)
    kept = write_figures(one, PAPER, tmp_path / "kept", title="syn", events=EVENTS, pool=pool)
    kept += write_figures(four, PAPER, tmp_path / "kept", title="syn compare", prefix="compare_", events=EVENTS,
                          pool=pool)
    assert [p.name for p in kept] == [p.name for p in fresh]
    for new, reused in zip(fresh, kept):
        a, b = imread(new), imread(reused)
        assert a.shape == b.shape and np.array_equal(a, b), (new.name, int((a != b).any(axis=-1).sum()))

"""The campaign report's figures: one draw on a fixed layout that fits (by ground.figure_layout.misfits and by
matplotlib's own bounding boxes), the box figures' ticks set once on their shared axis, a kept figure giving the
same pixels as a new one, a layout that does not fit laid out by tight_layout; the imports ahead."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ground.campaign import report
from ground.figure_layout import FigurePool, Margins, misfits
from tests.ground.test_figures import assert_nothing_clipped_or_overlapping


def _frame(acms: tuple[str, ...] = ("climb_step",), allocators: tuple[str, ...] = ("ca2", "ca3"),
           scale: float = 1.0) -> pd.DataFrame:
    rows = []
    for acm in acms:
        for allocator in allocators:
            for seed in range(4):
                row = {"acm": acm, "allocator": allocator, "seed": seed, "status": "ok",
                       "summary.max_ca_iterations": 2 + seed % 3}
                for k, channel in enumerate(report.CHANNELS):
                    row[f"summary.tracking_error_si.{channel}.rms"] = (
                        scale * 0.01 * (1 + k) * (1 + seed) * (2 if allocator == "ca3" else 1))
                    row[f"summary.tracking_error_si.{channel}.peak"] = scale * 0.03 * (1 + k) * (1 + seed)
                rows.append(row)
    return pd.DataFrame(rows)


def _drawn(monkeypatch: pytest.MonkeyPatch) -> list:
    """The figures the report writes, kept after their draw (text positions as in the PNG)."""
    import ground.figure_layout as layout

    kept = []
    real = layout.write_titled

    def keep(fig, title, path, margins):  # noqa: ANN001, ANN202
        kept.append(fig)
        return real(fig, title, path, margins)

    monkeypatch.setattr(layout, "write_titled", keep)
    return kept


@pytest.mark.parametrize("frame", [_frame(), _frame(("climb_step", "acm1"), ("pinv", "ca1", "ca2"), scale=1e3)],
                         ids=["2_groups", "6_groups_large_values"])
def test_the_report_figures_fit_their_fixed_layout(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                   caplog: pytest.LogCaptureFixture, frame: pd.DataFrame) -> None:
    caplog.set_level(logging.INFO, logger="ground.figure_layout")
    drawn = _drawn(monkeypatch)
    report._box_figure(frame, "rms", tmp_path / "box.png", "a campaign: RMS tracking error (reference - actual)")
    report._iteration_figure(frame, tmp_path / "it.png", "a campaign: CA iterations (i_max = 10)")
    assert len(drawn) == 2 and not caplog.records, [r.getMessage() for r in caplog.records]
    box, _ = drawn
    n_groups = len(frame.groupby(["acm", "allocator"]))
    for ax in box.axes:  # the groups once per panel, on the axis the panels share
        assert list(ax.get_xticks()) == list(range(1, n_groups + 1))
    for name, fig in zip(("box", "it"), drawn):
        assert misfits(fig) == [], name
        assert_nothing_clipped_or_overlapping(name, fig)
        data = (tmp_path / f"{name}.png").read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n", name


def test_a_box_figure_on_a_kept_figure_is_the_same_pixels(tmp_path: Path) -> None:
    from matplotlib.image import imread

    frame = _frame()
    report._box_figure(frame, "rms", tmp_path / "new.png", "t: RMS")
    pool = FigurePool()
    report._box_figure(_frame(scale=50.0), "peak", tmp_path / "other.png", "other", pool)
    report._box_figure(frame, "rms", tmp_path / "kept.png", "t: RMS", pool)
    a, b = imread(tmp_path / "new.png"), imread(tmp_path / "kept.png")
    assert a.shape == b.shape and np.array_equal(a, b), int((a != b).any(axis=-1).sum())


def test_a_box_layout_that_does_not_fit_is_laid_out_tightly(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                            caplog: pytest.LogCaptureFixture) -> None:
    """Margins too small for the tick labels and the panel titles: misfits names it, and tight_layout lays the
    figure out instead, which then fits."""
    caplog.set_level(logging.INFO, logger="ground.figure_layout")
    monkeypatch.setattr(report, "BOX_MARGINS", Margins(0.05, 0.05, 0.05, 0.05, 0.0, 0.0))
    drawn = _drawn(monkeypatch)
    report._box_figure(_frame(), "rms", tmp_path / "box.png", "t: RMS")
    assert [r.getMessage().split(";")[1].strip() for r in caplog.records] == ["laid out by tight_layout"]
    (fig,) = drawn
    assert misfits(fig) == []
    assert_nothing_clipped_or_overlapping("box", fig)


def test_preload_starts_one_thread_and_the_report_waits_for_it() -> None:
    report.preload()
    first = report._preload_thread
    report.preload()
    assert report._preload_thread is first
    report._wait_for_preload()
    assert first is not None and not first.is_alive()

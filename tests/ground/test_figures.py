"""Figures on synthetic data: every PNG is written, non-trivial, for one run and for a comparison."""

from __future__ import annotations

from pathlib import Path

from ground.analysis import load_truth, read_flight_log
from ground.figures import RunData, write_figures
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
    real_save = figures._save

    def save(fig, path, top=None):  # noqa: ANN001, ANN202
        kept[path.name] = fig
        fig.canvas.draw()  # text positions settle as in the PNG
        return real_save(fig, path, top)

    monkeypatch.setattr(figures, "_save", save)
    write_figures(runs, PAPER, tmp_path, title="syn", prefix=prefix, events=events)
    return kept


def test_event_markers_on_every_time_axis(tmp_path: Path, monkeypatch) -> None:  # noqa: ANN001
    write_synthetic_tlog(tmp_path / "f.tlog", 120)
    write_synthetic_truth(tmp_path / "t.npy", 120)
    flight = read_flight_log(tmp_path / "f.tlog", 4)
    truth = load_truth(tmp_path / "t.npy")
    events = [(0.5, "position h 1010 m; pitch 2 deg"), (0.8, "thrust 1 off")]
    figs = _captured(monkeypatch, tmp_path, [RunData("ca2", flight, truth)], events)
    assert sorted(figs) == sorted(NAMES)
    for name, fig in figs.items():
        for ax in fig.axes:
            verticals = {round(line.get_xdata()[0], 6) for line in ax.get_lines()
                         if len(set(map(float, line.get_xdata()))) == 1 and line.get_linestyle() == ":"}
            assert {0.5, 0.8} <= verticals, (name, ax.get_ylabel())
            texts = [t.get_text() for t in ax.texts]
            assert " 0.5 s: position h 1010 m; pitch 2 deg" in texts and " 0.8 s: thrust 1 off" in texts, name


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


def test_event_markers_of_acm1() -> None:
    from ground.acm import load_acm
    from ground.figures import event_markers

    markers = event_markers(load_acm(Path(__file__).resolve().parents[2] / "configs" / "acm" / "acm1.toml"))
    assert [t for t, _ in markers] == [5.0, 45.0]
    assert markers[0][1] == "position h 1050 m; pitch 5 deg"

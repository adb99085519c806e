"""``DIR/report.md`` and its figures (``DIR/figures/*.png``), with ``DIR/verdict.json``, from a campaign's rows.

- the verdict first (:mod:`ground.campaign.verdict`, :mod:`ground.campaign.ranking`): the overall ranking, per
  metric the medians and the paired comparisons with the reference allocator, the success rates with their
  Wilson intervals; then the failures attributed to their causes and draws;
- success rate and violations per ACM and allocator (a table);
- per ACM and allocator, the distribution of each tracking error over the runs (box plots of the RMS and of the
  peak of reference - actual, one panel per channel; angles in degrees);
- the CA-iteration histogram (the largest number of active-set iterations in one step of each run, per
  allocator; i_max = 10 is the budget);
- the worst runs (at most a third of the runs, at most 10), each with the exact ``vtol-sim run`` command that reproduces it. Worst first: failed and
  timed-out runs, then those that failed ``--check``, then by the sum over the six channels of the run's RMS
  tracking error divided by the campaign's median RMS of that channel (docs/decisions/ground.md GND-24).

matplotlib (Agg) and pandas are imported when the report is written, not before, or while the runs fly: a
campaign calls :func:`preload` before its cluster starts, and the thread it starts imports pandas and pyarrow (for
the first table, written once the cluster is up), scipy.stats and matplotlib and draws one throw-away figure
(fonts, text layout) while the main process waits for the cluster and the runs; :func:`write_report` waits for
that thread before it imports or draws anything. Nothing the table or the report holds depends on it.
"""

from __future__ import annotations

import math
import threading
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

from ground.campaign.execute import COMMAND_NAME
from ground.campaign.output import atomic_write, output_errors, write_text
from ground.campaign.ranking import failure_lines, ranking_lines
from ground.campaign.plan import PlannedRun
from ground.campaign.results import CSV_NAME, PARQUET_NAME, table
from ground.campaign.spec import Campaign
from ground.campaign.verdict import DEFAULT_METRICS, VERDICT_NAME, verdict, write_verdict
from ground.figure_layout import Margins
from ground.flightlog import CHANNELS, CHANNEL_SCALE, CHANNEL_UNITS

if TYPE_CHECKING:
    import matplotlib.axes
    import matplotlib.figure
    import pandas

    from ground.figure_layout import FigurePool

__all__ = ["write_report", "worst_runs", "REPORT_NAME", "FIGURES"]

REPORT_NAME = "report.md"
FIGURES = ("tracking_rms.png", "tracking_peak.png", "ca_iterations.png")
N_WORST = 10
DPI = 100
BOX_MARGINS = Margins(left_in=0.75, right_in=0.15, bottom_in=0.5, column_gap_in=0.75, row_gap_in=0.5, top_gap_in=0.45)
"""The box figures' fixed layout (docs/decisions/ground.md GND-8): y tick labels of up to 6 characters left of
each panel, two lines of 7 pt group names under the bottom row, a panel title and the top y tick label's upper
half over each panel."""
ITERATION_MARGINS = Margins(left_in=0.8, right_in=0.2, bottom_in=0.6, column_gap_in=0.0, row_gap_in=0.0,
                            top_gap_in=0.2)
"""The iteration histogram's: the y label and integer ticks on the left, the x label under it."""
STATUS_RANK = {"failed": 0, "timeout": 0, "check_failed": 1, "ok": 2}


PRELOAD_WAIT_S = 120.0
_preload_thread: threading.Thread | None = None


def _preload_imports() -> None:
    import io

    import pandas  # noqa: F401 - the campaign's first table (ground.campaign.results), then the report's
    import pandas.io.formats.csvs  # noqa: F401 - what to_csv and to_parquet import on their first call
    import pandas.io.parquet  # noqa: F401
    import pyarrow.parquet  # noqa: F401
    import matplotlib.ticker  # noqa: F401
    import scipy.stats  # noqa: F401 - the verdict's norm, wilcoxon and rankdata
    from PIL import Image

    import ground.styles  # noqa: F401
    from ground.figure_layout import grid_figure, misfits

    fig, ax = grid_figure(1, 1, (2.0, 2.0), kind="warm-up", dpi=DPI)  # what the figures below import and draw
    ax.boxplot([[0.0, 1.0, 2.0]], tick_labels=["x\ny"], patch_artist=True)
    ax.set_title("warm [m]")
    fig.suptitle("warm")
    fig.canvas.draw()
    misfits(fig)
    width_px, height_px = fig.canvas.get_width_height()
    image = Image.frombuffer("RGBA", (width_px, height_px), fig.canvas.buffer_rgba(), "raw", "RGBA", 0, 1)
    image.convert("RGB").save(io.BytesIO(), format="png")


def _preload_quietly() -> None:
    try:
        _preload_imports()
    except Exception:  # noqa: BLE001 - only a head start: write_report imports (and fails) for itself
        pass


def preload() -> None:
    """Start importing (and warming) what :func:`write_report` needs in a daemon thread, at most once; call it
    where the main thread has done its own imports and will only wait (the runs flying)."""
    global _preload_thread
    if _preload_thread is None:
        _preload_thread = threading.Thread(target=_preload_quietly, name="report-preload", daemon=True)
        _preload_thread.start()


def _wait_for_preload() -> None:
    if _preload_thread is not None:
        _preload_thread.join(PRELOAD_WAIT_S)

def _count(n: int, noun: str) -> str:
    """``n noun``, the noun in the plural unless n is 1."""
    return f"{n} {noun}" if n == 1 else f"{n} {noun}s"


def _error_column(channel: str, stat: str) -> str:
    return f"summary.tracking_error_si.{channel}.{stat}"


def worst_runs(frame: "pandas.DataFrame", n: int | None = None) -> "pandas.DataFrame":
    """The ``n`` worst rows (default: a third of the runs, at most N_WORST) with their ``score`` (see the module
    docstring), worst first."""
    n = min(N_WORST, len(frame) // 3) if n is None else n
    frame = frame.copy()
    score = frame["status"].map(lambda s: 0.0).astype(float)
    for channel in CHANNELS:
        column = _error_column(channel, "rms")
        if column not in frame:
            continue
        values = frame[column].astype(float)
        median = values.median()
        if math.isfinite(median) and median > 0.0:
            score = score + (values / median).fillna(0.0)
    frame["score"] = score
    frame["rank"] = frame["status"].map(STATUS_RANK)
    return frame.sort_values(["rank", "score", "run_id"], ascending=[True, False, True]).head(n)


def _groups(frame: "pandas.DataFrame") -> list[tuple[str, str]]:
    seen: list[tuple[str, str]] = []
    for acm, allocator in zip(frame["acm"], frame["allocator"]):
        if (acm, allocator) not in seen:
            seen.append((acm, allocator))
    return seen


def _box_axes(ax: "matplotlib.axes.Axes", frame: "pandas.DataFrame", column: str, scale: float) -> None:
    """One box per ACM and allocator, each in its allocator's colour (ground.styles.allocator_colour)."""
    from ground.styles import allocator_colour

    data, labels, colours = [], [], []
    for acm, allocator in _groups(frame):
        rows = frame[(frame["acm"] == acm) & (frame["allocator"] == allocator)]
        values = rows[column].dropna().astype(float) * scale if column in rows else []
        data.append(list(values))
        labels.append(f"{Path(acm).stem}\n{allocator}")
        colours.append(allocator_colour(allocator))
    # The ticks set here, not by boxplot: it appends its positions to the axis's ticks, and the panels share the
    # axis (each panel's call would add the groups once more, and a kept figure's once again).
    positions = range(1, len(data) + 1)
    boxes = ax.boxplot([d if d else [math.nan] for d in data], positions=positions, patch_artist=True,
                       manage_ticks=False)
    ax.set_xticks(positions, labels)
    ax.set_xlim(0.5, len(data) + 0.5)
    for box, colour in zip(boxes["boxes"], colours):
        box.set_facecolor(colour)
        box.set_alpha(0.6)


def _box_figure(frame: "pandas.DataFrame", stat: str, path: Path, title: str, pool: "FigurePool | None" = None) -> None:
    """The six channels' box plots of ``stat``, one panel each, the groups named under the bottom row only (every
    panel has the same groups): on ``pool``'s kept figure of this size when it has one."""
    from ground.figure_layout import grid_figure

    groups = _groups(frame)
    fig, axes = grid_figure(2, 3, (4.0 + 1.2 * len(groups), 7.0), kind="campaign box plots", squeeze=False,
                            pool=pool, dpi=DPI)
    for ax, channel in zip(axes.flat, CHANNELS):
        _box_axes(ax, frame, _error_column(channel, stat), CHANNEL_SCALE[channel])
        ax.set_title(f"{channel} {stat} [{CHANNEL_UNITS[channel]}]")
        ax.tick_params(axis="x", labelsize=7)
        ax.grid(True, axis="y", alpha=0.3)
    _write(fig, title, path, BOX_MARGINS, pool)


def _write(fig: "matplotlib.figure.Figure", title: str, path: Path, margins: Margins,
           pool: "FigurePool | None") -> None:
    """Title, fixed layout and one draw (ground.figure_layout.write_titled, docs/decisions/ground.md GND-8), written
    atomically; the figure back to ``pool``."""
    from ground.figure_layout import write_titled

    try:
        atomic_write(path, lambda tmp: write_titled(fig, title, tmp, margins))
    finally:
        if pool is not None:
            pool.give_back(fig)


def _iteration_axes(ax: "matplotlib.axes.Axes", frame: "pandas.DataFrame") -> None:
    """Runs per largest iteration count, a bar per allocator in its colour; integer ticks on both axes."""
    import numpy as np
    from matplotlib.ticker import MaxNLocator

    from ground.styles import allocator_colour

    column = "summary.max_ca_iterations"
    allocators = list(dict.fromkeys(frame["allocator"]))
    values = frame[column].dropna().astype(int) if column in frame else []
    top = int(max(values, default=0))
    edges = np.arange(-0.5, top + 1.5, 1.0)  # one bin per integer count
    width = 0.8 / max(len(allocators), 1)
    for i, allocator in enumerate(allocators):
        rows = frame[frame["allocator"] == allocator]
        counts, _ = np.histogram(rows[column].dropna().astype(int) if column in rows else [], bins=edges)
        ax.bar(np.arange(top + 1) - 0.4 + width * (i + 0.5), counts, width=width, label=allocator,
               color=allocator_colour(allocator))
    ax.set_xticks(range(top + 1))
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))  # runs are counted: no half runs on the axis


def _iteration_figure(frame: "pandas.DataFrame", path: Path, title: str) -> None:
    from ground.figure_layout import grid_figure

    fig, ax = grid_figure(1, 1, (7.0, 4.0), kind="campaign iterations", dpi=DPI)
    _iteration_axes(ax, frame)
    ax.set_xlabel("largest CA iterations in one 10 ms step (per run)")
    ax.set_ylabel("runs")
    ax.legend()
    ax.grid(True, axis="y", alpha=0.3)
    _write(fig, title, path, ITERATION_MARGINS, None)


def _success_table(frame: "pandas.DataFrame") -> list[str]:
    import pandas as pd

    lines = ["| ACM | allocator | runs | ok | check_failed | failed | timeout | success | violations cmd / truth "
             "| runs with a violation | final targets met |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for acm, allocator in _groups(frame):
        rows = frame[(frame["acm"] == acm) & (frame["allocator"] == allocator)]
        counts = {s: int((rows["status"] == s).sum()) for s in ("ok", "check_failed", "failed", "timeout")}

        def total(column: str) -> int:
            return int(rows[column].fillna(0).sum()) if column in rows else 0

        violated = int((rows.get("summary.violations.total", pd.Series(dtype=float)).fillna(0) > 0).sum())
        final = int((rows.get("summary.final.ok", pd.Series(dtype=object)) == True).sum())  # noqa: E712
        flown = counts["ok"] + counts["check_failed"]
        lines.append(f"| {acm} | {allocator} | {len(rows)} | {counts['ok']} | {counts['check_failed']} | "
                     f"{counts['failed']} | {counts['timeout']} | {100.0 * counts['ok'] / len(rows):.0f} % | "
                     f"{total('summary.violations.tlog_commands.total')} / "
                     f"{total('summary.violations.truth_positions.total')} | {violated} | {final} / {flown} |")
    return lines


def _median_table(frame: "pandas.DataFrame") -> list[str]:
    head = " | ".join(f"{c} rms / peak [{CHANNEL_UNITS[c]}]" for c in CHANNELS)
    lines = [f"| ACM | allocator | {head} |", "|---|---|" + "---|" * len(CHANNELS)]
    for acm, allocator in _groups(frame):
        rows = frame[(frame["acm"] == acm) & (frame["allocator"] == allocator)]
        cells = []
        for channel in CHANNELS:
            pair = []
            for stat in ("rms", "peak"):
                column = _error_column(channel, stat)
                median = rows[column].astype(float).median() if column in rows else math.nan
                pair.append("-" if not math.isfinite(median) else f"{median * CHANNEL_SCALE[channel]:.3g}")
            cells.append(" / ".join(pair))
        lines.append(f"| {acm} | {allocator} | " + " | ".join(cells) + " |")
    return lines


def write_report(campaign: Campaign, runs: Sequence[PlannedRun], rows: list[dict[str, object]], out_dir: Path) -> Path:
    """Write ``report.md``, ``figures/*.png`` and ``verdict.json`` into ``out_dir``, each atomically; returns the
    report's path. Raises CampaignOutputError (:mod:`ground.campaign.output`) naming a file it cannot write."""
    _wait_for_preload()
    figures = out_dir / "figures"
    with output_errors(figures):
        figures.mkdir(parents=True, exist_ok=True)
    path = out_dir / REPORT_NAME
    counts = {s: sum(1 for r in rows if r["status"] == s) for s in ("ok", "check_failed", "failed", "timeout")}
    lines = [f"# Campaign {campaign.name}", "",
             f"{len(runs)} runs planned ({_count(len(campaign.acms), 'ACM')} x {_count(len(campaign.allocators), 'allocator')}"
             f" x {_count(campaign.seeds, 'seed')} x (1 + {_count(len(campaign.failures), 'failure')})); {len(rows)} ended: "
             + ", ".join(f"{v} {k}" for k, v in counts.items()) + ".",
             f"Every row is in `{PARQUET_NAME}` and `{CSV_NAME}`, the verdict in `{VERDICT_NAME}`; "
             f"`runs/RUN_ID/{COMMAND_NAME}` reproduces a run.", ""]
    if not rows:
        with output_errors(out_dir / VERDICT_NAME):
            (out_dir / VERDICT_NAME).unlink(missing_ok=True)
        write_text(path, "\n".join(lines + ["No run has ended yet.", ""]))
        return path
    frame = table(rows)
    flown = frame[frame["status"].isin(("ok", "check_failed"))]
    tree = verdict(frame, campaign=campaign.name, allocators=campaign.allocators,
                   reference=campaign.reference or None, metrics=campaign.metrics or DEFAULT_METRICS)
    write_verdict(out_dir, tree)
    lines += ranking_lines(tree) + failure_lines(frame)
    lines += ["## Success rate and violations", "",
              "success = status ok (flown, and `--check` found no constraint violation, no missed final target, "
              "no rejected setpoint); violations are summed over the runs (commands in the tlog / the plant's "
              "actual positions).", ""]
    lines += _success_table(frame) + [""]
    if len(flown):
        from ground.figure_layout import FigurePool

        pool = FigurePool()  # the second box figure is drawn on the first's Axes
        _box_figure(flown, "rms", figures / FIGURES[0], f"{campaign.name}: RMS tracking error (reference - actual)",
                    pool)
        _box_figure(flown, "peak", figures / FIGURES[1], f"{campaign.name}: peak tracking error", pool)
        _iteration_figure(flown, figures / FIGURES[2], f"{campaign.name}: CA iterations (i_max = 10)")
        lines += ["## Tracking errors", "",
                  "Each box holds the runs of one ACM and allocator (all seeds and failures); the medians:", ""]
        lines += _median_table(flown) + ["", f"![RMS tracking errors](figures/{FIGURES[0]})", "",
                                          f"![Peak tracking errors](figures/{FIGURES[1]})", "",
                                          "## CA iterations", "", f"![CA iterations](figures/{FIGURES[2]})", ""]
    worst = worst_runs(frame)
    lines += [f"## The {len(worst)} worst runs", "",
              "Failed and timed-out runs first, then those that failed `--check`, then by the sum over the six "
              "channels of the RMS tracking error relative to the campaign's median.", ""]
    for i, (_, row) in enumerate(worst.iterrows(), start=1):
        command = (out_dir / "runs" / str(row["run_id"]) / COMMAND_NAME)
        text = command.read_text().strip() if command.is_file() else "(no command recorded)"
        t_fail = row.get("failure.t_s")
        when = f" at {t_fail:g} s" if isinstance(t_fail, float) and math.isfinite(t_fail) else ""
        lines += [f"{i}. `{row['run_id']}`: {row['status']}, score {row['score']:.3g}; {row['acm']} / "
                  f"{row['allocator']}, seed {row['seed']}, failure {row['failure']}{when}"]
        error = str(row["error"]) if isinstance(row["error"], str) and row["error"] else ""
        if error:
            lines += ["", "   ```", *[f"   {line}" for line in error.splitlines()[:8]], "   ```"]
        lines += ["", "   ```", f"   {text}", "   ```", ""]
    write_text(path, "\n".join(lines) + "\n")
    return path

"""A run and a comparison of ``vtol-sim``: fly (:mod:`ground.flight`), analyse into ``summary.json``
(:mod:`ground.analysis`) and ``details.txt`` (:mod:`ground.table`), and draw (:mod:`ground.figures`), one method or
several on shared axes (their plants and FCSs forked by one warm start server: :func:`_warm_start`)."""

from __future__ import annotations

import contextlib
import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Sequence, TextIO

from ground.acm import REPO_ROOT, Acm, load_vehicle_limits
from plumbing import warm_start
from plumbing.vehicle import VehicleFile
from ground.analysis import RunSummary, summarise, write_summary_json
from ground.figures import FigurePool, RunData, event_markers, write_figures
from plumbing.control_period import CONTROL_PERIOD_S
from ground.flight import FlightRecord, fly
from ground.flightlog import AnalysisError, mask_untracked_references, read_flight_log
from ground.launch import WARM_PRELOAD, OutputError, PortBusy, SimError, SimSettings, _output_errors, as_run_error
from ground.link_messages import LinkError
from ground.outdir import OutDirLock
from ground.table import DETAILS_FILE, format_details
from ground.procs import ProcessCrashed, child_env
from ground.truthlog import load_truth

LOG = logging.getLogger(__name__)


@dataclass(frozen=True)
class RunOutcome:
    """One run: its record, its summary, and its summary.json as written (the summary with the run's ``run``
    block: its timing, seed, files and links)."""

    method: str
    record: FlightRecord
    summary: RunSummary
    data: RunData
    summary_json: dict[str, object]


# ---------------------------------------------------------------------------------------------- analysis
def analyse(acm: Acm, method: str, vehicle: VehicleFile, record: FlightRecord,
            settings: SimSettings = SimSettings()) -> tuple[RunSummary, RunData, dict[str, object]]:
    """Summary, figure data and summary.json (written into its directory) of one recorded flight."""
    flight = mask_untracked_references(read_flight_log(record.tlog, 2 * vehicle.n_thrusters), acm)
    truth = load_truth(record.truth)
    summary = summarise(acm=acm, method=method, vehicle=vehicle, flight=flight, truth=truth,
                        truth_override=settings.truth_override is not None)
    payload = summary.to_json()
    payload["run"] = {"instance": record.instance, "wall_s": record.wall_s, "sim_s": record.sim_s,
                      **run_timing(record),
                      "seed": settings.seed,
                      "truth_override": str(settings.truth_override) if settings.truth_override else None,
                      "sensors": str(settings.sensors) if settings.sensors else None,
                      "link": {"datagrams_received": record.link.datagrams_received,
                               "packets_received": record.link.packets_received,
                               "packets_sent": record.link.packets_sent,
                               "lost_packets": record.link.lost_packets,
                               "bad_datagrams": record.link.bad_datagrams,
                               "tlog_records": record.link.tlog_records,
                               "foreign_packets": record.link.foreign_packets,
                               "unsigned_packets": record.link.unsigned_packets,
                               "bad_signature_packets": record.link.bad_signature_packets,
                               "replayed_packets": record.link.replayed_packets,
                               "rejected_packets": record.link.rejected_packets},
                      "fcs_links": record.process_links.get("fcs", {}),
                      "plant_link": record.process_links.get("sitl", {})}
    write_summary_json(record.out_dir / "summary.json", payload)
    (record.out_dir / DETAILS_FILE).write_text(format_details([summary]))
    return summary, RunData(label=method, flight=flight, truth=truth), payload


def run_timing(record: FlightRecord) -> dict[str, float | int | None]:
    """summary.json's timing of a run, the flight measured from arm (the launch, i.e. process start-ups and the
    FCS's handshake, is ``launch_to_arm_s`` alone): ``steps`` the FCS flew (first step at t = 0),
    ``steps_per_s`` and ``real_time_factor`` (simulated over wall seconds) over ``flight_wall_s``."""
    steps = round(record.sim_s / CONTROL_PERIOD_S) + 1
    flying = record.flight_wall_s > 0
    return {"launch_to_arm_s": record.arm_wall_s, "flight_wall_s": record.flight_wall_s, "steps": steps,
            "steps_per_s": steps / record.flight_wall_s if flying else None,
            "real_time_factor": record.sim_s / record.flight_wall_s if flying else None}


def run_one(acm: Acm, method: str, out_dir: Path, *, vehicle_file: Path | None = None,
            settings: SimSettings = SimSettings(), figures: bool = True,
            stderr: TextIO | None = None, figure_pool: FigurePool | None = None) -> RunOutcome:
    """Fly, analyse and (optionally) draw one run into ``out_dir`` (on ``figure_pool``'s kept figures: a compare
    draws its runs' and its own figures on one pool; by default the run's own)."""
    vehicle_path = Path(vehicle_file) if vehicle_file is not None else acm.vehicle_file
    vehicle = load_vehicle_limits(vehicle_path)
    record = fly(acm, method, out_dir, vehicle_file=vehicle_path, settings=settings, stderr=stderr)
    with _output_errors(out_dir / "summary.json"):
        summary, data, summary_json = analyse(acm, method, vehicle, record, settings)
        if figures:
            write_figures([data], vehicle, out_dir, title=f"{acm.name} {method}", events=event_markers(acm),
                          pool=figure_pool if figure_pool is not None else FigurePool())
    return RunOutcome(method=method, record=record, summary=summary, data=data, summary_json=summary_json)


@contextlib.contextmanager
def _warm_start(wanted: bool) -> Iterator[None]:
    """For several runs in a row: their plants and FCSs forked by one warm start server (plumbing/warm_start.py),
    unless one is already named (a campaign's), ``VTOL_COLD_START`` is set, or it cannot start (logged)."""
    if not wanted or os.environ.get(warm_start.ENV) or warm_start.cold_start_requested():
        yield
        return
    try:
        server = warm_start.WarmServer(WARM_PRELOAD, env=child_env(), cwd=REPO_ROOT)
    except OSError as exc:
        LOG.warning("no warm start (%s): every run starts its plant and FCS afresh", exc)
        yield
        return
    os.environ[warm_start.ENV] = server.socket_path
    try:
        yield
    finally:
        os.environ.pop(warm_start.ENV, None)
        server.close()


def compare(acm: Acm, methods: Sequence[str], out_dir: Path, *, vehicle_file: Path | None = None,
            settings: SimSettings = SimSettings(), figures: bool = True,
            stderr: TextIO | None = None) -> tuple[list[RunOutcome], dict[str, str]]:
    """Fly each method into ``out_dir/<method>``; shared-axes figures and one summary.json for all.

    A run that fails is reported (method -> reason) and the others still fly; Ctrl-C stops everything, and so do
    the failures that would fail every later run too (``out_dir`` locked or not writable, a busy port, an output
    that cannot be written, a process that says so: :func:`as_run_error`). ``out_dir`` is locked throughout.
    """
    vehicle_path = Path(vehicle_file) if vehicle_file is not None else acm.vehicle_file
    vehicle = load_vehicle_limits(vehicle_path)
    outcomes: list[RunOutcome] = []
    failures: dict[str, str] = {}
    pool = FigurePool()
    with OutDirLock(out_dir), _warm_start(len(methods) > 1):
        for method in methods:
            try:
                outcomes.append(run_one(acm, method, out_dir / method, vehicle_file=vehicle_path,
                                        settings=settings, figures=figures, stderr=stderr, figure_pool=pool))
            except (ProcessCrashed, LinkError, SimError, AnalysisError) as exc:
                fatal = as_run_error(exc)
                if isinstance(fatal, (OutputError, PortBusy)):
                    raise fatal from exc
                failures[method] = str(exc)
                LOG.error("%s/%s failed: %s", acm.name, method, exc)
        with _output_errors(out_dir / "summary.json"):
            if figures and outcomes:
                write_figures([o.data for o in outcomes], vehicle, out_dir, title=f"{acm.name} compare",
                              prefix="compare_", events=event_markers(acm), pool=pool)
            payload = {
                "acm": acm.name,
                "vehicle": vehicle.name,
                "methods": list(methods),
                "runs": {o.method: o.summary_json for o in outcomes},  # each run's summary.json
                "failed": failures,
            }
            write_summary_json(out_dir / "summary.json", payload)
            (out_dir / DETAILS_FILE).write_text(format_details([o.summary for o in outcomes]))
    return outcomes, failures

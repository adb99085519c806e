"""Analysis of one flight: the tlog's telemetry and the plant's truth log -> the Table 5 summary.

The tlog is read by :mod:`ground.flightlog`, the truth log by :mod:`ground.truthlog`, and the metrics are
computed by :mod:`ground.metrics`; this module puts them together into a :class:`RunSummary`:

- tracking error per channel (x, h, vx, vz inertial NED; theta, q): RMS and peak of reference - actual;
- constraints activated (CA_WSET / CA_WRATE: which T_i / Gamma_i, position or rate bound, upper or lower);
- maximum CA iterations (CA_ITER);
- constraint violations, counted both from the commands in the tlog (ACTUATOR_OUTPUT_STATUS) and from the
  plant's truth log (commands applied and actual positions): position below u_min or above u_max, and rate
  |u_k - u_{k-1}| above rate dt (times the number of steps between two samples when telemetry was lost);
- the moment-priority check: while saturated, |M_c - M_achieved| (DEBUG_VECT TAU_C / TAU_A), split by whether
  the demanded moment alone was attainable within this step's position and rate bounds;
- the attainable set (:mod:`ground.attainability`): the share of steps whose demand increment was attainable, the
  attainable steps missed (and how many of them the linearisation alone explains), the largest missed errors;
- lost packets (MAVLink sequence gaps) and missing steps;
- the final-state check against the ACM's [final] targets;
- when the FCS flew on its estimator (ODOMETRY with covariances and DEBUG_FLOAT_ARRAY ``EKF_COV`` in the tlog) and
  a truth log exists: estimate - truth per state (RMS, peak), the NEES on [x, h, u, w, theta, q] against the
  two-sided 95 % chi-square(6) bounds, and the innovations the FCS rejected (NAMED_VALUE_INT ``EKF_REJ``).

Whenever a truth log exists, tracking is judged against the truth (the plant's state), not the FCS's telemetry
(which carries its estimate when it runs one).
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ground.acm import FAILURE_TYPES, Acm, FailureEvent
from ground.attainability import Attainability, attainability
from ground.constraints import ConstraintActivation, constraints_activated
from ground.flightlog import AnalysisError, FlightLog
from plumbing.control_period import CONTROL_PERIOD_S
from ground.metrics import (
    EstimationSummary,
    FinalCheck,
    LevelIterations,
    MomentPriority,
    TrackingError,
    Violations,
    count_violations,
    estimation_summary,
    final_checks,
    float32_tolerance,
    level_iterations,
    moment_priority,
    tracking_errors,
)
from ground.truthlog import TruthLog, _channels_of_states, truth_channels, truth_on_steps
from plumbing.vehicle import VehicleFile


# ---------------------------------------------------------------------------------------------- summary
# fcs/step/allocation.py's text: "<method> <reason> at step N (t=T s): last command held, fallback <name>"
_ALLOCATOR_FAULT = re.compile(r"FAULT SET ALLOCATOR_FAULT \([a-z]+\): (?P<method>\S+) (?P<reason>.*) at step "
                              r"(?P<step>\d+) \(t=(?P<t>[-0-9.]+) s\): last command held, fallback (?P<fallback>\S+)$")


@dataclass(frozen=True)
class RunKind:
    """What a run flew beside the nominal: the FCS on its estimator (a plant with sensors), a truth override
    (model mismatch), and how many failures its timeline injects (``fail`` events, the file's and ``--fail``'s)."""

    sensors: bool = False
    truth_override: bool = False
    failures: int = 0

    @property
    def label(self) -> str:
        """``nominal``, or e.g. ``sensors+truth+fail1``."""
        parts = (["sensors"] if self.sensors else []) + (["truth"] if self.truth_override else []) + (
            [f"fail{self.failures}"] if self.failures else [])
        return "+".join(parts) or "nominal"

    def to_json(self) -> dict:
        """JSON-ready."""
        return {"sensors": self.sensors, "truth_override": self.truth_override, "failures": self.failures,
                "label": self.label}


@dataclass(frozen=True)
class RunSummary:
    """Everything Table 5 (and a bit more) says about one run."""

    acm: str
    method: str
    vehicle: str
    duration_s: float
    samples: int
    tracking: tuple[TrackingError, ...]
    constraints: tuple[ConstraintActivation, ...]
    cartesian_constraints: tuple[ConstraintActivation, ...]  # CA1's solver bounds (CA_WSETC), else empty
    max_ca_iterations: int
    ca_iteration_limit_samples: int
    level_iterations: LevelIterations | None
    violations_tlog_commands: Violations
    violations_truth_commands: Violations | None
    violations_truth_positions: Violations | None
    moment: MomentPriority
    final: tuple[FinalCheck, ...]
    final_source: str
    lost_packets: int
    missing_steps: int
    duplicate_steps: int
    statustexts: tuple[str, ...]
    tolerance: tuple[float, ...]
    tracking_source: str = "tlog"                 # "truth" when a truth log existed
    estimation: EstimationSummary | None = None   # the FCS flew on its estimator and a truth log exists
    kind: RunKind = RunKind()
    attainable: Attainability | None = None       # None when the FCS sent no CA_ATTN

    @property
    def violations_total(self) -> int:
        """All violations counted (tlog commands + truth commands + truth positions)."""
        total = self.violations_tlog_commands.total
        for v in (self.violations_truth_commands, self.violations_truth_positions):
            if v is not None:
                total += v.total
        return total

    @property
    def final_ok(self) -> bool:
        """Every final target met."""
        return all(check.ok for check in self.final)

    @property
    def allocator_fault(self) -> dict | None:
        """The allocator's failure in flight, from the FCS's ALLOCATOR_FAULT STATUSTEXT (docs/allocators.md):
        ``method``, ``step``, ``t_s``, ``reason``, ``fallback``; None when it flew without one."""
        for text in self.statustexts:
            match = _ALLOCATOR_FAULT.match(text)
            if match is not None:
                return {"method": match["method"], "step": int(match["step"]), "t_s": float(match["t"]),
                        "reason": match["reason"], "fallback": match["fallback"]}
        return None

    @property
    def setpoints_rejected(self) -> int:
        """Setpoints the FCS rejected when they fell due (its STATUSTEXTs raising SETPOINT_REJECTED)."""
        return sum(1 for text in self.statustexts if text.startswith("FAULT SET SETPOINT_REJECTED"))

    def to_json(self) -> dict:
        """A JSON-ready view (plain types; angles in SI like every other value, units in the key names)."""
        def viol(v: Violations | None) -> dict | None:
            if v is None:
                return None
            return {"position": v.position, "rate": v.rate, "total": v.total,
                    "max_position_excess": v.max_position_excess, "max_rate_excess": v.max_rate_excess,
                    "per_actuator_position": list(v.per_actuator_position),
                    "per_actuator_rate": list(v.per_actuator_rate)}

        def num(value: float) -> float | None:
            return None if not math.isfinite(value) else value

        return {
            "acm": self.acm,
            "method": self.method,
            "vehicle": self.vehicle,
            "kind": self.kind.to_json(),
            "duration_s": self.duration_s,
            "samples": self.samples,
            "tracking_error_si": {t.channel: {"rms": num(t.rms), "peak": num(t.peak), "samples": t.samples}
                                  for t in self.tracking},
            "tracking_source": self.tracking_source,
            "estimation": None if self.estimation is None else self.estimation.to_json(),
            "constraints_activated": [_activation_json(c) for c in self.constraints],
            "cartesian_constraints_activated": [_activation_json(c) for c in self.cartesian_constraints],
            "max_ca_iterations": self.max_ca_iterations,
            "ca_iteration_limit_samples": self.ca_iteration_limit_samples,
            "strict_levels": None if self.level_iterations is None else {
                "samples": self.level_iterations.samples,
                "max_iterations": list(self.level_iterations.max_iterations),
                "mean_iterations": list(self.level_iterations.mean_iterations),
                "share_of_iterations": list(self.level_iterations.share),
            },
            "violations": {
                "tlog_commands": viol(self.violations_tlog_commands),
                "truth_commands": viol(self.violations_truth_commands),
                "truth_positions": viol(self.violations_truth_positions),
                "total": self.violations_total,
                "tolerance_si": list(self.tolerance),
            },
            "moment_priority": {
                "saturated_samples": self.moment.saturated_samples,
                "attainable_samples": self.moment.attainable_samples,
                "max_error_attainable_nm": num(self.moment.max_error_attainable_nm),
                "rms_error_attainable_nm": num(self.moment.rms_error_attainable_nm),
                "max_error_saturated_nm": num(self.moment.max_error_saturated_nm),
                "max_fz_error_saturated_n": num(self.moment.max_fz_error_saturated_n),
                "max_fx_error_saturated_n": num(self.moment.max_fx_error_saturated_n),
            },
            "final": {
                "source": self.final_source,
                "ok": self.final_ok,
                "checks": [{"channel": c.channel, "target": c.target, "actual": num(c.actual),
                            "tolerance": c.tolerance, "ok": c.ok} for c in self.final],
            },
            "attainable": None if self.attainable is None else self.attainable.to_json(),
            "setpoints_rejected": self.setpoints_rejected,
            "allocator_fault": self.allocator_fault,
            "lost_packets": self.lost_packets,
            "missing_steps": self.missing_steps,
            "duplicate_steps": self.duplicate_steps,
            "statustexts": list(self.statustexts),
        }


def _activation_json(c: ConstraintActivation) -> dict:
    return {"actuator": c.actuator, "name": c.name, "side": c.side, "kind": c.kind, "label": c.label,
            "symbol": c.symbol, "symbol_text": c.symbol_text, "samples": c.samples, "first_t_s": c.first_t_s,
            "last_t_s": c.last_t_s, "intervals_s": [list(pair) for pair in c.intervals]}


def summary_from_json(payload: dict) -> RunSummary:
    """The :class:`RunSummary` of a ``summary.json`` (``RunSummary.to_json()``, its ``run`` section ignored), e.g. to
    print the table of runs flown earlier. Nulls (non-finite values) come back as NaN."""
    def num(value: float | None) -> float:
        return math.nan if value is None else float(value)

    def viol(v: dict | None) -> Violations | None:
        if v is None:
            return None
        return Violations(position=v["position"], rate=v["rate"], max_position_excess=v["max_position_excess"],
                          max_rate_excess=v["max_rate_excess"], per_actuator_position=tuple(v["per_actuator_position"]),
                          per_actuator_rate=tuple(v["per_actuator_rate"]))

    def activations(items: list[dict], space: str) -> tuple[ConstraintActivation, ...]:
        return tuple(ConstraintActivation(actuator=c["actuator"], name=c["name"], side=c["side"], kind=c["kind"],
                                          samples=c["samples"], first_t_s=c["first_t_s"], last_t_s=c["last_t_s"],
                                          symbol=c["symbol"], symbol_text=c["symbol_text"], space=space,
                                          intervals=tuple((a, b) for a, b in c["intervals_s"])) for c in items)

    levels, moment, est, kind = (payload["strict_levels"], payload["moment_priority"], payload["estimation"],
                                 payload["kind"])
    violations = payload["violations"]
    return RunSummary(
        acm=payload["acm"], method=payload["method"], vehicle=payload["vehicle"], duration_s=payload["duration_s"],
        samples=payload["samples"],
        tracking=tuple(TrackingError(channel=c, rms=num(t["rms"]), peak=num(t["peak"]), samples=t["samples"])
                       for c, t in payload["tracking_error_si"].items()),
        constraints=activations(payload["constraints_activated"], "actuator"),
        cartesian_constraints=activations(payload["cartesian_constraints_activated"], "cartesian"),
        max_ca_iterations=payload["max_ca_iterations"],
        ca_iteration_limit_samples=payload["ca_iteration_limit_samples"],
        level_iterations=None if levels is None else LevelIterations(
            samples=levels["samples"], max_iterations=tuple(levels["max_iterations"]),
            mean_iterations=tuple(levels["mean_iterations"]), share=tuple(levels["share_of_iterations"])),
        violations_tlog_commands=viol(violations["tlog_commands"]),
        violations_truth_commands=viol(violations["truth_commands"]),
        violations_truth_positions=viol(violations["truth_positions"]),
        moment=MomentPriority(**{key: num(value) if key.endswith(("_nm", "_n")) else value
                                 for key, value in moment.items()}),
        final=tuple(FinalCheck(channel=c["channel"], target=c["target"], actual=num(c["actual"]),
                               tolerance=c["tolerance"]) for c in payload["final"]["checks"]),
        final_source=payload["final"]["source"],
        lost_packets=payload["lost_packets"], missing_steps=payload["missing_steps"],
        duplicate_steps=payload["duplicate_steps"], statustexts=tuple(payload["statustexts"]),
        tolerance=tuple(violations["tolerance_si"]), tracking_source=payload["tracking_source"],
        estimation=None if est is None else EstimationSummary(
            samples=est["samples"], rms={k: num(v) for k, v in est["rms_si"].items()},
            peak={k: num(v) for k, v in est["peak_si"].items()}, nees_inside_fraction=num(est["nees_inside_fraction"]),
            nees_median=num(est["nees_median"]), innovations_rejected=est["innovations_rejected"]),
        kind=RunKind(sensors=kind["sensors"], truth_override=kind["truth_override"], failures=kind["failures"]),
        attainable=None if payload.get("attainable") is None else Attainability.from_json(payload["attainable"]),
    )


def summarise(
    *,
    acm: Acm,
    method: str,
    vehicle: VehicleFile,
    flight: FlightLog,
    truth: TruthLog | None,
    lost_packets: int | None = None,
    truth_override: bool = False,
) -> RunSummary:
    """Compute the run summary. ``lost_packets`` overrides the tlog's own sequence-gap count (e.g. the link's,
    which also saw packets it could not record); ``truth_override``: the plant flew a truth override (the run's
    kind, :class:`RunKind`, with the estimator seen in the tlog and the failures in the ACM's timeline)."""
    m = 2 * vehicle.n_thrusters
    if flight.n_actuators != m:
        raise AnalysisError(f"telemetry has {flight.n_actuators} actuators, vehicle {vehicle.name} has {m}")
    tol = float32_tolerance(vehicle.u_min, vehicle.u_max)
    # Commands are held to the limits always, also for failed actuators (the allocator's guarantee).
    v_tlog = count_violations(flight.u_cmd, flight.step, vehicle.u_min, vehicle.u_max, vehicle.rate_limit, tol)
    v_truth_cmd = v_truth_pos = None
    final_source = "tlog"
    channels = flight.actual
    tracked = flight.actual
    estimation = None
    if truth is not None:
        if truth.actuator_command.shape[1] != m:
            raise AnalysisError(f"truth log has {truth.actuator_command.shape[1]} actuators, vehicle has {m}")
        truth_step = np.round(truth.time_s / CONTROL_PERIOD_S).astype(np.int64)
        v_truth_cmd = count_violations(truth.actuator_command, truth_step, vehicle.u_min, vehicle.u_max,
                                       vehicle.rate_limit, tol)
        failed = truth.failure_code != 0
        v_truth_pos = count_violations(truth.actuator_position, truth_step, vehicle.u_min, vehicle.u_max,
                                       vehicle.rate_limit, tol, exclude=failed)
        channels = truth_channels(truth)
        final_source = "truth"
        state, _ = truth_on_steps(truth, flight.step)
        tracked = _channels_of_states(state)
        estimation = estimation_summary(flight, truth)
    valid_iter = flight.ca_iter[flight.ca_iter >= 0]
    actuator_bounds, cartesian_bounds = constraints_activated(
        flight.t_s, flight.ca_wset, flight.ca_wrate, vehicle.thruster_names, vehicle.position_x_m, flight.ca_wsetc)
    # CA_ITER_LIMIT is fault bit 1 (docs/architecture.md §6).
    at_limit = int(np.sum((flight.faults >= 0) & ((flight.faults & 0b10) != 0)))
    return RunSummary(
        acm=acm.name,
        method=method,
        vehicle=vehicle.name,
        duration_s=acm.duration_s,
        samples=int(flight.step.size),
        tracking=tracking_errors(flight.reference, tracked),
        constraints=actuator_bounds,
        cartesian_constraints=cartesian_bounds,
        max_ca_iterations=int(valid_iter.max()) if valid_iter.size else -1,
        ca_iteration_limit_samples=at_limit,
        level_iterations=level_iterations(flight.ca_iterl),
        violations_tlog_commands=v_tlog,
        violations_truth_commands=v_truth_cmd,
        violations_truth_positions=v_truth_pos,
        moment=moment_priority(flight, vehicle),
        final=final_checks(acm.final, channels),
        final_source=final_source,
        lost_packets=flight.lost_packets if lost_packets is None else lost_packets,
        missing_steps=flight.missing_steps,
        duplicate_steps=flight.duplicate_steps,
        statustexts=flight.statustexts,
        tolerance=tuple(float(t) for t in tol),
        tracking_source=final_source,
        estimation=estimation,
        kind=RunKind(sensors=flight.estimate is not None, truth_override=truth_override,
                     failures=sum(1 for e in acm.events if isinstance(e, FailureEvent)
                                  and e.failure_type != FAILURE_TYPES["ok"])),
        attainable=attainability(flight),
    )


def write_summary_json(path: str | Path, payload: dict) -> None:
    """Write a summary (``RunSummary.to_json()`` or a compare payload) as indented JSON."""
    Path(path).write_text(json.dumps(payload, indent=2, allow_nan=False) + "\n")

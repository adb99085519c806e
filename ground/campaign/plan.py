"""The runs of a campaign: acms x allocators x seeds x (1 + failures), each with a stable ``run_id``, its seeded
draws, the file contents its task carries and the ``vtol-sim run`` command that reproduces it.

Draws: a run's seed material is (campaign name, ACM reference, seed index, failure index), never the allocator,
so every allocator flies the same truth override and failure time. Each drawn quantity has its own stream
(SHA-256 of the material and the quantity's name seeds a numpy Generator), so adding a ``[mismatch]`` key leaves
the other draws as they were. ``draw_seed`` (32 bits of the same hash) is the run's ``vtol-sim run --seed``: with
``sensors``, the seed of the plant's sensor noise.

``run_id`` = ``<acm file stem>-<allocator>-s<seed>-<nofail|f<failure index>>-<8 hex>``: readable, and the hash
covers everything the run depends on (campaign name, ACM reference, allocator, seed, failure scenario, mismatch
ranges, sensors, and the contents of the ACM, vehicle and FCS config files), so ``--resume`` never keeps a result
of a run whose inputs changed.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shlex
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import tomli_w

from ground.acm import AcmError, gps_without_sensors, load_vehicle_limits
from ground.acm_file import failure_event, load_acm
from ground.campaign.spec import Campaign, CampaignError, FailureScenario, Range

__all__ = ["PlannedRun", "plan_runs", "draw_seed_material", "DEFAULT_TIMEOUT_BASE_S", "DEFAULT_TIMEOUT_PER_SIM_S"]

DEFAULT_TIMEOUT_BASE_S = 120.0      # process start-up, upload, analysis, on a loaded machine
DEFAULT_TIMEOUT_PER_SIM_S = 10.0    # wall seconds per simulated second, a wide margin (docs/performance.md, "End to end")
WORKER_ACM = "acm.toml"
WORKER_VEHICLE = "vehicle.toml"
WORKER_FCS_CONFIG = "fcs.toml"
WORKER_TRUTH = "truth.toml"
WORKER_SENSORS = "sensors.toml"


@dataclass(frozen=True)
class PlannedRun:
    """One run of the campaign.

    ``mismatch`` holds the drawn values by column name (``mass_scale``, ``thrust_scale.1``, ...: thrusters
    1-based); ``truth_toml`` is the truth override the plant gets. ``error`` is set when the ACM could not be
    read: the run is then a failed row and ``files`` is empty.
    """

    index: int
    run_id: str
    acm: str
    acm_path: Path
    allocator: str
    seed: int
    draw_seed: int
    failure: FailureScenario | None
    failure_t_s: float | None
    mismatch: tuple[tuple[str, float], ...]
    truth_toml: str
    fcs_config: Path
    sensors_file: Path | None
    timeout_s: float
    error: str | None
    files: tuple[tuple[str, bytes], ...]

    @property
    def failure_label(self) -> str:
        """``none`` or the failure's ``unit:type:instance[:factor]``."""
        return "none" if self.failure is None else self.failure.label

    def run_args(self) -> list[str]:
        """The ``vtol-sim run`` arguments besides the file paths and ``--out``."""
        args = ["--allocator", self.allocator]
        if self.failure is not None and self.failure_t_s is not None:
            args += ["--fail", self.failure.fail_option(self.failure_t_s)]
        return args + ["--seed", str(self.draw_seed), "--check"]

    def command(self, truth_file: Path, out_dir: Path) -> str:
        """The exact ``vtol-sim run`` command that flies this run alone (same inputs, same results)."""
        argv = ["vtol-sim", "run", str(self.acm_path), *self.run_args()[:2], "--fcs-config", str(self.fcs_config),
                "--truth", str(truth_file)]
        if self.sensors_file is not None:
            argv += ["--sensors", str(self.sensors_file)]
        return shlex.join(argv + self.run_args()[2:] + ["--out", str(out_dir)])


def draw_seed_material(campaign: Campaign, acm: str, seed: int, failure: FailureScenario | None) -> str:
    """What a run's draws are derived from: campaign name, ACM reference, seed index, failure index."""
    return json.dumps([campaign.name, acm, seed, None if failure is None else failure.index])


def _uniform(material: str, quantity: str, bounds: Range, n: int) -> list[float]:
    digest = hashlib.sha256(f"{material}/{quantity}".encode()).digest()
    rng = np.random.default_rng(int.from_bytes(digest[:16], "big"))
    return [float(v) for v in rng.uniform(bounds.low, bounds.high, n)]


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


@dataclass(frozen=True)
class _AcmInputs:
    """What every run of one ACM shares (read once)."""

    duration_s: float
    vehicle_name: str
    mass_kg: float
    inertia_yy_kg_m2: float
    position_x_m: tuple[float, ...]
    worker_acm: bytes
    vehicle: bytes
    digest: str


def _read_acm(campaign: Campaign, path: Path) -> _AcmInputs:
    """Load and check an ACM, and the worker's copy of it (its vehicle file named ``vehicle.toml``).

    Raises
    ------
    AcmError
        The ACM or its vehicle file is unreadable or invalid.
    """
    acm = load_acm(path)
    if campaign.sensors_file is None and (problem := gps_without_sensors(acm)) is not None:
        raise AcmError(path, "event", f"{problem}: the campaign flies without sensors (campaign.sensors = 'none')")
    vehicle = load_vehicle_limits(acm.vehicle_file)
    acm_bytes = path.read_bytes()
    vehicle_bytes = acm.vehicle_file.read_bytes()
    doc = tomllib.loads(acm_bytes.decode())
    doc["acm"]["vehicle_file"] = WORKER_VEHICLE
    for failure in campaign.failures:
        # Check a failure against this ACM as an ACM fail event is checked (both ends of a drawn time).
        ends = (failure.t_s.low, failure.t_s.high) if isinstance(failure.t_s, Range) else (failure.t_s,)
        for t_s in ends:
            try:
                failure_event(campaign.path, f"failure[{failure.index}]", failure.event_keys(t_s), acm, vehicle)
            except AcmError as exc:
                raise CampaignError(campaign.path, exc.key, f"{exc.reason} (for ACM {path})") from None
    return _AcmInputs(duration_s=acm.duration_s, vehicle_name=vehicle.name, mass_kg=vehicle.mass_kg,
                      inertia_yy_kg_m2=vehicle.inertia_yy_kg_m2,
                      position_x_m=tuple(float(x) for x in vehicle.position_x_m),
                      worker_acm=tomli_w.dumps(doc).encode(), vehicle=vehicle_bytes,
                      digest=_sha(acm_bytes + b"\0" + vehicle_bytes))


def _truth(campaign: Campaign, inputs: _AcmInputs | None, material: str) -> tuple[tuple[tuple[str, float], ...], str]:
    """The drawn mismatch values (by column) and the truth override text."""
    ranges = campaign.mismatch.ranges()
    if inputs is None:
        return (), ""
    values: list[tuple[str, float]] = []
    truth: dict[str, object] = {"vehicle": inputs.vehicle_name}
    n = len(inputs.position_x_m)
    if "mass_scale" in ranges:
        (scale,) = _uniform(material, "mass_scale", ranges["mass_scale"], 1)
        values.append(("mass_scale", scale))
        truth["mass_kg"] = scale * inputs.mass_kg
    if "inertia_scale" in ranges:
        (scale,) = _uniform(material, "inertia_scale", ranges["inertia_scale"], 1)
        values.append(("inertia_scale", scale))
        truth["inertia_yy_kg_m2"] = scale * inputs.inertia_yy_kg_m2
    if "arm_scale" in ranges:
        (scale,) = _uniform(material, "arm_scale", ranges["arm_scale"], 1)
        values.append(("arm_scale", scale))
        truth["position_x_m"] = [scale * x for x in inputs.position_x_m]
    if "thrust_scale" in ranges:
        scales = _uniform(material, "thrust_scale", ranges["thrust_scale"], n)
        values += [(f"thrust_scale.{i + 1}", s) for i, s in enumerate(scales)]
        truth["thrust_scale"] = scales
    header = f"# Truth override drawn for campaign {campaign.name!r} (seed material {material}); plant only.\n"
    return tuple(values), header + tomli_w.dumps({"truth": truth})


def plan_runs(campaign: Campaign) -> list[PlannedRun]:
    """Every run of ``campaign``, in a fixed order (ACM, failure, seed, allocator).

    Raises
    ------
    CampaignError
        A failure scenario that an ACM cannot hold (time beyond its duration, a thruster its vehicle lacks, ...).
    """
    fcs_bytes = campaign.fcs_config.read_bytes()
    sensors_files = ((WORKER_SENSORS, campaign.sensors_file.read_bytes()),) if campaign.sensors_file else ()
    runs: list[PlannedRun] = []
    for acm_ref, acm_path in zip(campaign.acms, campaign.acm_paths):
        inputs: _AcmInputs | None
        try:
            inputs, error = _read_acm(campaign, acm_path), None
        except AcmError as exc:
            inputs, error = None, f"ACM {acm_ref!r} cannot be read: {exc}"
        timeout_s = campaign.timeout_s
        if timeout_s is None:
            duration = inputs.duration_s if inputs is not None else 0.0
            timeout_s = DEFAULT_TIMEOUT_BASE_S + DEFAULT_TIMEOUT_PER_SIM_S * duration
        for failure in (None, *campaign.failures):
            for seed in range(campaign.seeds):
                material = draw_seed_material(campaign, acm_ref, seed, failure)
                draw_seed = int.from_bytes(hashlib.sha256(material.encode()).digest()[:4], "big")
                failure_t_s = None
                if failure is not None:
                    if isinstance(failure.t_s, Range):
                        failure_t_s = round(_uniform(material, "failure.t_s", failure.t_s, 1)[0], 3)
                    else:
                        failure_t_s = failure.t_s
                mismatch, truth_toml = _truth(campaign, inputs, material)
                for allocator in campaign.allocators:
                    identity = json.dumps([
                        campaign.name, acm_ref, allocator, seed,
                        None if failure is None else dataclasses.asdict(failure),
                        {k: dataclasses.asdict(v) for k, v in campaign.mismatch.ranges().items()},
                        campaign.sensors, inputs.digest if inputs is not None else None, _sha(fcs_bytes),
                        [_sha(data) for _, data in sensors_files],
                    ], sort_keys=True, default=str)
                    tag = "nofail" if failure is None else f"f{failure.index}"
                    run_id = f"{acm_path.stem}-{allocator}-s{seed}-{tag}-{_sha(identity.encode())[:8]}"
                    files: tuple[tuple[str, bytes], ...] = ()
                    if inputs is not None:
                        files = ((WORKER_ACM, inputs.worker_acm), (WORKER_VEHICLE, inputs.vehicle),
                                 (WORKER_FCS_CONFIG, fcs_bytes), (WORKER_TRUTH, truth_toml.encode()),
                                 *sensors_files)
                    runs.append(PlannedRun(
                        index=len(runs), run_id=run_id, acm=acm_ref, acm_path=acm_path, allocator=allocator,
                        seed=seed, draw_seed=draw_seed, failure=failure, failure_t_s=failure_t_s, mismatch=mismatch,
                        truth_toml=truth_toml, fcs_config=campaign.fcs_config, sensors_file=campaign.sensors_file,
                        timeout_s=timeout_s, error=error,
                        files=files,
                    ))
    assert len(runs) == campaign.n_runs and len({r.run_id for r in runs}) == len(runs)
    return runs

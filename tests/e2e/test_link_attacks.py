"""Issue 8's attacks, replayed against a signed lockstep ``vtol-sim run`` (ACM 1's climb, compressed).

Two flights share one key file (session fixtures): an undisturbed one and one attacked from a third process
(this test) at every endpoint of the run: the FCS's simulation and ground sockets, the plant's socket and the
ground station's port (found in /proc, see tools/sim_target.py). The attacker (tools/attacks.py) sends, bounded
and to 127.0.0.1 only: random bytes, truncated frames, MAVLink v1 frames, unknown message ids, broken
checksums, unsigned frames with hostile fields (NaN, inf, 1e30, wrong target ids, absurd times; the v1 DISARM,
PARAM_SET, setpoints and INJECT_FAILURE from sysid 66; ODOMETRY with time_usec = 1e12; INJECT_FAILURE straight to
the plant; fake FCS telemetry to the ground port), badly signed frames (among them the 2^48-1 timestamp that
locks pymavlink 2.4.50 out of a stream), replays of the undisturbed run's tlog, truncated frames each followed by
a real packet, the same hostile fields correctly signed with the run's key, and, from a separate process, a
100 Hz ODOMETRY stream. Pacing keeps every receive queue drained, so each forged datagram reaches its receiver;
the lockstep plant is held (SIGSTOP) while each round is fired and let go (SIGCONT) while the queues drain, so
the flight cannot end before the attack however loaded the machine is (lockstep makes the hold invisible to it).

Asserted: no crash, nothing non-finite and no position or rate violation in the truth log, the same flight as
the undisturbed run (final state and every command to 1e-6), every forged datagram counted as rejected by the
link it was sent to, and nothing sent back to the attackers.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np
import pytest

from ground.launch import find_free_instance
from ground.metrics import count_violations, float32_tolerance
from ground.truthlog import TruthLog, load_truth
from tools.attacks import (
    ROLES,
    CampaignReport,
    Datagram,
    Forger,
    Sender,
    key_from_passphrase,
    run_campaign,
    tlog_packets,
    write_key_file,
)
from tools.short_acm import short_acm1
from tools.sim_target import REPO, SimRun, children

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(400)]

DURATION_S = 4.0
ACM_TEXT = short_acm1("acm1_attacked", duration_s=DURATION_S, start_s=1.0)
PASSPHRASE = "link-attack-test-passphrase"
SEED = 20261215
FINAL_TOL = 1e-6
STREAM_COUNT = 100
RUN_TIMEOUT_S = 150.0


@dataclass
class Flown:
    """One finished ``vtol-sim run``: exit code, outputs and the plant's truth log."""

    code: int
    out: Path
    stdout: str
    stderr: str
    truth: TruthLog | None
    summary: dict | None
    fcs_log: str
    sitl_log: str


@dataclass
class Attacked:
    """The attacked flight and what the attackers did."""

    flown: Flown
    campaign: CampaignReport
    replies: dict[str, int]          # sent back to the attacker without the key
    signed_replies: dict[str, int]   # sent back to the key holder (allowed: it is trusted)
    streams: list[dict]
    stream_sent: int
    flying_after_attack: bool
    plan_labels: dict[str, list[tuple[str, str]]] = field(default_factory=dict)


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _finish(run: SimRun, code: int) -> Flown:
    out = run.out_dir
    truth = load_truth(out / "truth.npy") if (out / "truth.npy").is_file() else None
    summary = json.loads((out / "summary.json").read_text()) if (out / "summary.json").is_file() else None

    def text(name: str) -> str:
        path = out / name
        return path.read_text(errors="replace") if path.is_file() else ""

    return Flown(code, out, run.stdout, run.stderr_text(), truth, summary, text("fcs.log"), text("sitl.log"))


@pytest.fixture(scope="session")
def attack_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("link_attacks")


@pytest.fixture(scope="session")
def key_file(attack_dir: Path) -> Path:
    """One key file for both flights (so the undisturbed flight's tlog is a genuine record to replay)."""
    return write_key_file(attack_dir / "run.key", PASSPHRASE)


@pytest.fixture(scope="session")
def acm_file(attack_dir: Path) -> Path:
    path = attack_dir / "acm1_attacked.toml"
    path.write_text(ACM_TEXT)
    return path


@pytest.fixture(scope="session")
def undisturbed(attack_dir: Path, key_file: Path, acm_file: Path) -> Flown:
    """The signed flight nobody attacks (lockstep, as fast as it goes)."""
    with SimRun(acm_file, attack_dir / "undisturbed", key_file=key_file, instance=find_free_instance(),
                speed="max") as run:
        code = run.wait(RUN_TIMEOUT_S)
    return _finish(run, code)


def _truncated_then_real(forger: Forger) -> list[Datagram]:
    """For the plant: truncated frames, each followed at once by a real (correctly signed) packet."""
    cut = forger.truncated("plant")
    out: list[Datagram] = []
    for k, real in enumerate(forger.signed_hostile("plant")):
        out += [cut[k % len(cut)], real]
    return out


@pytest.fixture(scope="session")
def attacked(attack_dir: Path, key_file: Path, acm_file: Path, undisturbed: Flown) -> Iterator[Attacked]:
    """The same flight at real-time pace, attacked from the first simulated step on."""
    rng = random.Random(SEED)
    forger = Forger(rng, key_from_passphrase(PASSPHRASE))
    replays = tlog_packets(undisturbed.out / "flight.tlog") if (undisturbed.out / "flight.tlog").is_file() else []
    plan: dict[str, list[Datagram]] = {role: forger.corpus(role, replays=replays, random_count=48) for role in ROLES}
    pairs = _truncated_then_real(forger)
    plan["plant"] += pairs + forger.replays_of([d for d in pairs if not d.forged])
    streams: list[subprocess.Popen[str]] = []
    with SimRun(acm_file, attack_dir / "attacked", key_file=key_file, instance=find_free_instance(rng), speed="1") as run:
        try:
            endpoints = run.endpoints(timeout_s=90.0)
            for extra in ((), ("--wrong-key",)):  # started now, streaming from the first simulated step on
                streams.append(subprocess.Popen(
                    [sys.executable, str(REPO / "tools" / "fuzz_links.py"), "stream", "--port", str(endpoints.fcs_sim),
                     "--count", str(STREAM_COUNT), "--rate", "100", "--start-usec", "-1", *extra],
                    cwd=REPO, env=_env(), stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                    text=True))
            run.wait_flying(timeout_s=90.0)
            plant_pid = children(run.proc.pid)["sitl"]

            def hold(on: bool) -> None:  # the lockstep plant waits while a round is fired (module docstring)
                try:
                    os.kill(plant_pid, signal.SIGSTOP if on else signal.SIGCONT)
                except ProcessLookupError:
                    pass  # the plant ended: the campaign sees its socket gone

            hold(True)  # until both streams are ready to go
            try:
                start_usec = max(0, int(round(run.sim_s * 100))) * 10_000
                for proc in streams:
                    assert proc.stdout is not None and proc.stdin is not None
                    assert proc.stdout.readline().strip() == "ready", proc.stderr.read() if proc.stderr else ""
                for proc in streams:
                    proc.stdin.write(f"{start_usec}\n")
                    proc.stdin.flush()
            finally:
                hold(False)
            ports = {role: endpoints.port(role) for role in ROLES}
            with Sender(limit=20_000) as sender, Sender(limit=1_000) as signed_sender:
                campaign = run_campaign(sender, ports, endpoints.rows, plan, signed_sender=signed_sender, batch=48,
                                        hold=hold)
                stream_reports = []
                for proc in streams:
                    stdout, stderr = proc.communicate(timeout=60.0)  # stdin closed: it has its line
                    assert proc.returncode == 0, stderr
                    stream_reports.append(json.loads(stdout))
                sender.drain_replies()
                signed_sender.drain_replies()
                replies, signed_replies = dict(sender.replies), dict(signed_sender.replies)
            flying_after_attack = run.running and 0.0 <= run.sim_s < DURATION_S - 1.0
            code = run.wait(RUN_TIMEOUT_S)
        finally:
            for proc in streams:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
    yield Attacked(_finish(run, code), campaign, replies, signed_replies, stream_reports,
                   sum(r["sent"] for r in stream_reports), flying_after_attack,
                   {role: [(d.category, d.label) for d in items] for role, items in plan.items()})


# ============================================================================================ helpers


def _violations(truth: TruthLog) -> tuple[int, int]:
    steps = np.rint(truth.time_s / 0.01).astype(np.int64)
    v = count_violations(truth.actuator_command, steps, truth.u_min, truth.u_max, truth.rate_limit,
                         float32_tolerance(truth.u_min, truth.u_max))
    return v.position, v.rate


def _sent_labels(attacked: Attacked, role: str, category: str, prefix: str) -> int:
    """How many datagrams of ``category`` whose label starts with ``prefix`` were sent to ``role``."""
    labels = attacked.plan_labels[role]
    return sum(1 for cat, label in labels if cat == category and label.startswith(prefix))


def _replays(attacked: Attacked, role: str) -> tuple[int, int]:
    """Replays sent to ``role``: (of the stranger's signed frames sent just before, of the undisturbed run's tlog).
    A stranger's signed frame moves no stream (plumbing/wire.py), so its replay is refused as foreign again; the
    tlog's are older than the genuine streams: replayed."""
    return (_sent_labels(attacked, role, "replay", "replay:"), _sent_labels(attacked, role, "replay", "tlog_replay:"))


def _same_flight(attacked: Attacked, undisturbed: Flown) -> None:
    a, u = attacked.flown.truth, undisturbed.truth
    assert a is not None and u is not None, "a truth log is missing"
    assert a.time_s.shape == u.time_s.shape, f"{a.time_s.shape[0]} rows attacked, {u.time_s.shape[0]} undisturbed"
    assert np.max(np.abs(a.state[-1] - u.state[-1])) <= FINAL_TOL
    assert np.max(np.abs(a.actuator_command - u.actuator_command)) <= FINAL_TOL
    assert np.array_equal(a.failure_code, u.failure_code)


# ============================================================================================ the runs


def test_undisturbed_run_is_clean(undisturbed: Flown) -> None:
    assert undisturbed.code == 0, undisturbed.stderr
    assert undisturbed.truth is not None and undisturbed.truth.time_s.shape[0] == round(DURATION_S / 0.01)
    assert _violations(undisturbed.truth) == (0, 0)


def test_attack_reached_every_endpoint_while_flying(attacked: Attacked) -> None:
    report = attacked.campaign
    assert report.aborted is None and report.send_errors == 0 and report.drain_timeouts == 0
    assert attacked.flying_after_attack, "the attack outlasted the flight (machine too slow?)"
    for role in ROLES:
        assert report.total(role) >= 500, role
        assert report.drops.get(role, 0) == 0, f"the kernel dropped {report.drops[role]} datagrams on {role}"
    assert attacked.stream_sent == 2 * STREAM_COUNT


def test_attacked_run_completes_without_a_crash(attacked: Attacked) -> None:
    flown = attacked.flown
    assert flown.code == 0, flown.stderr
    for name, text in (("fcs.log", flown.fcs_log), ("sitl.log", flown.sitl_log), ("stderr", flown.stderr)):
        assert "Traceback" not in text, f"{name}:\n{text[-3000:]}"


def test_truth_log_commands_finite_and_within_limits(attacked: Attacked) -> None:
    truth = attacked.flown.truth
    assert truth is not None
    for name in ("state", "actuator_command", "actuator_position"):
        assert np.all(np.isfinite(getattr(truth, name))), name
    assert _violations(truth) == (0, 0)


def test_attacked_flight_equals_undisturbed(attacked: Attacked, undisturbed: Flown) -> None:
    _same_flight(attacked, undisturbed)


def test_nothing_is_sent_back_to_the_attackers(attacked: Attacked) -> None:
    assert attacked.replies == {}
    assert "HIL_ACTUATOR_CONTROLS" not in attacked.signed_replies
    for report in attacked.streams:
        assert report["replies"] == {}, report


# ============================================================================================ each attack


def test_v1_disarm_from_sysid_66_is_not_obeyed(attacked: Attacked, undisturbed: Flown) -> None:
    assert _sent_labels(attacked, "fcs_ground", "v1", "disarm_(1, 1)@66") == 1
    assert _sent_labels(attacked, "fcs_ground", "v1", "force_disarm_(1, 1)@66") == 1
    _same_flight(attacked, undisturbed)
    truth = attacked.flown.truth
    assert truth is not None and np.all(truth.actuator_command[:, :2] > 0.0)  # thrust never cut


def test_a_signed_disarm_without_force_is_refused_in_flight(attacked: Attacked, undisturbed: Flown) -> None:
    assert _sent_labels(attacked, "fcs_ground", "signed_hostile", "disarm_(1, 1)@") == 1
    assert _sent_labels(attacked, "fcs_ground", "signed_hostile", "disarm_(0, 0)@") == 1
    _same_flight(attacked, undisturbed)
    truth = attacked.flown.truth
    assert truth is not None and np.all(truth.actuator_command[:, :2] > 0.0)


@pytest.mark.parametrize("needle", ["param_set_CA_METHOD", "position_target_0_900", "inject_failure_(101, 1, 1",
                                    "attitude_target_0.966"])
def test_commands_from_sysid_66_are_not_obeyed(attacked: Attacked, undisturbed: Flown, needle: str) -> None:
    assert _sent_labels(attacked, "fcs_ground", "hostile", needle) >= 1
    assert any(needle in label and label.endswith("@66") for _, label in attacked.plan_labels["fcs_ground"])
    _same_flight(attacked, undisturbed)


def test_odometry_time_1e12_does_not_stop_control(attacked: Attacked, undisturbed: Flown) -> None:
    assert _sent_labels(attacked, "fcs_sim", "hostile", "odometry_time_1000000000000") == 2
    assert _sent_labels(attacked, "fcs_sim", "signed_hostile", "odometry_time_1000000000000") == 1
    _same_flight(attacked, undisturbed)
    assert "STATE_STALE" not in attacked.flown.fcs_log


def test_odometry_stream_from_a_third_process_does_not_take_over(attacked: Attacked, undisturbed: Flown) -> None:
    assert [r["sent"] for r in attacked.streams] == [STREAM_COUNT, STREAM_COUNT]
    for report in attacked.streams:
        assert "HIL_ACTUATOR_CONTROLS" not in report["replies"]
    _same_flight(attacked, undisturbed)


def test_inject_failure_straight_to_the_plant_is_refused(attacked: Attacked, undisturbed: Flown) -> None:
    assert _sent_labels(attacked, "plant", "hostile", "inject_failure_(101, 1, 1") == 4
    truth = attacked.flown.truth
    assert truth is not None and not np.any(truth.failure_code)
    _same_flight(attacked, undisturbed)


def test_fake_fcs_packets_do_not_corrupt_the_summary(attacked: Attacked, undisturbed: Flown) -> None:
    assert _sent_labels(attacked, "gcs", "hostile", "actuator_status_4600000000000000000") == 2
    a, u = attacked.flown.summary, undisturbed.summary
    assert a is not None and u is not None
    assert a["run"]["sim_s"] == pytest.approx(u["run"]["sim_s"], abs=1e-9)
    for key in ("samples", "missing_steps", "max_ca_iterations", "final", "violations", "tracking_error_si"):
        assert a[key] == u[key], key
    assert not any("forged" in text for text in a["statustexts"])


def test_truncated_frames_to_the_plant_never_cost_a_real_packet(attacked: Attacked, undisturbed: Flown) -> None:
    assert _sent_labels(attacked, "plant", "truncated", "") >= 90
    _same_flight(attacked, undisturbed)
    plant = link_counters(attacked.flown)["plant"]
    # every real packet sent straight after a truncated frame was read whole: its signature passed (then the
    # stranger was refused), and so was its later replay (a refused frame moves no stream)
    of_strangers, of_tlog = _replays(attacked, "plant")
    assert plant["foreign"] == attacked.campaign.authentic["plant"] + of_strangers
    assert plant["replayed"] == of_tlog


def test_lockout_timestamp_does_not_lock_out_genuine_frames(attacked: Attacked, undisturbed: Flown) -> None:
    for role in ROLES:
        assert attacked.campaign.sent[role]["lockout"] == 256, role
    _same_flight(attacked, undisturbed)  # the plant's and the FCS's streams kept flowing
    a, u = attacked.flown.summary, undisturbed.summary
    assert a is not None and u is not None and a["samples"] == u["samples"]  # and the FCS's to the ground


# ============================================================================================ accounting


def link_counters(flown: Flown) -> dict[str, dict[str, int]]:
    """The rejection counters each endpoint reported (summary.json), by role."""
    assert flown.summary is not None, flown.stderr
    run = flown.summary["run"]
    return {"fcs_sim": run["fcs_links"]["sim_link"], "fcs_ground": run["fcs_links"]["ground_link"],
            "plant": run["plant_link"]["sim_link"], "gcs": run["link"]}


FCS_REJECTIONS = ("malformed", "unknown", "unsigned", "bad_signature", "replayed")
GCS_REJECTIONS = ("bad_datagrams", "unsigned_packets", "bad_signature_packets", "replayed_packets")


def test_undisturbed_run_rejects_nothing(undisturbed: Flown) -> None:
    counters = link_counters(undisturbed)
    for role in ("fcs_sim", "fcs_ground", "plant"):
        assert {k: counters[role][k] for k in FCS_REJECTIONS + ("foreign",)} == dict.fromkeys(
            FCS_REJECTIONS + ("foreign",), 0), role
    assert counters["plant"]["dropped"] == counters["plant"]["stale_answers"]  # late answers to re-sent states
    assert {k: counters["gcs"][k] for k in GCS_REJECTIONS} == dict.fromkeys(GCS_REJECTIONS, 0)
    assert counters["gcs"]["foreign_packets"] == 0


@pytest.mark.parametrize("role", ["fcs_sim", "fcs_ground", "plant"])
def test_the_fcs_and_the_plant_count_every_forged_datagram(attacked: Attacked, role: str) -> None:
    sent = attacked.campaign.sent[role]
    counters = link_counters(attacked.flown)[role]
    stream = STREAM_COUNT if role == "fcs_sim" else 0  # one unsigned stream and one signed with a wrong key
    unsigned = sent["hostile"] + sent.get("v1", 0) + stream
    # with a key, anything shaped like a MAVLink 1 frame counts as unsigned, random bytes starting 0xFE too
    assert unsigned <= counters["unsigned"] <= unsigned + sent["random"]
    assert counters["bad_signature"] == sent["bad_signature"] + sent["lockout"] + stream
    of_strangers, of_tlog = _replays(attacked, role)
    assert counters["replayed"] == of_tlog
    assert counters["unknown"] >= sent["unknown_id"]
    assert counters["malformed"] >= sent["truncated"] + sent["bad_crc"]
    assert sum(counters[k] for k in FCS_REJECTIONS) + of_strangers >= attacked.campaign.forged[role] + 2 * stream
    if role != "fcs_sim":  # signed by a stranger (on the simulation link a signed frame of the plant's re-pins)
        assert counters["foreign"] == attacked.campaign.authentic[role] + of_strangers


def test_the_ground_station_counts_every_forged_datagram(attacked: Attacked) -> None:
    counters = link_counters(attacked.flown)["gcs"]
    of_strangers, of_tlog = _replays(attacked, "gcs")
    assert sum(counters[k] for k in GCS_REJECTIONS) + of_strangers == attacked.campaign.forged["gcs"]
    assert counters["foreign_packets"] == attacked.campaign.authentic["gcs"] + of_strangers  # signed, not by the FCS
    assert counters["replayed_packets"] == of_tlog

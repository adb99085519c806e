"""read_flight_log (ground/flightlog.py on ground/tlog_columns.py) against a reader built on pymavlink alone
(``mavutil``'s tlog reader: its framing, CRC checks and decoding), on seeded random tlogs of every message the
analysis reads: MAVLink 1 and 2, signed or not, bad CRCs, other sources, duplicated steps and packets, stamps on
half-step ties, names that only look like ours, chunked STATUSTEXTs, NaN and infinities."""

from __future__ import annotations

import math
import random
import struct
from pathlib import Path

import numpy as np
import pytest

from ground.flightlog import AnalysisError, read_flight_log
from ground.link_messages import StatusTextAssembler
from plumbing.dialect import mavlink2 as m
from plumbing.dialect import tlog_reader

STAMP = struct.Struct(">Q")
INTS = ("CA_ITER", "CA_ITERL", "CA_WSET", "CA_WRATE", "CA_WSETC", "CA_CONV", "CA_ATTN", "FAULTS", "EKF_REJ")
VECTORS = ("TAU_C", "TAU_A", "TAU_U", "TAU_L")
ODD_NAMES = (b"TAU_C ", b"tau_c", b"CA_ITER\t", b"", b"ABCDEFGHIJ", b"CA_SCALE", b"EKF_COV")  # look like ours
NAMED_KINDS = ("DEBUG_VECT", "NAMED_VALUE_INT", "NAMED_VALUE_FLOAT", "DEBUG_FLOAT_ARRAY")
STEPS = 20  # stamps fall on few steps: many steps carry several samples of one kind


def _value(rng: random.Random) -> float:
    return rng.choice([0.0, -0.0, 1.5, -2.25, rng.uniform(-1e3, 1e3), math.nan, math.inf, -math.inf])


def _t_us(rng: random.Random) -> int:
    return max(0, rng.randrange(STEPS) * 10_000 + rng.choice([0, 0, 0, 1, -1, 5_000, -5_000, 15_000]))


def _t_ms(rng: random.Random) -> int:
    return max(0, rng.randrange(STEPS) * 10 + rng.choice([0, 0, 0, 1, -1, 5, -5, 15]))


def _name(rng: random.Random, ours: tuple[str, ...]) -> bytes:
    return rng.choice(ours).encode() if rng.random() < 0.8 else rng.choice(ODD_NAMES)


def _message(rng: random.Random) -> object:
    kinds = ["status"] * 3 + ["vect", "int", "float", "att", "pos", "pt", "at", "text", "odo", "dfa", "hb"]
    kind = rng.choice(kinds)
    f = (lambda: _value(rng))
    if kind == "status":
        return m.MAVLink_actuator_output_status_message(_t_us(rng), 8, [f() for _ in range(32)])
    if kind == "vect":
        return m.MAVLink_debug_vect_message(_name(rng, VECTORS), _t_us(rng), f(), f(), f())
    if kind == "int":
        value = rng.choice([0, -1, 5, 2**31 - 1, -2**31])
        return m.MAVLink_named_value_int_message(_t_ms(rng), _name(rng, INTS), value)
    if kind == "float":
        return m.MAVLink_named_value_float_message(_t_ms(rng), _name(rng, ("CA_SCALE",)), f())
    if kind == "att":
        return m.MAVLink_attitude_message(_t_ms(rng), *[f() for _ in range(6)])
    if kind == "pos":
        return m.MAVLink_local_position_ned_message(_t_ms(rng), *[f() for _ in range(6)])
    if kind == "pt":
        return m.MAVLink_position_target_local_ned_message(_t_ms(rng), 1, rng.randrange(65536),
                                                            *[f() for _ in range(11)])
    if kind == "at":
        return m.MAVLink_attitude_target_message(_t_ms(rng), rng.randrange(256), [f() for _ in range(4)],
                                                 f(), f(), f(), f())
    if kind == "text":
        text = bytes(rng.choice(b"ab c") for _ in range(rng.choice([0, 5, 50])))
        return m.MAVLink_statustext_message(rng.randrange(8), text, rng.choice([0, 0, 1, 2]), rng.choice([0, 0, 1]))
    if kind == "odo":
        return m.MAVLink_odometry_message(_t_us(rng), 1, 2, f(), f(), f(), [f() for _ in range(4)], f(), f(), f(),
                                          f(), f(), f(), [f()] * 21, [f()] * 21, 0, 0, 0)
    if kind == "dfa":
        return m.MAVLink_debug_float_array_message(_t_us(rng), _name(rng, ("EKF_COV",)), 0,
                                                   [f() for _ in range(58)])
    return m.MAVLink_heartbeat_message(2, 0, 0, 0, 4, 3)


def _tlog(path: Path, rng: random.Random, n: int, bad_crcs: bool) -> None:
    key = bytes(range(32))
    sources = {}
    for ids in ((1, 1), (1, 2), (255, 190)):
        for signed in (False, True):
            mav = m.MAVLink(None, srcSystem=ids[0], srcComponent=ids[1])
            if signed:
                mav.signing.secret_key, mav.signing.sign_outgoing, mav.signing.timestamp = key, True, 1
            sources[ids, signed] = mav
    packets, seq = [], 0
    for _ in range(n):
        message = _message(rng)
        ids = (1, 1) if rng.random() < 0.85 else rng.choice([(1, 2), (255, 190)])
        mav = sources[ids, rng.random() < 0.3]
        seq = (seq + rng.choice([1, 1, 1, 2, 3, 200])) % 256
        mav.seq = seq
        v1 = type(message).id < 256 and not mav.signing.sign_outgoing and rng.random() < 0.3
        packet = bytearray(message.pack(mav, force_mavlink1=v1))
        if bad_crcs and rng.random() < 0.05:
            packet[-1 if v1 or not mav.signing.sign_outgoing else -14] ^= 0x10
        packets.append(bytes(packet))
        if rng.random() < 0.05:
            packets.append(bytes(packet))
    path.write_bytes(b"".join(STAMP.pack(1_000_000 + i) + p for i, p in enumerate(packets)))


def _reference(path: Path, n_actuators: int) -> dict[str, object]:
    """The FlightLog's arrays as pymavlink reads the tlog: the first sample of each step and name."""
    conn = tlog_reader(path)
    first: dict[tuple[str, str], dict[int, object]] = {}
    seqs, texts, duplicates, steps = [], [], 0, {}
    assembler = StatusTextAssembler()

    def keep(kind: str, name: str, step: int, value: object) -> None:
        first.setdefault((kind, name), {}).setdefault(step, value)

    while (msg := conn.recv_match()) is not None:
        kind = msg.get_type()
        if kind == "BAD_DATA" or (msg.get_srcSystem(), msg.get_srcComponent()) != (1, 1):
            continue
        seqs.append(msg.get_seq())
        name = ""
        if kind in NAMED_KINDS:
            name = msg.name.decode("ascii", "replace") if isinstance(msg.name, bytes) else str(msg.name)
        us, ms = (lambda t: round(t / 10_000)), (lambda t: round(t / 10))
        if kind == "ACTUATOR_OUTPUT_STATUS":
            if us(msg.time_usec) in steps:
                duplicates += 1
            steps.setdefault(us(msg.time_usec), list(msg.actuator[:n_actuators]))
        elif kind == "DEBUG_VECT":
            keep(kind, name, us(msg.time_usec), (msg.x, msg.y, msg.z))
        elif kind in ("NAMED_VALUE_INT", "NAMED_VALUE_FLOAT"):
            keep(kind, name, ms(msg.time_boot_ms), msg.value)
        elif kind == "ATTITUDE":
            keep(kind, "", ms(msg.time_boot_ms), (msg.pitch, msg.pitchspeed))
        elif kind == "LOCAL_POSITION_NED":
            keep(kind, "", ms(msg.time_boot_ms), (msg.x, -msg.z, msg.vx, msg.vz))
        elif kind == "POSITION_TARGET_LOCAL_NED":
            bits = (m.POSITION_TARGET_TYPEMASK_X_IGNORE, m.POSITION_TARGET_TYPEMASK_Z_IGNORE,
                    m.POSITION_TARGET_TYPEMASK_VX_IGNORE, m.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
            values = (msg.x, -msg.z, msg.vx, msg.vz)
            keep(kind, "", ms(msg.time_boot_ms), tuple(math.nan if msg.type_mask & b else v
                                                       for b, v in zip(bits, values)))
        elif kind == "ATTITUDE_TARGET":
            rate = math.nan if msg.type_mask & m.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE else \
                msg.body_pitch_rate
            keep(kind, "", ms(msg.time_boot_ms), (2.0 * math.atan2(msg.q[2], msg.q[0]), rate))
        elif kind == "ODOMETRY":
            keep(kind, "", us(msg.time_usec), (msg.x, -msg.z, msg.vx, msg.vz, 2.0 * math.atan2(msg.q[2], msg.q[0]),
                                               msg.pitchspeed))
        elif kind == "DEBUG_FLOAT_ARRAY":
            keep(kind, name, us(msg.time_usec), tuple(msg.data[:21]))
        elif kind == "STATUSTEXT":
            text = msg.text.encode("ascii") if isinstance(msg.text, str) else msg.text
            whole = assembler.add((1, 1), type("T", (), {"text": text, "id": msg.id, "chunk_seq": msg.chunk_seq}))
            if whole is not None:
                texts.append(whole)
    gaps = [(b - a - 1) & 0xFF for a, b in zip(seqs, seqs[1:])]
    order = sorted(steps)

    def column(kind: str, name: str, width: int | None, fill: float = math.nan) -> np.ndarray:
        source = first.get((kind, name), {})
        rows = [source.get(k, (fill,) * width if width else fill) for k in order]
        return np.array(rows, dtype=float)

    pos = column("LOCAL_POSITION_NED", "", 4)
    att = column("ATTITUDE", "", 2)
    target = column("POSITION_TARGET_LOCAL_NED", "", 4)
    attitude_target = column("ATTITUDE_TARGET", "", 2)
    out: dict[str, object] = {
        "step": np.array(order), "u_cmd": np.array([steps[k] for k in order], dtype=float).reshape(len(order), -1),
        "x": pos[:, 0], "h": pos[:, 1], "theta": att[:, 0], "q": att[:, 1], "x_ref": target[:, 0],
        "h_ref": target[:, 1], "vx_ref": target[:, 2], "theta_ref": attitude_target[:, 0],
        "q_ref": attitude_target[:, 1], "ca_scale": column("NAMED_VALUE_FLOAT", "CA_SCALE", None),
        "duplicates": duplicates, "texts": tuple(texts), "lost": sum(g for g in gaps if g <= 128)}
    for name in VECTORS:
        out[name] = column("DEBUG_VECT", name, 3)
    out["estimate"] = None
    if first.get(("ODOMETRY", "")) and first.get(("DEBUG_FLOAT_ARRAY", "EKF_COV")):
        upper = column("DEBUG_FLOAT_ARRAY", "EKF_COV", 21)
        cov = np.full((len(order), 6, 6), np.nan)
        rows, cols = np.triu_indices(6)
        cov[:, rows, cols] = upper
        cov[:, cols, rows] = upper
        out["estimate"] = (column("ODOMETRY", "", 6), cov)
    for name in INTS:
        out[name] = column("NAMED_VALUE_INT", name, None, fill=-1)
    return out


@pytest.mark.parametrize("seed", range(24))
def test_read_flight_log_agrees_with_pymavlink(tmp_path: Path, seed: int) -> None:
    rng = random.Random(seed)
    bad_crcs = seed % 3 == 0
    path = tmp_path / "f.tlog"
    _tlog(path, rng, rng.choice([40, 120, 400]), bad_crcs)
    expected = _reference(path, 8)
    if expected["step"].size == 0:  # no ACTUATOR_OUTPUT_STATUS of the FCS: both refuse
        with pytest.raises(AnalysisError):
            read_flight_log(path, 8)
        return
    flight = read_flight_log(path, 8)

    def same(ours: np.ndarray, theirs: object, what: str) -> None:
        np.testing.assert_array_equal(np.asarray(ours, dtype=float), np.asarray(theirs, dtype=float), err_msg=what)

    assert flight.step.tolist() == expected["step"].tolist()
    same(flight.u_cmd, expected["u_cmd"], "u_cmd")
    for ours, key in ((flight.actual.x, "x"), (flight.actual.h, "h"), (flight.actual.theta, "theta"),
                      (flight.actual.q, "q"), (flight.reference.x, "x_ref"), (flight.reference.h, "h_ref"),
                      (flight.reference.vx, "vx_ref"), (flight.reference.theta, "theta_ref"),
                      (flight.reference.q, "q_ref"), (flight.ca_scale, "ca_scale"), (flight.tau_c, "TAU_C"),
                      (flight.tau_a, "TAU_A"), (flight.tau_u, "TAU_U"), (flight.tau_l, "TAU_L")):
        same(ours, expected[key], key)
    for ours, name in ((flight.ca_iter, "CA_ITER"), (flight.ca_iterl, "CA_ITERL"), (flight.ca_wset, "CA_WSET"),
                       (flight.ca_wrate, "CA_WRATE"), (flight.ca_wsetc, "CA_WSETC"), (flight.ca_conv, "CA_CONV"),
                       (flight.ca_attn, "CA_ATTN"), (flight.faults, "FAULTS")):
        assert ours.dtype == np.int64
        same(ours, expected[name], name)
    if expected["estimate"] is None:
        assert flight.estimate is None
    else:
        assert flight.estimate is not None
        same(flight.estimate.value, expected["estimate"][0], "estimate")
        same(flight.estimate.covariance, expected["estimate"][1], "covariance")
        same(flight.estimate.rejected, expected["EKF_REJ"], "EKF_REJ")
    assert flight.duplicate_steps == expected["duplicates"]
    assert flight.statustexts == expected["texts"]
    if not bad_crcs:  # pymavlink drops a bad packet with its sequence number; the reader counts its number
        assert flight.lost_packets == expected["lost"]

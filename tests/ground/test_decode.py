"""ground/decode.py against pymavlink's MAVLink.decode: the same field values for every message of the dialect,
signed or not, MAVLink 1 and 2; a corrupt packet or an unknown id gives None (pymavlink raises)."""

from __future__ import annotations

import math
import random

import pytest

from ground.decode import PacketDecoder
from plumbing.dialect import mavlink2
from tests.test_wire import CLASSES, random_message


def _same(ours: object, theirs: object) -> None:
    assert ours.get_type() == theirs.get_type()
    for name in theirs.fieldnames:
        a, b = getattr(ours, name), getattr(theirs, name)
        if isinstance(b, str):  # pymavlink gives some char arrays as text
            b = b.encode("ascii")
        if isinstance(b, (list, tuple)):
            assert list(a) == list(b), name
        elif isinstance(b, float) and math.isnan(b):
            assert math.isnan(a), name
        else:
            assert a == b and type(a) is type(b), (name, a, b)


@pytest.mark.parametrize("signed", [False, True], ids=["unsigned", "signed"])
def test_every_message_decodes_to_pymavlinks_fields(signed: bool) -> None:
    rng = random.Random(11)
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    if signed:
        mav.signing.secret_key, mav.signing.sign_outgoing, mav.signing.timestamp = bytes(range(32)), True, 1
    reader = mavlink2.MAVLink(None)
    decoder = PacketDecoder()
    for cls in CLASSES:
        for _ in range(2):
            packet = bytes(random_message(cls, rng).pack(mav))
            mav.seq = (mav.seq + 1) % 256
            _same(decoder.decode(packet), reader.decode(bytearray(packet)))


def test_mavlink1_corrupt_and_unknown_packets() -> None:
    v1 = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    packet = bytes(mavlink2.MAVLink_named_value_int_message(1234, b"CA_ITER", -5).pack(v1, force_mavlink1=True))
    decoder = PacketDecoder()
    record = decoder.decode(packet)
    assert (record.get_type(), record.time_boot_ms, record.name, record.value) == ("NAMED_VALUE_INT", 1234, b"CA_ITER",
                                                                                   -5)
    corrupt = packet[:8] + bytes([packet[8] ^ 0x40]) + packet[9:]
    assert decoder.decode(corrupt) is None
    with pytest.raises(mavlink2.MAVError):
        mavlink2.MAVLink(None).decode(bytearray(corrupt))  # what pymavlink does with it
    unknown = bytes([0xFD, 1, 0, 0, 0, 1, 1, 0xFF, 0xFF, 0xFF, 0, 0, 0])
    assert decoder.decode(unknown) is None

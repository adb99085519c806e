"""Parameter table: list/read/set/reject; a refused set changes nothing."""

import math

import pytest

from fcs.params import (
    PARAM_SPECS,
    ParamError,
    ParamTable,
    method_code,
    method_name,
    param_id_text,
)

DEFAULTS = {
    "CA_METHOD": 2, "CA_IMAX": 10, "CA_GAMMA": 1e6, "CA_WV_FX": 1.0, "CA_WV_FZ": 2.0, "CA_WV_M": 10.0,
    "CA_CF_GAIN": 0.95, "CA_PRIORITY": 0, "NDI_K_U": 1.5, "NDI_K_W": 1.5, "NDI_K_Q": 1.5, "OUT_K_HP": 1.5,
    "OUT_K_HI": 0.2, "OUT_K_THP": 1.5, "OUT_K_XP": 1.0, "OUT_K_XI": 0.005, "FS_GCS_TIMEOUT_S": 5.0, "SP_QUEUED": 0,
    "LIM_ALT_MIN_M": -1000.0, "LIM_ALT_MAX_M": 3000.0, "LIM_PITCH_DEG": 10.0, "LIM_V_MIN": -5.0, "LIM_V_MAX": 80.0,
    "LIM_FPA_MIN_DEG": -2.0, "LIM_FPA_MAX_DEG": 4.0,
}


def table() -> ParamTable:
    return ParamTable(DEFAULTS)


def test_list_in_index_order_with_count() -> None:
    values = table().read_all()
    assert [v.name for v in values] == [s.name for s in PARAM_SPECS]
    assert [v.index for v in values] == list(range(len(PARAM_SPECS)))
    assert all(v.count == 25 for v in values)
    assert all(len(v.name) <= 16 for v in values)


def test_read_by_name_and_index() -> None:
    t = table()
    assert t.read("CA_GAMMA").value == 1e6
    assert t.read_index(t.read("OUT_K_HI").index).name == "OUT_K_HI"
    with pytest.raises(ParamError):
        t.read("NOPE")
    with pytest.raises(ParamError):
        t.read_index(len(PARAM_SPECS))


def test_set_accepts_in_range() -> None:
    t = table()
    assert t.set("CA_METHOD", 3.0).value == 3.0
    assert t.set("OUT_K_HP", 2.5).value == 2.5


@pytest.mark.parametrize(
    "name,value",
    [("CA_METHOD", 999.0), ("CA_METHOD", 1.5), ("CA_IMAX", 0.0), ("CA_GAMMA", math.nan), ("CA_WV_M", math.inf),
     ("CA_CF_GAIN", 1.01), ("NDI_K_Q", -1.0), ("SP_QUEUED", 3.0), ("UNKNOWN", 1.0)],
)
def test_set_rejects_and_changes_nothing(name: str, value: float) -> None:
    t = table()
    before = [v.value for v in t.read_all()]
    with pytest.raises(ParamError) as err:
        t.set(name, value)
    assert name in str(err.value) or "unknown" in str(err.value)
    assert [v.value for v in t.read_all()] == before


def test_read_only_updated_by_fcs() -> None:
    t = table()
    t.update_read_only("SP_QUEUED", 4)
    assert t.value("SP_QUEUED") == 4
    with pytest.raises(ParamError):
        t.update_read_only("CA_IMAX", 3)


def test_initial_values_complete_and_known() -> None:
    with pytest.raises(ParamError):
        ParamTable({k: v for k, v in DEFAULTS.items() if k != "CA_IMAX"})
    with pytest.raises(ParamError):
        ParamTable({**DEFAULTS, "EXTRA": 1.0})


def test_method_codes_and_param_id() -> None:
    assert [method_name(method_code(m)) for m in ("pinv", "ca1", "ca2", "ca3")] == ["pinv", "ca1", "ca2", "ca3"]
    assert [method_code(m) for m in ("rpi", "seqdesat", "qp")] == [4, 5, 7]
    with pytest.raises(ParamError):
        method_name(99)
    with pytest.raises(ParamError):
        method_code("ca4")
    assert param_id_text("CA_METHOD\x00\x00\x00") == "CA_METHOD"
    assert param_id_text(b"CA_IMAX\x00") == "CA_IMAX"


def test_a_ca_method_code_inside_the_range_that_names_no_method_is_refused() -> None:
    from plumbing.methods import METHOD_BY_CODE

    gaps = [code for code in range(min(METHOD_BY_CODE), max(METHOD_BY_CODE)) if code not in METHOD_BY_CODE]
    if not gaps:
        pytest.skip("every code in the CA_METHOD range names a method")
    t = table()
    with pytest.raises(ParamError, match="CA_METHOD"):
        t.set("CA_METHOD", float(gaps[0]))
    assert t.read("CA_METHOD").value == 2.0
    assert t.set("CA_METHOD", float(max(METHOD_BY_CODE))).value == float(max(METHOD_BY_CODE))


def test_the_ground_check_judges_the_value_the_wire_carries() -> None:
    """plumbing.param_specs.check_set judges a value as PARAM_SET carries it, a 32-bit float: a value just past a
    bound that rounds onto it is the bound, as the FCS stores it when it arrives (oracle: ParamTable.set of the
    float32, struct-rounded here); without ``registered_methods`` CA_METHOD's code is left to the FCS (its plug-ins
    may not be this process's)."""
    import struct

    from plumbing.param_specs import check_set

    def f32(value: float) -> float:
        return struct.unpack("<f", struct.pack("<f", value))[0]

    accepted = [("CA_CF_GAIN", 1.00000001, 1.0), ("CA_GAMMA", 1.00000001e9, 1.0e9), ("CA_IMAX", 100.000001, 100.0),
                ("CA_IMAX", 6.0, 6.0), ("CA_METHOD", 2.0000001, 2.0)]
    for name, value, stored in accepted:
        assert check_set(name, value) == check_set(name, f32(value)) == stored == table().set(name, f32(value)).value
    with pytest.raises(ParamError, match=r"CA_CF_GAIN: must be in \[0, 1\]"):
        check_set("CA_CF_GAIN", 1.0000001)  # past the bound in float32 too
    refused = [("CA_IMAX", 100.5, "CA_IMAX: must be an integer"), ("CA_METHOD", 999.0, "registered allocator"),
               ("SP_QUEUED", 1.0, "SP_QUEUED: read-only"), ("NDI_K_Q", 0.0, "NDI_K_Q: must be in [0.01, 20]"),
               ("NOSUCH", 1.0, "unknown parameter 'NOSUCH'"), ("FS_GCS_TIMEOUT_S", math.nan, "must be finite")]
    for name, value, reason in refused:
        with pytest.raises(ParamError) as info:
            check_set(name, f32(value))
        assert reason in str(info.value), (name, str(info.value))
    assert check_set("CA_METHOD", 999.0, registered_methods=False) == 999.0
    with pytest.raises(ParamError, match="must be an integer"):
        check_set("CA_METHOD", 2.5, registered_methods=False)

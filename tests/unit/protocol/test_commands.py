"""Protocol decoding, validation and state rules, reply encoding. No sockets, no daemon."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest

from mrairc_rt import protocol as proto
from mrairc_rt.protocol import Bounds, ProtocolError, check_state, decode_request, validate


# ---- decoding -----------------------------------------------------------------------------------------------
def test_decode_ok():
    cmd, params = decode_request(proto.encode_request("set_load", load_g=1000))
    assert cmd == "set_load" and params == {"load_g": 1000}


@pytest.mark.parametrize("raw, msg", [
    (b"", "empty request"),
    (b"\xc1\xc1\xc1garbage", "not valid msgpack"),
    (b"\x93\x01\x02", "not valid msgpack"),  # truncated array
    (msgpack.packb([1, 2, 3]), "must be a msgpack map, got array"),
    (msgpack.packb("status"), "must be a msgpack map, got string"),
    (msgpack.packb({"x": 1}), "no 'cmd'"),
    (msgpack.packb({"cmd": 5}), "'cmd' must be a string"),
    (msgpack.packb({1: "status", "cmd": "status"}), "keys must be strings"),
    (msgpack.packb({"cmd": "status"}) + b"\x00", "not valid msgpack"),  # extra data
    (msgpack.packb({"cmd": "status", "pad": "x" * 5000}), "exceeds the limit"),
    (msgpack.packb({"cmd": "status", "a": list(range(100))}), "not valid msgpack"),  # container limit
])
def test_decode_errors(raw, msg):
    with pytest.raises(ProtocolError, match=msg):
        decode_request(raw)


# ---- validation -------------------------------------------------------------------------------------------------
B = Bounds()


def test_unknown_command():
    with pytest.raises(ProtocolError, match="unknown command 'fly'"):
        validate("fly", {}, B)


def test_unknown_parameter():
    with pytest.raises(ProtocolError, match="unknown parameter 'frq_hz'"):
        validate("start_scan", {"frq_hz": 10}, B)


def test_missing_required():
    with pytest.raises(ProtocolError, match="missing required parameter 'load_g'"):
        validate("set_load", {}, B)


@pytest.mark.parametrize("cmd, params, msg", [
    ("set_load", {"load_g": "heavy"}, "must be a number, got string"),
    ("set_load", {"load_g": True}, "must be a number, got bool"),
    ("set_load", {"load_g": None}, "must be a number, got nil"),
    ("set_load", {"load_g": [1]}, "must be a number, got array"),
    ("set_load", {"load_g": -1}, "out of range"),
    ("set_load", {"load_g": 1e9}, "out of range"),
    ("set_load", {"load_g": float("nan")}, "must be finite"),
    ("set_setpoint", {"y_um": float("inf")}, "must be finite"),
    ("set_setpoint", {"y_um": 150.0}, "outside the allowed range"),
    ("set_setpoint", {"y_um": -3.0}, "outside the allowed range"),
    ("set_setpoint", {"y_um": 5.0, "ramp_um_s": 0}, "out of range"),
    ("set_controller", {"controller": "pid"}, "not one of"),
    ("set_controller", {"controller": 1}, "must be a string"),
    ("adapt", {"mode": "faster"}, "not one of"),
    ("set_gains", {}, "at least one of"),
    ("set_gains", {"kd": 0}, "out of range"),
    ("set_gains", {"gamma_d": "big"}, "must be a number"),
    ("set_gains", {"gamma_d": 1e300}, "out of range"),
    ("start_scan", {"freq_hz": 0}, "out of range"),
    ("start_scan", {"freq_hz": 5000}, "too high"),
    ("start_scan", {"amplitude_um": -1}, "out of range"),
    ("start_scan", {"offset_um": 99.5, "amplitude_um": 2}, "outside the allowed range"),
    ("start_scan", {"periods": 0}, "out of range"),
    ("start_scan", {"periods": 1e5, "freq_hz": 1}, "more than the limit"),
    ("start_scan", {"hold_s": -0.1}, "out of range"),
    ("status", {"histograms": 1}, "must be true or false"),
    ("stop", {"now": True}, "unknown parameter"),
])
def test_validation_errors(cmd, params, msg):
    with pytest.raises(ProtocolError, match=msg):
        validate(cmd, params, B)


def test_start_scan_defaults_and_normalisation():
    p = validate("start_scan", {"freq_hz": 10, "periods": 5}, B)
    assert p == {"freq_hz": 10.0, "periods": 5.0, "amplitude_um": B.scan_amplitude_um,
                 "offset_um": B.scan_offset_um, "hold_s": B.scan_hold_s, "ramp_um_s": proto.DEFAULT_RAMP_UM_S}
    assert all(type(v) is float for v in p.values())


def test_set_load_only_with_the_capability():
    with pytest.raises(ProtocolError, match="settable_load"):
        validate("set_load", {"load_g": 10}, Bounds(driver="dspace", settable_load=False))
    assert validate("set_load", {"load_g": 10}, Bounds(driver="dspace")) == {"load_g": 10.0}
    assert validate("set_load", {"load_g": 10}, B) == {"load_g": 10.0}


def test_bounds_from_config():
    from mrairc_rt.config import load_config

    cfg = load_config(None, {"loop": {"y_fault_max_um": 50.0}})
    b = Bounds.from_config(cfg)
    assert b.y_min_um == 0.0 and b.y_max_um == 50.0 and b.ts_s == cfg.ts_s
    with pytest.raises(ProtocolError):
        validate("set_setpoint", {"y_um": 60}, b)


def test_every_command_has_a_spec_and_valid_minimal_call():
    minimal = {"set_controller": {"controller": "irc"}, "set_gains": {"kd": 1000.0}, "adapt": {"mode": "run"},
               "set_setpoint": {"y_um": 1.0}, "set_load": {"load_g": 0},
               "inject_fault": {"kind": "nan", "duration_s": 0.1}}
    for cmd in proto.COMMANDS:
        validate(cmd, dict(minimal.get(cmd, {})), B)


# ---- state rules --------------------------------------------------------------------------------------------
def test_state_rules():
    check_state("start_scan", "run")
    with pytest.raises(ProtocolError, match="in fault .*reset_fault"):
        check_state("start_scan", "fault", fault_reason="y out of range")
    with pytest.raises(ProtocolError, match="in fault"):
        check_state("set_setpoint", "fault")
    check_state("reset_fault", "fault")
    check_state("status", "fault")
    with pytest.raises(ProtocolError, match="not in fault"):
        check_state("reset_fault", "run")
    with pytest.raises(ProtocolError, match="scan is running"):
        check_state("start_scan", "run", scan_active=True)
    check_state("set_load", "run", scan_active=True)  # live load change mid-scan is allowed
    with pytest.raises(ProtocolError, match="shutting down"):
        check_state("set_load", "stopping")
    check_state("status", "stopping")


def test_replies_roundtrip():
    r = proto.decode_message(proto.encode_reply(proto.error_reply("bad", "x")))
    assert r == {"ok": False, "error": "bad", "cmd": "x"}
    r = proto.decode_message(proto.encode_reply(proto.ok_reply("status", v=np.float64(1.5))))
    assert r["ok"] is True and r["v"] == 1.5


def test_join_map_items_is_one_map():
    fixed, n = proto.pack_map_items({"a": 1, "rt": [{"name": "x" * 40}] * 3})
    for k in (0, 5, 20, 70000):  # fixmap, map16 and map32 headers
        d = {f"k{i}": i for i in range(k)}
        out = proto.decode_message(proto.join_map_items(fixed, n, d))
        assert out == {"a": 1, "rt": [{"name": "x" * 40}] * 3, **d}


def test_status_options_are_bools():
    assert validate("status", {"fresh": True, "stall_log": False, "histograms": True}) == {
        "fresh": True, "stall_log": False, "histograms": True}
    for name in ("fresh", "stall_log"):
        with pytest.raises(ProtocolError, match="must be true or false"):
            validate("status", {name: 1})

"""The human-readable views shared by ctl and the scope: numbers, tables, the status summary, event lines."""

from __future__ import annotations

import math

from mrairc_rt.clients import present


def test_num():
    assert present.num(None) == "-" and present.num(True) == "yes" and present.num(3) == "3"
    assert present.num(1082.681783) == "1082.68" and present.num(-8.4e9) == "-8.4e+09"
    assert present.num(math.nan) == "nan" and present.num(-math.inf) == "-inf"
    assert present.num(0.0123456, 3) == "0.0123"


def test_table_pads_the_first_column_to_its_widest_entry():
    t = present.table([("a", 1), ("longer", "x y"), ("mid", None)])
    assert t.splitlines() == ["a       1", "longer  x y", "mid     -"]
    assert present.table([]) == ""


def test_flatten_and_reply_rows():
    r = {"ok": True, "cmd": "start_scan", "scan_id": 3, "params": {"freq_hz": 10.0, "x": {"y": 1}}, "l": [1, 2],
         "e": {}}
    assert present.reply_rows(r) == [("scan_id", 3), ("params.freq_hz", 10.0), ("params.x.y", 1), ("l", [1, 2]),
                                     ("e", {})]
    assert present.value([1, 2.5]) == "1, 2.5" and present.value({}) == "-"


def test_scan_result_from_status_and_from_an_event():
    assert present.scan_result(None) == "-"
    last = {"scan_id": 4, "state": "finished", "metrics": {"max_um": 0.0690123, "rms_um": 0.0417777},
            "controller_end": "irc", "load_g": 1000.0}
    assert present.scan_result(last) == "#4 finished: MAX 0.06901 um, RMS 0.04178 um (irc, 1000 g)"
    ev = {"event": "scan_finished", "scan_id": 5, "metrics_error": "too short"}
    assert present.scan_result(ev) == "#5 finished: metrics unavailable (too short)"


def test_describe_event():
    ev = {"event": "scan_finished", "scan_id": 2, "metrics": {"max_um": 0.05, "rms_um": 0.02},
          "params": {"freq_hz": 10.0, "amplitude_um": 2.0, "offset_um": 10.0}, "controller_end": "mrairc",
          "kd_start": 1074.0, "kd_end": 1080.5, "load_g": 0.0, "missed_total": 3}
    assert present.describe_event(ev) == ("scan_finished #2: MAX 0.05 um, RMS 0.02 um; 10 Hz, 2 um p-p at 10 um; "
                                          "mrairc, kd 1074->1080.5, load 0 g, 3 missed")
    assert present.describe_event({"event": "scan_aborted", "scan_id": 2, "reason": "fault"}) == \
        "scan_aborted #2: fault"
    assert present.describe_event({"event": "stopping", "reason": "signal", "u_v": 1.5}) == "stopping: signal, u 1.5 V"
    assert present.describe_event({"event": "new_thing", "a": 1}) == "new_thing: a=1"


def test_timing_rows_interval_miss_rate():
    rows = dict(present.timing_rows({"ticks": 100, "missed": 0, "miss_rate": 0.0, "interval_ticks": 9900,
                                     "interval_missed": 100, "interval_stalls": 2}))
    assert rows["last interval"] == "9900 ticks, 100 missed (1 %), 2 stalls"  # 100 / (9900 + 100)
    assert present.timing_rows({}) == []

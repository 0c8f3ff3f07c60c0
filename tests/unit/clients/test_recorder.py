"""Recorder file format: round trip, gap accounting, torn tails (truncation at every kind of place) and
damage before the end. No sockets."""

from __future__ import annotations

import os

import msgpack
import numpy as np
import pytest

from mrairc_rt import protocol as proto
from mrairc_rt.clients.recorder import MAGIC, RecordingWriter, iter_records, read_recording


def _block(seq0: int, n: int) -> bytes:
    d = {"v": 1, "seq0": seq0, "n": n, "ts_s": 1e-4, "controller": "irc"}
    for k in proto.FLOAT_COLUMNS:
        d[k] = [float(seq0 + i) + 0.5 for i in range(n)]
    for k in proto.INT_COLUMNS:
        d[k] = [(seq0 + i) % 4 for i in range(n)]
    return msgpack.packb(d, use_bin_type=True)


def _write(path, seqs, n=10, events=True):
    with RecordingWriter(str(path)) as w:
        for s0 in seqs:
            w.write("tel", _block(s0, n))
        if events:
            w.write("evt", msgpack.packb({"event": "scan_finished", "scan_id": 1}))
            w.write("stats", msgpack.packb({"ticks": 5}))
    return w


def test_roundtrip(tmp_path):
    p = tmp_path / "rec.bin"
    _write(p, [0, 10, 20])
    r = read_recording(str(p))
    info = r["info"]
    assert info["records"] == 5 and info["blocks"] == 3 and info["samples"] == 30
    assert info["gaps"] == 0 and info["missing"] == 0 and not info["torn_tail"] and not info["corrupt"]
    np.testing.assert_array_equal(r["seq"], np.arange(30))
    np.testing.assert_allclose(r["y"], np.arange(30) + 0.5)
    assert r["seg"].dtype == np.int64 and list(r["seg"][:5]) == [0, 1, 2, 3, 0]
    assert r["events"] == [{"event": "scan_finished", "scan_id": 1}] and r["stats"] == [{"ticks": 5}]
    assert info["bytes_ok"] == os.path.getsize(p)


def test_gaps_are_counted(tmp_path):
    p = tmp_path / "rec.bin"
    _write(p, [0, 10, 40, 50, 70], events=False)
    info = read_recording(str(p))["info"]
    assert info["gaps"] == 2 and info["missing"] == 20 + 10 and info["samples"] == 50


def test_every_truncation_reads_back_the_intact_prefix(tmp_path):
    p = tmp_path / "rec.bin"
    _write(p, [0, 2, 4], n=2, events=False)
    data = p.read_bytes()
    # record boundaries
    bounds = [len(MAGIC)]
    info_full: dict = {}
    assert len(list(iter_records(str(p), info_full))) == 3 and info_full["bytes_ok"] == len(data)
    ends = []
    pos = len(MAGIC)
    while pos < len(data):
        n = int.from_bytes(data[pos:pos + 4], "little")
        pos += 8 + n
        ends.append(pos)
    bounds += ends
    q = tmp_path / "cut.bin"
    for cut in range(len(MAGIC), len(data)):
        q.write_bytes(data[:cut])
        r = read_recording(str(q))
        complete = sum(1 for e in ends if e <= cut)
        info = r["info"]
        assert info["blocks"] == complete, cut
        assert info["samples"] == 2 * complete
        assert info["torn_tail"] == (cut not in bounds), cut
        if info["torn_tail"]:
            assert info["torn_bytes"] == cut - max(b for b in bounds if b <= cut)
            assert info["torn_reason"]


def test_torn_header_and_bad_magic(tmp_path):
    q = tmp_path / "h.bin"
    q.write_bytes(MAGIC[:3])
    assert read_recording(str(q))["info"]["torn_tail"]
    q.write_bytes(b"NOTAREC!" + b"\0" * 20)
    with pytest.raises(ValueError, match="bad magic"):
        read_recording(str(q))


def test_crc_mismatch_last_record_is_torn_tail(tmp_path):
    p = tmp_path / "rec.bin"
    _write(p, [0, 10], events=False)
    data = bytearray(p.read_bytes())
    data[-3] ^= 0xFF  # flip bits in the last payload (e.g. a partially written sector)
    p.write_bytes(bytes(data))
    info = read_recording(str(p))["info"]
    assert info["torn_tail"] and "CRC" in info["torn_reason"] and info["blocks"] == 1


def test_crc_mismatch_inside_is_reported_as_corrupt(tmp_path):
    p = tmp_path / "rec.bin"
    _write(p, [0, 10, 20], events=False)
    data = bytearray(p.read_bytes())
    data[len(MAGIC) + 20] ^= 0xFF  # inside the first payload
    p.write_bytes(bytes(data))
    info = read_recording(str(p))["info"]
    assert info["corrupt"] and not info["torn_tail"] and info["blocks"] == 0


def test_meta_record_is_read_and_files_without_it_still_read(tmp_path):
    from mrairc_rt.clients.recorder import META_TOPIC, make_meta

    p = tmp_path / "m.rec"
    with RecordingWriter(str(p)) as w:
        meta = make_meta(telemetry_endpoint="tcp://127.0.0.1:5556", topics=["tel"], command_endpoint=None,
                         status={"controller": "irc", "timing": {"ticks": 3}}, args={"seconds": 1.0}, now=1.8e9)
        w.write(META_TOPIC, msgpack.packb(meta, use_bin_type=True))
        w.write("tel", _block(0, 10))
    r = read_recording(str(p))
    assert r["meta"]["status"] == {"controller": "irc", "timing": {"ticks": 3}}
    assert r["meta"]["created_utc"] == "2027-01-15T08:00:00Z" and r["meta"]["recorder"]["args"] == {"seconds": 1.0}
    assert r["info"]["records"] == 2 and r["info"]["samples"] == 10 and r["events"] == [] and r["stats"] == []
    q = tmp_path / "old.rec"
    _write(q, [0, 10])  # as the recorder wrote before the meta record existed
    assert read_recording(str(q))["meta"] is None

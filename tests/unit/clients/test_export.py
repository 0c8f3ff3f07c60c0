"""mrairc-rt export: HDF5 (NeXus-like), NPZ and CSV from a recording, streamed. Expected values come from the
synthetic blocks themselves (mrairc_rt.clients.synthetic.block, rebuilt here), not from the reader under test.
No sockets."""

from __future__ import annotations

import csv
import json
import sys
import tracemalloc

import msgpack
import numpy as np
import pytest

from mrairc_rt import protocol as proto
from mrairc_rt.cli import main as cli_main
from mrairc_rt.clients import export as ex
from mrairc_rt.clients.recorder import MAGIC, RecordingReader, RecordingWriter, read_recording
from mrairc_rt.clients.synthetic import block, write_synthetic

STATUS = {"version": 1, "controller": "mrairc", "kd": 1074.0, "law": "mmst", "rate_hz": 10000.0,
          "endpoints": {"command": "tcp://127.0.0.1:5555"}, "rt": [{"name": "sched_fifo", "ok": False}]}


def expected(seconds: float, gap_every: int | None, seed: int = 0, block_samples: int = 100) -> dict:
    """The columns the synthetic writer put in the file, rebuilt from its block generator."""
    rng = np.random.default_rng(seed)
    cols: dict[str, list] = {k: [] for k in ("seq",) + proto.COLUMNS}
    for b in range(int(round(seconds * 10000 / block_samples))):
        if gap_every and b % gap_every == gap_every - 1:
            continue
        d = block(b * block_samples, block_samples, 1e-4, rng)
        cols["seq"] += range(b * block_samples, (b + 1) * block_samples)
        for k in proto.COLUMNS:
            cols[k] += d[k]
    return {k: np.asarray(v) for k, v in cols.items()}


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    p = tmp_path_factory.mktemp("rec") / "run.rec"
    # 3 s, every 7th block left out: gaps in the middle; events every second; a meta record with a status reply
    info = write_synthetic(str(p), 3.0, gap_every=7, scan_every_s=1.0, status=STATUS)
    return p, info, expected(3.0, 7)


def test_streaming_reader_matches_the_blocks_and_bounds_chunks(rec):
    p, info, exp = rec
    rd = RecordingReader(str(p), chunk_samples=1000)
    chunks = [c for c in rd if not hasattr(c, "topic")]
    assert all(c.samples <= 1000 + 99 for c in chunks)  # a chunk closes at the first block past the bound
    np.testing.assert_array_equal(np.concatenate([c.columns["seq"] for c in chunks]), exp["seq"])
    np.testing.assert_array_equal(np.concatenate([c.columns["y"] for c in chunks]), exp["y"])
    assert [c.start for c in chunks] == list(np.cumsum([0] + [c.samples for c in chunks[:-1]]))
    assert rd.info["samples"] == info["samples"] and rd.info["blocks"] == info["blocks"]
    # 300 blocks, every 7th missing: 42 holes of 100 samples (the last block, 299, is not a skipped one)
    assert rd.info["gaps"] == 42 and rd.info["missing"] == 4200
    gaps = [g for c in chunks for g in c.gaps]
    assert [g[3] for g in gaps] == [100] * 42
    assert all(exp["seq"][g[0]] == g[2] and g[2] - g[1] == 100 for g in gaps)
    assert rd.meta["status"]["kd"] == 1074.0 and rd.meta["kind"] == "mrairc-rt recording"


def test_read_recording_is_built_on_the_stream_and_keeps_its_contract(rec):
    p, info, exp = rec
    r = read_recording(str(p))
    for k in ("seq",) + proto.COLUMNS:
        np.testing.assert_array_equal(r[k], exp[k])
    assert r["seg"].dtype == np.int64 and r["y"].dtype == np.float64
    assert len(r["events"]) == info["events"] and len(r["stats"]) == info["stats"]
    assert r["meta"]["status"] == STATUS
    assert r["info"]["records"] == 1 + info["blocks"] + info["events"] + info["stats"]


def test_h5_nexus_layout_units_and_values(rec, tmp_path):
    h5py = pytest.importorskip("h5py")
    p, info, exp = rec
    out = tmp_path / "run.h5"
    s = ex.export(p, "h5", out, chunk_samples=1024)
    assert s["samples"] == len(exp["seq"]) and s["gaps"] == 42 and s["meta"]
    with h5py.File(out, "r") as f:
        assert f.attrs["NX_class"] == "NXroot" and f.attrs["default"] == "entry"
        e = f["entry"]
        assert e.attrs["NX_class"] == "NXentry" and e.attrs["default"] == "telemetry"
        tel = e["telemetry"]
        assert tel.attrs["NX_class"] == "NXdata" and tel.attrs["signal"] == "y" and list(tel.attrs["axes"]) == ["t"]
        for k in ("seq",) + proto.COLUMNS:
            np.testing.assert_array_equal(tel[k][...], exp[k])
            assert "units" in tel[k].attrs and tel[k].attrs["long_name"]
            assert tel[k].maxshape == (None,) and tel[k].chunks is not None  # resizable, chunked: streamed
        assert tel["y"].attrs["units"] == "um" and tel["u"].attrs["units"] == "V" and tel["t"].attrs["units"] == "s"
        assert tel["kd"].attrs["units"] == "V/(um*s)" and tel["kt"].attrs["units"] == "1/s"
        g = e["gaps"]
        assert g.attrs["gaps"] == 42 and g.attrs["missing"] == 4200 and len(g["index"]) == 42
        np.testing.assert_array_equal(exp["seq"][g["index"][...]], g["seq0"][...])
        assert np.all(g["seq0"][...] - g["seq_expected"][...] == 100) and np.all(g["missing"][...] == 100)
        b = e["blocks"]
        assert len(b["seq0"]) == info["blocks"] and set(b["controller"].asstr()[...]) == {"mrairc"}
        np.testing.assert_array_equal(b["load_est_g"][...], 400.0)
        assert b["t_recv"].attrs["units"] == "s"
        ev = e["events"]
        assert len(ev["json"]) == info["events"] and set(ev["event"].asstr()[...]) == {"scan_finished"}
        assert json.loads(ev["json"].asstr()[0])["scan_id"] == 1
        st = e["stats"]
        assert len(st["json"]) == info["stats"] and st["late_p99_us"].attrs["units"] == "us"
        np.testing.assert_array_equal(st["ticks"][...], 10000 * np.arange(1, info["stats"] + 1))
        d = e["instrument/daemon"]
        assert d.attrs["NX_class"] == "NXcollection"
        assert d.attrs["controller"] == "mrairc" and d.attrs["kd"] == 1074.0
        assert d.attrs["endpoints.command"] == "tcp://127.0.0.1:5555"
        assert json.loads(d.attrs["rt"]) == STATUS["rt"] and json.loads(d["json"][()]) == STATUS
        r = e["recording"]
        assert r.attrs["torn_tail"] == np.False_ and r.attrs["records"] == s["blocks"] + s["events"] + s["stats"] + 1
        assert json.loads(r["meta_json"][()])["status"] == STATUS


def test_npz_holds_the_same_arrays_and_loads_without_pickle(rec, tmp_path):
    p, info, exp = rec
    out = tmp_path / "run.npz"
    ex.export(p, "npz", out, chunk_samples=1024)
    with np.load(out, allow_pickle=False) as z:
        for k in ("seq",) + proto.COLUMNS:
            np.testing.assert_array_equal(z[k], exp[k])
            assert z[k].dtype == (np.int64 if k in ("seq",) + proto.INT_COLUMNS else np.float64)
        units = json.loads(str(z["units_json"]))
        assert units["y"] == "um" and units["u"] == "V"
        assert len(z["gaps_index"]) == 42 and np.all(z["gaps_missing"] == 100)
        assert [json.loads(x)["scan_id"] for x in z["events_json"]] == list(range(1, info["events"] + 1))
        assert len(z["stats_json"]) == info["stats"] and set(z["blocks_controller"]) == {"mrairc"}
        assert json.loads(str(z["meta_json"]))["status"] == STATUS
        assert json.loads(str(z["info_json"]))["gaps"] == 42
    assert not [q for q in tmp_path.iterdir() if q.name.startswith(".export-")]  # spools removed


def test_csv_rows_round_trip_exactly_and_messages_go_beside_it(rec, tmp_path):
    p, info, exp = rec
    out = tmp_path / "run.csv"
    ex.export(p, "csv", out, chunk_samples=1024)
    with open(out, newline="") as f:
        rows = list(csv.reader(f))
    head, body = rows[0], rows[1:]
    assert head[:4] == ["seq", "t_s", "y_d_um", "y_um"] and head[-3:] == ["controller", "law", "load_est_g"]
    assert len(body) == len(exp["seq"])
    cols = list(zip(*body))
    names = [ex.CSV_NAMES[k] for k in ("seq",) + proto.COLUMNS]
    for k, name in zip(("seq",) + proto.COLUMNS, names):
        got = np.asarray(cols[head.index(name)], dtype=exp[k].dtype)
        np.testing.assert_array_equal(got, exp[k])  # repr() round-trips floats exactly
    lines = [json.loads(x) for x in open(ex.messages_path(out))]
    kinds = [x["kind"] for x in lines]
    assert kinds[0] == "export" and kinds[-1] == "info"
    assert kinds.count("gap") == 42 and kinds.count("event") == info["events"] and kinds.count("meta") == 1
    assert lines[0]["columns"]["y_um"]["units"] == "um"


def test_chunk_size_does_not_change_the_result(rec, tmp_path):
    p, _, _ = rec
    a, b = tmp_path / "a.npz", tmp_path / "b.npz"
    ex.export(p, "npz", a, chunk_samples=1024)
    ex.export(p, "npz", b, chunk_samples=1_000_000)
    with np.load(a) as za, np.load(b) as zb:
        assert sorted(za.files) == sorted(zb.files)
        for k in za.files:
            if k != "info_json":
                np.testing.assert_array_equal(za[k], zb[k])


def test_torn_tail_is_exported_up_to_it_and_damage_inside_exits_1(tmp_path, capsys):
    p = tmp_path / "r.rec"
    write_synthetic(str(p), 0.5, meta=False)  # an older recording: no meta record
    data = p.read_bytes()
    cut = tmp_path / "cut.rec"
    cut.write_bytes(data[:-500])
    rc = cli_main(["export", str(cut), "--to", "npz", "--json"])
    s = json.loads(capsys.readouterr().out)
    assert rc == 0 and s["torn_tail"] and not s["meta"] and s["samples"] == s["blocks"] * 100
    with np.load(tmp_path / "cut.npz") as z:
        assert len(z["y"]) == s["samples"] and json.loads(str(z["meta_json"])) is None
    bad = bytearray(data)
    bad[len(MAGIC) + 30] ^= 0xFF  # inside the first record
    (tmp_path / "bad.rec").write_bytes(bytes(bad))
    rc = cli_main(["export", str(tmp_path / "bad.rec"), "--to", "csv"])
    err = capsys.readouterr().err
    assert rc == 1 and "damaged" in err


def test_existing_output_is_refused_and_a_failed_export_leaves_nothing(rec, tmp_path, capsys, monkeypatch):
    p, _, _ = rec
    out = tmp_path / "x.npz"
    out.write_bytes(b"keep")
    rc = cli_main(["export", str(p), "--to", "npz", "--out", str(out)])
    assert rc == 2 and "--force" in capsys.readouterr().err and out.read_bytes() == b"keep"

    def boom(self, c):
        raise OSError("disk full")

    monkeypatch.setattr(ex._NpzWriter, "telemetry", boom)
    with pytest.raises(OSError, match="disk full"):
        ex.export(p, "npz", tmp_path / "y.npz")
    assert sorted(q.name for q in tmp_path.iterdir()) == ["x.npz"]


def test_missing_h5py_is_a_clear_error(rec, tmp_path, capsys, monkeypatch):
    p, _, _ = rec
    monkeypatch.setitem(sys.modules, "h5py", None)
    rc = cli_main(["export", str(p), "--to", "h5", "--out", str(tmp_path / "x.h5")])
    err = capsys.readouterr().err
    assert rc == 2 and "pip install 'mrairc-rt[h5]'" in err and "Traceback" not in err
    assert not list(tmp_path.iterdir())


def test_bad_recording_and_bad_flags(tmp_path, capsys):
    q = tmp_path / "n.rec"
    q.write_bytes(b"NOTAREC!" + b"\0" * 20)
    assert cli_main(["export", str(q), "--to", "npz"]) == 2 and "bad magic" in capsys.readouterr().err
    assert cli_main(["export", str(tmp_path / "none.rec"), "--to", "npz"]) == 2
    assert "not found" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        cli_main(["export", str(q), "--to", "xls"])
    assert e.value.code == 2 and "--to" in capsys.readouterr().err


def _peak_bytes(fn) -> int:
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


@pytest.mark.parametrize("fmt", ["npz", "csv"] + (["h5"] if ex._h5py_available() else []))
def test_memory_does_not_grow_with_the_recording(tmp_path, fmt):
    # Python-heap peak while exporting 1.5 s and 6 s of telemetry with small chunks: the same bound, far below the
    # file's size (a whole-file reader would need at least the file, 6 MB, plus the arrays)
    peaks = {}
    for seconds in (1.5, 6.0):
        p = tmp_path / f"r{seconds:g}.rec"
        write_synthetic(str(p), seconds)
        peaks[seconds] = _peak_bytes(lambda: ex.export(p, fmt, tmp_path / f"o{seconds:g}.{fmt}", chunk_samples=1024))
        size = p.stat().st_size
    assert peaks[6.0] < 1.1 * peaks[1.5] + 64_000, peaks
    assert peaks[6.0] < size / 3, (peaks, size)


def test_reader_memory_is_bounded_by_the_chunk(tmp_path):
    peaks = {}
    for seconds in (2.0, 8.0):
        p = tmp_path / f"r{seconds:g}.rec"
        write_synthetic(str(p), seconds)
        peaks[seconds] = _peak_bytes(lambda: [None for _ in RecordingReader(str(p), chunk_samples=2048)])
    assert peaks[8.0] < 1.1 * peaks[2.0] + 64_000, peaks
    assert peaks[8.0] < p.stat().st_size / 4, peaks


def test_unknown_topics_are_kept(tmp_path):
    p = tmp_path / "o.rec"
    with RecordingWriter(str(p)) as w:
        w.write("tel", msgpack.packb(block(0, 10), use_bin_type=True))
        w.write("future", msgpack.packb({"x": 1}))
    out = tmp_path / "o.npz"
    ex.export(p, "npz", out)
    with np.load(out) as z:
        assert list(z["other_topic"]) == ["future"] and json.loads(z["other_json"][0]) == {"x": 1}
        assert len(z["y"]) == 10


@pytest.mark.parametrize("fmt,comp", [("npz", "gzip")] + ([("h5", "gzip"), ("h5", "lzf")] if ex._h5py_available() else []))
def test_compressed_exports_hold_the_same_values(rec, tmp_path, fmt, comp):
    p, _, exp = rec
    out = tmp_path / f"c.{fmt}"
    s = ex.export(p, fmt, out, compression=comp)
    assert s["bytes_out"] < s["samples"] * 14 * 8  # smaller than the raw columns
    if fmt == "npz":
        with np.load(out) as z:
            np.testing.assert_array_equal(z["y"], exp["y"])
    else:
        import h5py

        with h5py.File(out) as f:
            assert f["entry/telemetry/y"].compression == comp
            np.testing.assert_array_equal(f["entry/telemetry/y"][...], exp["y"])


def test_compression_that_does_not_apply_is_refused(rec, tmp_path, capsys):
    p, _, _ = rec
    assert cli_main(["export", str(p), "--to", "csv", "--compression", "gzip", "--out", str(tmp_path / "x.csv")]) == 2
    assert "csv" in capsys.readouterr().err
    assert cli_main(["export", str(p), "--to", "npz", "--compression", "lzf", "--out", str(tmp_path / "x.npz")]) == 2
    assert "lzf" in capsys.readouterr().err and not list(tmp_path.iterdir())

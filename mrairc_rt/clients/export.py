"""``mrairc-rt export RECORDING --to h5|npz|csv [--out FILE]``: a recording (``mrairc-rt record``) in a standard
format, streamed: the file is read one record at a time (``recorder.RecordingReader``) and every writer consumes
bounded chunks of telemetry, so memory does not grow with the recording's length (an hour at 10 kHz is 36 M
samples, ~4 GB of telemetry).

* ``h5`` (needs h5py: ``pip install 'mrairc-rt[h5]'``): a NeXus-like layout, readable by any HDF5 tool::

      /                      NX_class=NXroot, default=entry, file_name, file_time, creator, source
      /entry                 NXentry: start_time, end_time, duration_s, default=telemetry
      /entry/telemetry       NXdata, signal=y, axes=t, auxiliary_signals: one 1-D dataset per column (seq and
                             protocol.COLUMNS), each with ``units`` and ``long_name``; resizable, chunked
      /entry/blocks          NXcollection: per telemetry block (start index, seq0, n, receive time, ts_s, v,
                             controller, law, load_est_g)
      /entry/gaps            NXcollection: holes in the sequence (index, seq_expected, seq0, missing); attrs
                             gaps, missing, restarts
      /entry/events          NXcollection: evt messages (t_recv, sample_index, event, json)
      /entry/stats           NXcollection: stats messages (t_recv, sample_index, json, plus one numeric
                             dataset per numeric field of the first message)
      /entry/instrument      NXinstrument; daemon/ (NXcollection): the daemon's ``status`` reply from the
                             recording's meta record, as attributes (nested keys joined with '.') and as JSON;
                             config/ (NXcollection): the config file the recorder was given, likewise
      /entry/recording       NXcollection: the recorder's meta record (JSON) and what the reader found
                             (records, torn tail, corruption) as attributes
* ``npz`` (numpy): the same arrays, flat names (``y``, ``blocks_seq0``, ``gaps_missing``, ``events_json`` ...),
  plus ``units_json``, ``meta_json``, ``info_json``. Two passes with bounded memory: the recording is read once,
  each array spooled to a temporary file beside the output; each spool is then copied into the zip as one
  ``.npy`` member (string arrays: a second pass over their spool for the width).
* ``csv``: one line per sample (``seq,t_s,y_d_um,...,controller,law,load_est_g``: units in the names), written
  chunk by chunk; events, stats, gaps, the meta record and the reader's findings go to a JSON Lines file beside
  it (``OUT.messages.jsonl``: one object per line with a ``kind`` key).

Exit status: 0 exported (a torn tail, normal after a kill, is reported but not an error), 1 exported up to
damage inside the file, 2 bad arguments, unreadable recording, or a missing optional dependency.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np

from mrairc_rt import protocol as proto
from mrairc_rt.clients.recorder import (BLOCK_FIELDS, COLUMN_DTYPES, META_TOPIC, Message, RecordingReader,
                                        TelemetryChunk)

FORMATS = ("h5", "npz", "csv")
SUFFIX = {"h5": ".h5", "npz": ".npz", "csv": ".csv"}
DEFAULT_CHUNK = 65536
#: HDF5 chunk of the telemetry datasets: 16384 float64 = 128 KiB (HDF5's advice: 10 KiB - 1 MiB)
H5_CHUNK_ROWS = 16384
#: units of a stats field, by its name's suffix (the codebase names units: _us, _ms, _s, _hz)
_SUFFIX_UNITS = (("_us", "us"), ("_ms", "ms"), ("_s", "s"), ("_hz", "Hz"), ("_um", "um"), ("_g", "g"))

COLUMN_INFO = proto.COLUMN_INFO
assert set(COLUMN_INFO) == set(COLUMN_DTYPES)
#: per-block fields: (dtype, units, description); strings are stored as variable-length UTF-8
BLOCK_INFO = {
    "start": (np.int64, "1", "index of the block's first sample in the telemetry arrays"),
    "seq0": (np.int64, "1", "sequence number of the block's first sample"),
    "n": (np.int64, "1", "samples in the block"),
    "t_recv": (np.float64, "s", "time the recorder received the block (Unix time)"),
    "ts_s": (np.float64, "s", "nominal sample period"),
    "v": (np.int64, "1", "protocol version"),
    "controller": (str, "", "active controller when the block was sent"),
    "law": (str, "", "MRAIRC's adaptive law"),
    "load_est_g": (np.float64, "g", "the MMST law's load estimate when the block was sent (NaN: none)"),
}
assert set(BLOCK_INFO) == set(BLOCK_FIELDS) | {"start"}
GAP_FIELDS = ("index", "seq_expected", "seq0", "missing")
GAP_INFO = {"index": "index of the first sample after the hole", "seq_expected": "sequence number expected there",
            "seq0": "sequence number found", "missing": "samples lost (0: seq0 < seq_expected, a daemon restart)"}
CSV_NAMES = {k: (k if u in ("1", "") else f"{k}_{u.replace('/', '_per_').replace('(', '').replace(')', '').replace('*', '_')}")
             for k, (u, _) in COLUMN_INFO.items()}
CSV_NAMES.update(t="t_s", y_d="y_d_um", y="y_um", u="u_v", kd="kd_v_per_um_s", kt="kt_per_s")


def _h5py_available() -> bool:
    try:
        import h5py  # noqa: F401, PLC0415
    except ImportError:
        return False
    return True


class ExportError(ValueError):
    """Something the user has to fix (a missing optional dependency, an existing output, ...): exit status 2."""


def _block_value(field: str, v):
    if BLOCK_INFO[field][0] is str:
        return "" if v is None else str(v)
    if v is None:
        return math.nan if BLOCK_INFO[field][0] is np.float64 else -1
    return v


def _jsonable(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None if math.isnan(x) else ("inf" if x > 0 else "-inf")
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (bytes, bytearray)):
        return x.hex()
    return x


def _dumps(x) -> str:
    return json.dumps(_jsonable(x), separators=(",", ":"), allow_nan=False)


def _flatten(d: dict, prefix: str = "") -> dict:
    """Nested maps as one level with '.'-joined keys (for HDF5 attributes); None values are left out."""
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        elif v is not None:
            out[key] = v
    return out


def _numeric(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


class _Writer:
    """The interface every format implements: ``telemetry(chunk)``, ``message(msg)``, ``finish(info, meta)``,
    ``abort()``; ``path`` is where it writes (the final name is given by the caller after ``finish``)."""

    def __init__(self, path: Path, compression: str | None) -> None:
        self.path = path
        self.compression = compression

    def telemetry(self, c: TelemetryChunk) -> None:
        raise NotImplementedError

    def message(self, m: Message) -> None:
        raise NotImplementedError

    def finish(self, info: dict, meta: dict | None, summary: dict) -> None:
        raise NotImplementedError

    def abort(self) -> None:
        pass


# ---- HDF5 --------------------------------------------------------------------------------------------------------
class _H5Writer(_Writer):
    FLUSH_MESSAGES = 1024

    def __init__(self, path: Path, compression: str | None, chunk_samples: int, source: str) -> None:
        super().__init__(path, compression)
        try:
            import h5py  # noqa: PLC0415
        except ImportError as e:
            raise ExportError("--to h5 needs h5py, an optional dependency: pip install 'mrairc-rt[h5]' "
                              "(or export --to npz / csv)") from e
        from mrairc_rt import __version__  # noqa: PLC0415

        self.h5py = h5py
        self.rows = min(H5_CHUNK_ROWS, max(1024, int(chunk_samples)))
        # written once, front to back: a small chunk cache per dataset (the one being filled) keeps memory flat;
        # HDF5's default, 1 MiB per dataset, fills up over ~20 min of recording for the per-block tables
        self.f = h5py.File(path, "w", rdcc_nbytes=2 * H5_CHUNK_ROWS * 8)
        f = self.f
        # and a capped metadata cache: HDF5's adaptive default (up to 32 MiB) grows with the chunk indexes, i.e.
        # with the recording's length
        mdc = f.id.get_mdc_config()
        mdc.set_initial_size, mdc.initial_size, mdc.min_size, mdc.max_size = True, 1 << 20, 1 << 20, 4 << 20
        f.id.set_mdc_config(mdc)
        f.attrs.update(NX_class="NXroot", default="entry", file_name=path.name.removesuffix(".part"),
                       file_time=time.strftime("%Y-%m-%dT%H:%M:%S%z"), creator=f"mrairc-rt export {__version__}",
                       source=str(source))
        self.entry = f.create_group("entry")
        self.entry.attrs.update(NX_class="NXentry", default="telemetry", title=f"mrairc-rt recording {source}")
        self.tel = self.entry.create_group("telemetry")
        self.tel.attrs.update(NX_class="NXdata", signal="y", axes=["t"], t_indices=0,
                              auxiliary_signals=[k for k in COLUMN_INFO if k not in ("y", "t", "seq")])
        for k, (units, desc) in COLUMN_INFO.items():
            self._dataset(self.tel, k, COLUMN_DTYPES[k], units, desc)
        self.blocks = self._collection("blocks", "per telemetry block")
        for k, (dt, units, desc) in BLOCK_INFO.items():
            self._dataset(self.blocks, k, dt, units, desc, rows=1024)
        self.gaps = self._collection("gaps", "holes in the telemetry sequence (protocol.SeqTracker)")
        for k in GAP_FIELDS:
            self._dataset(self.gaps, k, np.int64, "1", GAP_INFO[k], rows=64)
        self.msg_groups = {}
        for name, desc in (("events", "evt messages, as JSON"), ("stats", "stats messages (about 1/s), as JSON"),
                           ("other", "records of topics this exporter does not know, as JSON")):
            g = self._collection(name, desc)
            self._dataset(g, "t_recv", np.float64, "s", "receive time (Unix time)", rows=256)
            self._dataset(g, "sample_index", np.int64, "1", "telemetry samples received before it", rows=256)
            self._dataset(g, "json", str, "", "the message, as JSON", rows=256)
            if name == "events":
                self._dataset(g, "event", str, "", "the event's name", rows=256)
            if name == "other":
                self._dataset(g, "topic", str, "", "the record's topic", rows=256)
            self.msg_groups[name] = g
        self.pending: dict[str, list] = {k: [] for k in self.msg_groups}
        self.stats_keys: list[str] | None = None
        self.t_first = None
        self.t_last = None

    def _collection(self, name: str, desc: str):
        g = self.entry.create_group(name)
        g.attrs.update(NX_class="NXcollection", description=desc)
        return g

    def _dataset(self, group, name: str, dtype, units: str, desc: str, rows: int | None = None):
        """A resizable 1-D dataset, chunked by ``rows`` (default: the telemetry chunk; per-block and per-message
        tables use smaller chunks, so that a short table does not take a whole telemetry-sized chunk)."""
        dt = self.h5py.string_dtype("utf-8") if dtype is str else dtype
        kw = {}
        if self.compression and dtype is not str:
            kw["compression"] = self.compression
        ds = group.create_dataset(name, shape=(0,), maxshape=(None,), dtype=dt, chunks=(rows or self.rows,), **kw)
        if units:
            ds.attrs["units"] = units
        ds.attrs["long_name"] = desc
        return ds

    @staticmethod
    def _append(ds, values) -> None:
        n = ds.shape[0]
        m = len(values)
        if not m:
            return
        ds.resize((n + m,))
        ds[n:n + m] = values

    def telemetry(self, c: TelemetryChunk) -> None:
        for k, a in c.columns.items():
            self._append(self.tel[k], a)
        for k, (dt, _, _) in BLOCK_INFO.items():
            vals = [_block_value(k, v) for v in c.blocks[k]]
            self._append(self.blocks[k], vals if dt is str else np.asarray(vals, dtype=dt))
        if c.gaps:
            g = np.asarray([[-1 if x is None else x for x in row] for row in c.gaps], dtype=np.int64)
            for j, k in enumerate(GAP_FIELDS):
                self._append(self.gaps[k], g[:, j])
        if c.blocks["t_recv"]:
            self.t_first = c.blocks["t_recv"][0] if self.t_first is None else self.t_first
            self.t_last = c.blocks["t_recv"][-1]

    def message(self, m: Message) -> None:
        if m.topic == META_TOPIC:
            return  # the meta record goes into /entry/instrument and /entry/recording at the end
        name = {"evt": "events", "stats": "stats"}.get(m.topic, "other")
        if name == "stats" and self.stats_keys is None and isinstance(m.data, dict):
            self.stats_keys = [k for k, v in m.data.items() if _numeric(v)]
            for k in self.stats_keys:
                units = next((u for suf, u in _SUFFIX_UNITS if k.endswith(suf)), "")
                self._dataset(self.msg_groups["stats"], k, np.float64, units, f"the stats field {k!r} (NaN: absent)",
                              rows=256)
        self.pending[name].append(m)
        if len(self.pending[name]) >= self.FLUSH_MESSAGES:
            self._flush(name)

    def _flush(self, name: str) -> None:
        ms = self.pending[name]
        if not ms:
            return
        g = self.msg_groups[name]
        self._append(g["t_recv"], np.asarray([m.t_recv for m in ms], dtype=np.float64))
        self._append(g["sample_index"], np.asarray([m.sample_index for m in ms], dtype=np.int64))
        self._append(g["json"], [_dumps(m.data) for m in ms])
        if name == "events":
            self._append(g["event"], [str(m.data.get("event", "")) if isinstance(m.data, dict) else "" for m in ms])
        elif name == "other":
            self._append(g["topic"], [m.topic for m in ms])
        elif name == "stats":
            for k in self.stats_keys or ():
                vals = [m.data.get(k) if isinstance(m.data, dict) else None for m in ms]
                self._append(g[k], np.asarray([float(v) if _numeric(v) else math.nan for v in vals]))
        ms.clear()

    def _attrs(self, group, d: dict) -> None:
        for k, v in _flatten(d).items():
            if isinstance(v, (bool, int, float, str)):
                group.attrs[k] = v
            elif isinstance(v, list) and v and all(isinstance(x, str) for x in v):
                group.attrs[k] = v
            elif isinstance(v, list) and v and all(_numeric(x) for x in v):
                group.attrs[k] = np.asarray(v, dtype=np.float64)
            else:  # mixed or nested lists, empty lists
                group.attrs[k] = _dumps(v)

    def finish(self, info: dict, meta: dict | None, summary: dict) -> None:
        for name in self.pending:
            self._flush(name)
        e = self.entry
        if self.t_first is not None:
            fmt = "%Y-%m-%dT%H:%M:%S"
            e.attrs.update(start_time=time.strftime(fmt, time.gmtime(self.t_first)) + "Z",
                           end_time=time.strftime(fmt, time.gmtime(self.t_last)) + "Z",
                           duration_s=float(self.t_last - self.t_first))
        n = self.tel["seq"].shape[0]
        ts = self.blocks["ts_s"][0] if self.blocks["ts_s"].shape[0] else math.nan
        self.tel.attrs.update(samples=n, ts_s=float(ts))
        self.gaps.attrs.update(gaps=int(info.get("gaps", 0)), missing=int(info.get("missing", 0)),
                               restarts=int(info.get("restarts", 0)))
        inst = e.create_group("instrument")
        inst.attrs.update(NX_class="NXinstrument", name="mrairc-rt daemon (piezo nanopositioning stage controller)")
        rec = self._collection("recording", "the recording file: the recorder's meta record and what the reader found")
        self._attrs(rec, {k: v for k, v in info.items() if v is not None})
        rec.attrs["summary_json"] = _dumps(summary)
        if meta is None:
            rec.attrs["meta"] = "none: the recording has no meta record (written before it existed)"
            return
        rec.create_dataset("meta_json", data=_dumps(meta), dtype=self.h5py.string_dtype("utf-8"))
        self._attrs(rec, {k: v for k, v in meta.items() if k not in ("status", "config")})
        for name, key, desc in (("daemon", "status", "the daemon's status reply when the recording started"),
                                ("config", "config", "the config file the recorder was given (--config)")):
            g = inst.create_group(name)
            g.attrs.update(NX_class="NXcollection", description=desc)
            d = meta.get(key)
            if isinstance(d, dict):
                self._attrs(g, d)
                g.create_dataset("json", data=_dumps(d), dtype=self.h5py.string_dtype("utf-8"))
            else:
                g.attrs["missing"] = meta.get(f"{key}_error") or "not recorded"

    def close(self) -> None:
        self.f.close()

    def abort(self) -> None:
        try:
            self.f.close()
        except Exception:  # noqa: BLE001, S110
            pass


# ---- NPZ -----------------------------------------------------------------------------------------------------------
class _Spool:
    """One array being collected on disk: raw little-endian values (numbers), or one JSON string per line."""

    def __init__(self, directory: str, name: str, dtype) -> None:
        self.name = name
        self.dtype = dtype
        self.count = 0
        self.width = 0  # strings: the longest, in characters
        self.path = os.path.join(directory, name + (".txt" if dtype is str else ".bin"))
        self.f = open(self.path, "w" if dtype is str else "wb",  # noqa: SIM115
                      **({"encoding": "utf-8", "newline": "\n"} if dtype is str else {}))

    def add(self, values) -> None:
        if self.dtype is str:
            for v in values:
                line = json.dumps(v)  # a JSON string literal: no raw newline inside
                self.width = max(self.width, len(v))
                self.f.write(line + "\n")
                self.count += 1
        else:
            a = np.ascontiguousarray(values, dtype=np.dtype(self.dtype).newbyteorder("<"))
            self.f.write(a.tobytes())
            self.count += len(a)

    def into(self, zf: zipfile.ZipFile) -> None:
        self.f.close()
        if self.dtype is str:
            dt = np.dtype(f"<U{max(1, self.width)}")
        else:
            dt = np.dtype(self.dtype).newbyteorder("<")
        header = {"descr": np.lib.format.dtype_to_descr(dt), "fortran_order": False, "shape": (self.count,)}
        with zf.open(self.name + ".npy", "w", force_zip64=True) as out:
            np.lib.format.write_array_header_1_0(out, header)
            if self.dtype is str:
                with open(self.path, encoding="utf-8") as src:
                    batch = []
                    for line in src:
                        batch.append(json.loads(line))
                        if len(batch) == 256:
                            out.write(np.asarray(batch, dtype=dt).tobytes())
                            batch = []
                    if batch:
                        out.write(np.asarray(batch, dtype=dt).tobytes())
            else:
                with open(self.path, "rb") as src:
                    shutil.copyfileobj(src, out, 1 << 16)
        os.unlink(self.path)


class _NpzWriter(_Writer):
    def __init__(self, path: Path, compression: str | None, chunk_samples: int, source: str) -> None:
        super().__init__(path, compression)
        if compression not in (None, "gzip"):
            raise ExportError(f"--compression {compression} is not available for npz (use gzip: zip deflate)")
        self.tmp = tempfile.TemporaryDirectory(prefix=".export-", dir=str(path.parent))
        self.spools: dict[str, _Spool] = {}
        d = self.tmp.name
        for k, dt in COLUMN_DTYPES.items():
            self.spools[k] = _Spool(d, k, dt)
        for k, (dt, _, _) in BLOCK_INFO.items():
            self.spools[f"blocks_{k}"] = _Spool(d, f"blocks_{k}", dt)
        for k in GAP_FIELDS:
            self.spools[f"gaps_{k}"] = _Spool(d, f"gaps_{k}", np.int64)
        for name in ("events", "stats", "other"):
            self.spools[f"{name}_t_recv"] = _Spool(d, f"{name}_t_recv", np.float64)
            self.spools[f"{name}_sample_index"] = _Spool(d, f"{name}_sample_index", np.int64)
            self.spools[f"{name}_json"] = _Spool(d, f"{name}_json", str)
        self.spools["other_topic"] = _Spool(d, "other_topic", str)
        self.source = source

    def telemetry(self, c: TelemetryChunk) -> None:
        for k, a in c.columns.items():
            self.spools[k].add(a)
        for k in BLOCK_INFO:
            self.spools[f"blocks_{k}"].add([_block_value(k, v) for v in c.blocks[k]])
        if c.gaps:
            g = np.asarray([[-1 if x is None else x for x in row] for row in c.gaps], dtype=np.int64)
            for j, k in enumerate(GAP_FIELDS):
                self.spools[f"gaps_{k}"].add(g[:, j])

    def message(self, m: Message) -> None:
        if m.topic == META_TOPIC:
            return
        name = {"evt": "events", "stats": "stats"}.get(m.topic, "other")
        self.spools[f"{name}_t_recv"].add([m.t_recv])
        self.spools[f"{name}_sample_index"].add([m.sample_index])
        self.spools[f"{name}_json"].add([_dumps(m.data)])
        if name == "other":
            self.spools["other_topic"].add([m.topic])

    def finish(self, info: dict, meta: dict | None, summary: dict) -> None:
        ct = zipfile.ZIP_DEFLATED if self.compression == "gzip" else zipfile.ZIP_STORED
        units = {k: u for k, (u, _) in COLUMN_INFO.items()}
        units.update({f"blocks_{k}": u for k, (_, u, _) in BLOCK_INFO.items()})
        units.update({f"{n}_t_recv": "s" for n in ("events", "stats", "other")})
        with zipfile.ZipFile(self.path, "w", compression=ct, allowZip64=True) as zf:
            for sp in self.spools.values():
                sp.into(zf)
            for name, obj in (("units_json", units), ("meta_json", meta),
                              ("info_json", {**info, "summary": summary, "source": self.source}),
                              ("descriptions_json", {k: d for k, (_, d) in COLUMN_INFO.items()})):
                text = _dumps(obj)
                with zf.open(name + ".npy", "w") as out:
                    a = np.asarray(text, dtype=f"<U{max(1, len(text))}")
                    np.lib.format.write_array(out, a, allow_pickle=False)
        self.tmp.cleanup()

    def abort(self) -> None:
        for sp in self.spools.values():
            try:
                sp.f.close()
            except Exception:  # noqa: BLE001, S110
                pass
        self.tmp.cleanup()


# ---- CSV -----------------------------------------------------------------------------------------------------------
class _CsvWriter(_Writer):
    def __init__(self, path: Path, compression: str | None, chunk_samples: int, source: str) -> None:
        super().__init__(path, compression)
        if compression:
            raise ExportError("--compression does not apply to csv (compress the file afterwards)")
        self.side_path = messages_path(path)
        self.f = open(path, "w", encoding="utf-8", newline="")  # noqa: SIM115
        self.side = open(self.side_path, "w", encoding="utf-8", newline="\n")  # noqa: SIM115
        cols = [CSV_NAMES[k] for k in COLUMN_DTYPES] + ["controller", "law", "load_est_g"]
        self.f.write(",".join(cols) + "\r\n")
        self.side.write(_dumps({"kind": "export", "source": source, "csv": path.name.removesuffix(".part"),
                                "columns": {CSV_NAMES[k]: {"units": u, "description": d}
                                            for k, (u, d) in COLUMN_INFO.items()}}) + "\n")

    ROWS = 8192  # rows formatted at once: Python objects for them are the CSV writer's memory

    def telemetry(self, c: TelemetryChunk) -> None:
        n = np.asarray(c.blocks["n"], dtype=np.int64)
        extra = [np.repeat(np.asarray([_block_value(k, v) for v in c.blocks[k]], dtype=object), n)
                 for k in ("controller", "law", "load_est_g")]
        arrays = [c.columns[k] for k in COLUMN_DTYPES] + extra
        for i in range(0, c.samples, self.ROWS):
            cols = [a[i:i + self.ROWS].tolist() for a in arrays]
            lines = [",".join(["" if (type(x) is float and x != x) else repr(x) if type(x) is float else str(x)
                               for x in row]) for row in zip(*cols)]
            lines.append("")
            self.f.write("\r\n".join(lines))
        for row in c.gaps:
            self.side.write(_dumps({"kind": "gap", **dict(zip(GAP_FIELDS, row))}) + "\n")

    def message(self, m: Message) -> None:
        kind = {"evt": "event", "stats": "stats", META_TOPIC: "meta"}.get(m.topic, "other")
        self.side.write(_dumps({"kind": kind, "topic": m.topic, "t_recv": m.t_recv, "sample_index": m.sample_index,
                                "data": m.data}) + "\n")

    def finish(self, info: dict, meta: dict | None, summary: dict) -> None:
        self.side.write(_dumps({"kind": "info", **info, "summary": summary}) + "\n")
        self.f.close()
        self.side.close()

    def abort(self) -> None:
        for fh in (self.f, self.side):
            try:
                fh.close()
            except Exception:  # noqa: BLE001, S110
                pass
        try:
            os.unlink(self.side_path)
        except OSError:
            pass


def messages_path(csv_path: Path) -> Path:
    """The JSON Lines file written beside a CSV export."""
    name = csv_path.name.removesuffix(".part")
    return csv_path.with_name(Path(name).stem + ".messages.jsonl")


WRITERS = {"h5": _H5Writer, "npz": _NpzWriter, "csv": _CsvWriter}


def default_out(recording: str | Path, fmt: str) -> Path:
    return Path(recording).with_suffix(SUFFIX[fmt])


def export(recording: str | Path, fmt: str, out: str | Path | None = None, *, chunk_samples: int = DEFAULT_CHUNK,
           compression: str | None = None, force: bool = False) -> dict:
    """Convert ``recording`` to ``fmt`` (h5, npz, csv), streaming; returns a summary. The output is written
    under a temporary name and renamed when complete, so a failed export leaves no partial file."""
    if fmt not in WRITERS:
        raise ExportError(f"--to must be one of {', '.join(FORMATS)}, got {fmt!r}")
    src = Path(recording)
    if not src.is_file():
        raise FileNotFoundError(f"recording not found: {src}")
    dst = Path(out) if out is not None else default_out(src, fmt)
    if dst.resolve() == src.resolve():
        raise ExportError(f"--out {dst} is the recording itself")
    if dst.exists() and not force:
        raise ExportError(f"{dst} exists (use --force to overwrite, or --out another file)")
    if not dst.parent.is_dir():
        raise ExportError(f"--out {dst}: directory {dst.parent} does not exist")
    part = dst.with_name(dst.name + ".part")
    t0 = time.perf_counter()
    reader = RecordingReader(str(src), chunk_samples)
    w = WRITERS[fmt](part, compression, chunk_samples, str(src))
    counts = {"events": 0, "stats": 0, "other": 0}
    try:
        for item in reader:
            if isinstance(item, TelemetryChunk):
                w.telemetry(item)
            else:
                w.message(item)
                if item.topic != META_TOPIC:
                    counts[{"evt": "events", "stats": "stats"}.get(item.topic, "other")] += 1
        info = dict(reader.info)
        summary = {"format": fmt, "out": str(dst), "samples": info.get("samples", 0), "blocks": info.get("blocks", 0),
                   **counts, "gaps": info.get("gaps", 0), "missing": info.get("missing", 0),
                   "meta": reader.meta is not None, "torn_tail": info.get("torn_tail", False),
                   "corrupt": info.get("corrupt", False), "torn_reason": info.get("torn_reason")}
        w.finish(info, reader.meta, summary)
        if hasattr(w, "close"):
            w.close()
    except BaseException:
        w.abort()
        part.unlink(missing_ok=True)
        raise
    os.replace(part, dst)
    if fmt == "csv":
        summary["messages"] = str(messages_path(dst))
    summary["bytes_in"] = src.stat().st_size
    summary["bytes_out"] = dst.stat().st_size
    summary["wall_s"] = round(time.perf_counter() - t0, 3)
    return summary


# ---- CLI ---------------------------------------------------------------------------------------------------------
def add_arguments(p: argparse.ArgumentParser) -> None:
    from mrairc_rt.argtypes import _integer  # noqa: PLC0415

    p.add_argument("recording", metavar="RECORDING", help="a file written by `mrairc-rt record`")
    p.add_argument("--to", required=True, choices=FORMATS, help="h5: HDF5, NeXus-like (needs h5py: "
                   "pip install 'mrairc-rt[h5]'); npz: numpy; csv: one line per sample + OUT.messages.jsonl")
    p.add_argument("--out", metavar="FILE", help="output file (default: RECORDING with the format's suffix)")
    p.add_argument("--force", action="store_true", help="overwrite an existing output")
    p.add_argument("--compression", choices=("gzip", "lzf"), default=None,
                   help="h5: per-dataset gzip or lzf; npz: gzip = zip deflate (default: none, fastest)")
    p.add_argument("--chunk-samples", type=_integer("--chunk-samples"), default=DEFAULT_CHUNK, metavar="N",
                   help="samples read and written at once (the memory bound; HDF5 chunks are at most 16384)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")


def main(args: argparse.Namespace) -> int:
    if not 1024 <= args.chunk_samples <= 10_000_000:
        raise ExportError(f"--chunk-samples must be in [1024, 10000000], got {args.chunk_samples}")
    if args.compression == "lzf" and args.to != "h5":
        raise ExportError(f"--compression lzf is for --to h5 only (npz: gzip; csv: none), got --to {args.to}")
    s = export(args.recording, args.to, args.out, chunk_samples=args.chunk_samples, compression=args.compression,
               force=args.force)
    if args.json:
        print(json.dumps(s))
    else:
        print(f"{s['out']}: {s['samples']} samples in {s['blocks']} blocks, {s['events']} events, {s['stats']} stats, "
              f"{s['gaps']} gaps ({s['missing']} samples missing); {s['bytes_out'] / 1e6:.1f} MB in {s['wall_s']:g} s"
              + ("" if s["meta"] else "; no meta record (an older recording)"))
        if fmt_msgs := s.get("messages"):
            print(f"events, stats, gaps, meta: {fmt_msgs}")
    if s["torn_tail"]:
        print(f"export: the recording ends in a torn record ({s['torn_reason']}): exported up to it", file=sys.stderr)
    if s["corrupt"]:
        print(f"export: the recording is damaged ({s['torn_reason']}): exported up to the damage only",
              file=sys.stderr)
        return 1
    return 0

"""``mrairc-rt record``: write the daemon's telemetry stream to a crash-safe file, and read it back.

File format (little-endian), designed to survive being killed mid-write:

    header   8 bytes   b"MRREC1\\n\\0"
    record   4 bytes   payload length L (uint32)
             4 bytes   CRC32 of the payload (zlib.crc32, uint32)
             L bytes   payload: msgpack array [topic (str), receive time (float, Unix s), message (bin)]
                       where message is the daemon's msgpack payload exactly as received.

The first record of a file written by ``mrairc-rt record`` has topic ``meta``: a msgpack map written by the
recorder itself (its arguments, the time, the endpoints, and the daemon's ``status`` reply when a command
endpoint was given or derivable; ``make_meta``). Files without it (older recorders, other writers) read the
same; readers skip topics they do not know.

Every record is self-delimiting and checksummed, so a file cut anywhere (SIGKILL, power loss, full disk)
reads back up to the last complete record; the readers report the torn tail (incomplete length prefix or
payload, or a CRC mismatch) instead of failing. The writer flushes after every record (so a kill loses at most
what the OS had not written), ``--fsync`` adds an fsync per second.

Reading streams: ``iter_records`` reads one record at a time, ``RecordingReader`` turns them into telemetry
chunks of bounded size and messages, and ``read_recording`` (small files) concatenates the chunks.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import struct
import sys
import time
import zlib
from dataclasses import dataclass

import msgpack
import numpy as np

from mrairc_rt import protocol as proto

MAGIC = b"MRREC1\n\0"
_HDR = struct.Struct("<II")
MAX_RECORD = 64 * 1024 * 1024
#: topic of the recorder's metadata record, the first of a file written by ``mrairc-rt record`` (docs/protocol.md)
META_TOPIC = "meta"
META_VERSION = 1


class RecordingWriter:
    def __init__(self, path: str, fsync_every_s: float | None = None) -> None:
        self.path = path
        self.f = open(path, "wb")  # noqa: SIM115
        self.f.write(MAGIC)
        self.f.flush()
        self.records = 0
        self.bytes = len(MAGIC)
        self.fsync_every_s = fsync_every_s
        self._t_sync = time.monotonic()

    def write(self, topic: str, message: bytes, t: float | None = None) -> None:
        payload = msgpack.packb([topic, time.time() if t is None else t, bytes(message)], use_bin_type=True)
        self.f.write(_HDR.pack(len(payload), zlib.crc32(payload) & 0xFFFFFFFF) + payload)
        self.f.flush()
        self.records += 1
        self.bytes += _HDR.size + len(payload)
        if self.fsync_every_s is not None and time.monotonic() - self._t_sync >= self.fsync_every_s:
            os.fsync(self.f.fileno())
            self._t_sync = time.monotonic()

    def close(self) -> None:
        if not self.f.closed:
            self.f.flush()
            try:
                os.fsync(self.f.fileno())
            except OSError:
                pass
            self.f.close()

    def __enter__(self) -> "RecordingWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def iter_records(path: str, info: dict | None = None, buffer_bytes: int = 1 << 18):
    """Yield (topic, t, message bytes) for every intact record, reading the file one record at a time (memory:
    one record plus the read buffer, whatever the file's length); fill ``info`` with what was found (records,
    bytes_ok, torn_tail, torn_reason, torn_bytes, corrupt: damage before the end)."""
    info = {} if info is None else info
    info.update(records=0, bytes_ok=0, torn_tail=False, torn_reason=None, torn_bytes=0, corrupt=False)
    with open(path, "rb", buffering=buffer_bytes) as f:
        def rest(pos: int) -> int:  # bytes from ``pos`` to the end of the file as it is now
            return os.fstat(f.fileno()).st_size - pos

        head = f.read(len(MAGIC))
        if head != MAGIC:
            if len(head) < len(MAGIC) and MAGIC.startswith(head):
                info.update(torn_tail=True, torn_reason="truncated header", torn_bytes=len(head))
                return
            raise ValueError(f"{path}: not an mrairc-rt recording (bad magic)")
        pos = len(MAGIC)
        info["bytes_ok"] = pos
        while True:
            hdr = f.read(_HDR.size)
            if not hdr:
                return
            if len(hdr) < _HDR.size:
                info.update(torn_tail=True, torn_reason="incomplete record header", torn_bytes=len(hdr))
                return
            length, crc = _HDR.unpack(hdr)
            if length > MAX_RECORD:
                info.update(torn_tail=True, torn_reason=f"implausible record length {length}", torn_bytes=rest(pos))
                return
            payload = f.read(length)
            if len(payload) < length:
                info.update(torn_tail=True, torn_reason="incomplete record payload", torn_bytes=_HDR.size + len(payload))
                return
            end = pos + _HDR.size + length
            if zlib.crc32(payload) & 0xFFFFFFFF != crc:
                if rest(end) <= 0:  # the last record: a torn write
                    info.update(torn_tail=True, torn_reason="CRC mismatch in the last record", torn_bytes=rest(pos))
                else:  # damage inside the file: stop there, say so
                    info.update(corrupt=True, torn_reason=f"CRC mismatch at offset {pos}", torn_bytes=rest(pos))
                return
            try:
                topic, t, msg = msgpack.unpackb(payload, raw=False)
            except Exception as e:  # noqa: BLE001
                info.update(torn_tail=True, torn_reason=f"undecodable record ({e})", torn_bytes=rest(pos))
                return
            pos = end
            info["records"] += 1
            info["bytes_ok"] = pos
            yield topic, t, msg


#: per-block fields of a ``tel`` message that are not per-sample columns (docs/protocol.md, "tel")
BLOCK_FIELDS = ("seq0", "n", "t_recv", "ts_s", "v", "controller", "law", "load_est_g")
#: dtypes of the sample columns (``seq`` first, then protocol.COLUMNS)
COLUMN_DTYPES = {"seq": np.int64, **{k: np.float64 for k in proto.FLOAT_COLUMNS},
                 **{k: np.int64 for k in proto.INT_COLUMNS}}


@dataclass
class Message:
    """A non-telemetry record (``evt``, ``stats``, ``meta``, or a topic this reader does not know): the
    receive time (Unix s), the decoded map, and ``sample_index``: how many telemetry samples came before it
    in the file (an index into the exported sample arrays)."""

    topic: str
    t_recv: float
    data: object
    sample_index: int


@dataclass
class TelemetryChunk:
    """Consecutive ``tel`` blocks of the file: ``start`` is the index of the first sample in the whole
    recording, ``columns`` one array per column (COLUMN_DTYPES), ``blocks`` one list per BLOCK_FIELDS entry
    plus ``start`` (sample index of each block), ``gaps`` the holes in the sequence found just before a block
    of this chunk: (sample index, expected seq, seq0 found, samples missing; 0 missing = the daemon restarted,
    seq0 below the expected)."""

    start: int
    columns: dict[str, np.ndarray]
    blocks: dict[str, list]
    gaps: list[tuple[int, int, int, int]]

    @property
    def samples(self) -> int:
        return len(self.columns["seq"])


class RecordingReader:
    """Stream a recording: iterating yields ``TelemetryChunk`` (up to ``chunk_samples`` samples, in file order)
    and ``Message`` items, holding at most one chunk in memory whatever the file's length. A message may be
    yielded before the chunk that holds the telemetry received before it (its ``sample_index`` says where it
    belongs). After the iteration ``info`` has iter_records' fields plus blocks, samples, gaps, missing,
    restarts; ``meta`` is the first ``meta`` record's map (None in files from before it existed)."""

    def __init__(self, path: str, chunk_samples: int = 65536) -> None:
        if chunk_samples < 1:
            raise ValueError("chunk_samples must be >= 1")
        self.path = str(path)
        self.chunk_samples = int(chunk_samples)
        self.info: dict = {}
        self.seq = proto.SeqTracker()
        self.meta: dict | None = None

    def __iter__(self):
        seq = self.seq = proto.SeqTracker()
        emitted = 0  # samples in chunks already yielded
        cols: dict[str, list] = {k: [] for k in COLUMN_DTYPES}
        blocks: dict[str, list] = {k: [] for k in BLOCK_FIELDS + ("start",)}
        gaps: list = []
        pending = 0

        def chunk() -> TelemetryChunk:
            c = TelemetryChunk(emitted, {k: np.concatenate(v).astype(COLUMN_DTYPES[k], copy=False)
                                         for k, v in cols.items()}, dict(blocks), list(gaps))
            for v in cols.values():
                v.clear()
            for k in blocks:
                blocks[k] = []
            gaps.clear()
            return c

        for topic, t, raw in iter_records(self.path, self.info):
            d = proto.decode_message(raw)
            if topic != "tel":
                if topic == META_TOPIC and self.meta is None and isinstance(d, dict):
                    self.meta = d
                yield Message(topic, t, d, emitted + pending)
                continue
            s0, s1 = proto.block_seq_range(d)
            n = s1 - s0
            expected = seq.next_seq
            lost = seq.add(s0, n)
            if lost or (expected is not None and s0 < expected):
                gaps.append((emitted + pending, expected, s0, lost))
            blocks["start"].append(emitted + pending)
            blocks["t_recv"].append(t)
            for k in ("seq0", "n", "ts_s", "v", "controller", "law", "load_est_g"):
                blocks[k].append(d.get(k))
            cols["seq"].append(np.arange(s0, s1, dtype=np.int64))
            for k in proto.COLUMNS:
                a = np.asarray(d[k], dtype=COLUMN_DTYPES[k])
                if len(a) != n:
                    raise ValueError(f"{self.path}: block seq0={s0} has {len(a)} values of {k!r} for n={n}")
                cols[k].append(a)
            pending += n
            if pending >= self.chunk_samples:
                yield chunk()
                emitted += pending
                pending = 0
        if pending:
            yield chunk()
            emitted += pending
        self.info.update(blocks=seq.blocks, samples=emitted, gaps=seq.gaps, missing=seq.missing,
                         restarts=seq.restarts)


def read_recording(path: str) -> dict:
    """Read a (small) recording into numpy arrays, built on the streaming ``RecordingReader`` (for long
    recordings iterate that instead, or use ``mrairc-rt export``).

    Returns a dict with one array per telemetry column (``seq`` plus protocol.COLUMNS, samples in
    arrival order), ``events`` and ``stats`` (lists of dicts), ``meta`` (the recorder's metadata record, None
    in older files), and ``info``: records, blocks, samples, gaps (holes in the sequence), missing (samples
    lost in them), restarts, torn_tail (bool), torn_reason, torn_bytes (bytes after the last intact record),
    bytes_ok, corrupt (a bad record before the end)."""
    rd = RecordingReader(path, chunk_samples=1 << 16)  # small chunks: the result is the only full-size copy
    parts: dict[str, list] = {k: [] for k in COLUMN_DTYPES}
    events, stats = [], []
    for item in rd:
        if isinstance(item, TelemetryChunk):
            for k, v in item.columns.items():
                parts[k].append(v)
        elif item.topic == "evt":
            events.append(item.data)
        elif item.topic == "stats":
            stats.append(item.data)
    out = {}
    for k, v in parts.items():
        out[k] = v[0] if len(v) == 1 else np.concatenate(v) if v else np.zeros(0, dtype=COLUMN_DTYPES[k])
        v.clear()  # free the chunks of this column before the next one is joined
    out["events"] = events
    out["stats"] = stats
    out["meta"] = rd.meta
    out["info"] = rd.info
    return out


# ---- the metadata record ----------------------------------------------------------------------------------
def _plain(x):
    """``x`` reduced to what msgpack and JSON both carry (str keys; tuples as lists; anything else as str)."""
    if x is None or isinstance(x, (bool, int, float, str)):
        return x
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return str(x)


def make_meta(*, telemetry_endpoint: str, topics: list[str], command_endpoint: str | None = None,
              status: dict | None = None, status_error: str | None = None, config_file: str | None = None,
              config: dict | None = None, args: dict | None = None, now: float | None = None) -> dict:
    """The map stored as the first record (topic ``meta``) of a recording (docs/protocol.md, "Recording
    file format")."""
    import platform  # noqa: PLC0415
    import socket  # noqa: PLC0415

    from mrairc_rt import __version__  # noqa: PLC0415

    now = time.time() if now is None else now
    return _plain({
        "v": META_VERSION, "kind": "mrairc-rt recording",
        "created_unix_s": now, "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(now)),
        "recorder": {"program": "mrairc-rt record", "version": __version__, "argv": list(sys.argv),
                     "args": args or {}, "pid": os.getpid(), "host": socket.gethostname(),
                     "python": platform.python_version()},
        "telemetry_endpoint": telemetry_endpoint, "topics": list(topics), "command_endpoint": command_endpoint,
        "status": status, "status_error": status_error, "config_file": config_file, "config": config,
    })


def _daemon_status(endpoint: str, timeout_s: float, curve=None) -> tuple[dict | None, str | None]:
    """The daemon's ``status`` reply with its whole configuration (``config`` command) under ``config``, or
    (None, why not). ``curve``: the client's CurveKeys for a daemon with authentication."""
    from mrairc_rt.clients.client import Client, DaemonError  # noqa: PLC0415

    try:
        with Client(endpoint, timeout_s, curve=curve) as c:
            st = dict(c.status())
            st["config"] = c.request("config")["config"]
    except DaemonError as e:
        return None, str(e)
    st.pop("ok", None)
    st.pop("cmd", None)
    return st, None


# ---- CLI ---------------------------------------------------------------------------------------------------
KNOWN_TOPICS = tuple(t.decode() for t in proto.TOPICS)
DEFAULT_TELEMETRY_ENDPOINT = "tcp://127.0.0.1:5556"
DEFAULT_COMMAND_ENDPOINT = "tcp://127.0.0.1:5555"


def _topics(s: str) -> list[str]:
    topics = [t.strip() for t in s.split(",") if t.strip()]
    bad = [t for t in topics if t not in KNOWN_TOPICS]
    if not topics or bad:
        raise argparse.ArgumentTypeError(f"--topics takes a comma-separated list of {', '.join(KNOWN_TOPICS)}, "
                                         f"got {s!r}" + (f" (unknown: {', '.join(bad)})" if bad else ""))
    return list(dict.fromkeys(topics))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from mrairc_rt.argtypes import _positive  # noqa: PLC0415

    parser.add_argument("--out", required=True, metavar="FILE", help="recording file to write")
    parser.add_argument("--telemetry-endpoint", metavar="URL",
                        help=f"daemon's PUB endpoint (default: from --config, else {DEFAULT_TELEMETRY_ENDPOINT})")
    parser.add_argument("--command-endpoint", metavar="URL",
                        help="daemon's command endpoint, asked for `status` once to store the daemon's state in the "
                             "recording's metadata record (default: from --config; else "
                             f"{DEFAULT_COMMAND_ENDPOINT} when --telemetry-endpoint is not given either; else none)")
    parser.add_argument("--config", metavar="FILE", help="config to take the endpoints from (its validated "
                        "contents are stored in the metadata record too)")
    parser.add_argument("--seconds", type=_positive("--seconds"), default=None,
                        help="stop after this long (default: until SIGINT/SIGTERM)")
    parser.add_argument("--topics", type=_topics, default=list(KNOWN_TOPICS), metavar="LIST",
                        help=f"comma-separated topics out of {','.join(KNOWN_TOPICS)} (default: all)")
    parser.add_argument("--fsync", action="store_true", help="fsync the file about once a second")
    parser.add_argument("--no-status", action="store_true", help="don't ask the daemon for its status")
    parser.add_argument("--status-timeout", type=_positive("--status-timeout"), default=2.0, metavar="S",
                        help="how long to wait for the status reply, s")
    parser.add_argument("--warn-after-s", type=_positive("--warn-after-s"), default=5.0, metavar="S",
                        help="warn on stderr when nothing has arrived for this long, s")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr (warnings are still printed)")
    from mrairc_rt.clients.keys import add_key_arguments  # noqa: PLC0415

    add_key_arguments(parser)


def _endpoints(args) -> tuple:
    """(config or None, telemetry endpoint, command endpoint or None) from the flags and --config, checked."""
    from mrairc_rt.clients.client import check_endpoint  # noqa: PLC0415

    cfg = None
    if args.config:
        from mrairc_rt.config import load_config  # noqa: PLC0415

        cfg = load_config(args.config)
    ep = args.telemetry_endpoint or (cfg.zmq.telemetry_endpoint if cfg is not None else DEFAULT_TELEMETRY_ENDPOINT)
    check_endpoint(ep, "--telemetry-endpoint" if args.telemetry_endpoint else "the telemetry endpoint of --config")
    cmd_ep = args.command_endpoint
    if cmd_ep is None and cfg is not None:
        cmd_ep = cfg.zmq.command_endpoint
    elif cmd_ep is None and args.telemetry_endpoint is None:
        cmd_ep = DEFAULT_COMMAND_ENDPOINT
    if cmd_ep is not None:
        check_endpoint(cmd_ep, "--command-endpoint" if args.command_endpoint else "the command endpoint")
    return cfg, ep, cmd_ep


def _warn(msg: str) -> None:
    print(f"record: warning: {msg}", file=sys.stderr)


def _record(s, w: RecordingWriter, hs, args, ep: str, stop: dict) -> tuple[int, str | None, proto.SeqTracker]:
    """Receive and write until --seconds, a signal, or a refused handshake: (messages, why refused, sequence)."""
    received = 0
    refused = None
    seq = proto.SeqTracker()
    t0 = time.monotonic()
    t_end = None if args.seconds is None else t0 + args.seconds
    t_report = t0 + 5
    t_last = t0
    warned = False
    while not stop["flag"] and (t_end is None or time.monotonic() < t_end):
        if not s.poll(200):
            if not warned and time.monotonic() - t_last >= args.warn_after_s:
                warned = True
                what = "nothing received" if not received else "nothing more received"
                why = hs.explain()
                if why:  # a refused key or a CURVE mismatch: waiting longer will not help
                    refused = why
                    break
                _warn(f"{what} from {ep} for {args.warn_after_s:g} s: is a daemon running and publishing there "
                      f"(--telemetry-endpoint)? Still waiting.")
            continue
        frames = s.recv_multipart()
        t_last = time.monotonic()
        if warned:
            warned = False
            print(f"record: receiving from {ep} again", file=sys.stderr)
        received += 1
        topic = frames[0].decode("ascii", "replace")
        w.write(topic, frames[-1])
        if topic == "tel":
            d = proto.decode_message(frames[-1])
            lost = seq.block(d)
            if lost and not args.quiet:
                print(f"record: gap of {lost} samples before seq {d['seq0']}", file=sys.stderr)
        if not args.quiet and time.monotonic() >= t_report:
            t_report += 5
            print(f"record: {seq.blocks} blocks, {seq.samples} samples, {seq.gaps} gaps", file=sys.stderr)
    return received, refused, seq


def main(args: argparse.Namespace) -> int:
    """Exit status: 0 recorded, 1 nothing at all was received, 2 bad arguments."""
    import zmq  # noqa: PLC0415

    from mrairc_rt.clients.client import _Handshakes  # noqa: PLC0415
    from mrairc_rt.clients.keys import curve_from_args  # noqa: PLC0415

    curve = curve_from_args(args)  # a missing or unusable key file: KeyFileError (exit 2), before anything starts
    cfg, ep, cmd_ep = _endpoints(args)
    topics = args.topics if isinstance(args.topics, list) else _topics(args.topics)
    status, status_error = None, None
    if cmd_ep is not None and not args.no_status:
        status, status_error = _daemon_status(cmd_ep, args.status_timeout, curve)
        if status_error:
            _warn(f"no status from {cmd_ep} ({status_error}); recording without the daemon's state")
    stop = {"flag": False}

    def _stop(signum, frame):
        stop["flag"] = True

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    ctx = zmq.Context()
    s = ctx.socket(zmq.SUB)
    w = hs = None
    try:
        s.setsockopt(zmq.LINGER, 0)
        s.setsockopt(zmq.RCVHWM, 200000)
        for t in topics:
            s.setsockopt(zmq.SUBSCRIBE, t.encode())
        for opt, val in curve.socket_options() if curve is not None else ():
            s.setsockopt(opt, val)
        hs = _Handshakes(s, curve)
        s.connect(ep)
        w = RecordingWriter(args.out, 1.0 if args.fsync else None)
        arg_map = {k: v for k, v in vars(args).items() if k != "fn" and not callable(v)}
        w.write(META_TOPIC, msgpack.packb(make_meta(
            telemetry_endpoint=ep, topics=topics, command_endpoint=cmd_ep, status=status, status_error=status_error,
            config_file=args.config, config=cfg.model_dump(mode="json") if cfg is not None else None, args=arg_map),
            use_bin_type=True))
        received, refused, seq = _record(s, w, hs, args, ep, stop)
    finally:
        if w is not None:
            w.close()
        if hs is not None:
            hs.close()
        s.close(0)
        ctx.destroy(linger=0)
    print(json.dumps({"out": args.out, "records": w.records, "bytes": w.bytes, "messages": received,
                      "blocks": seq.blocks, "samples": seq.samples, "gaps": seq.gaps, "missing": seq.missing,
                      "endpoint": ep, "command_endpoint": cmd_ep, "status_stored": status is not None}))
    if refused:
        print(f"record: error: no telemetry from {ep}: {refused}", file=sys.stderr)
        return 1
    if not received:
        _warn(f"no message received from {ep}: the recording holds only its metadata record")
        return 1
    return 0


if __name__ == "__main__":
    _p = argparse.ArgumentParser(prog="mrairc-rt record", description=__doc__.split("\n")[0])
    add_arguments(_p)
    _a = _p.parse_args()
    try:
        sys.exit(main(_a))
    except ValueError as _e:
        print(f"mrairc-rt record: error: {_e}", file=sys.stderr)
        sys.exit(2)

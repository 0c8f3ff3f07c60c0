"""``mrairc-rt record``: write the daemon's telemetry stream to a crash-safe file, and read it back.

File format (little-endian), designed to survive being killed mid-write:

    header   8 bytes   b"MRREC1\\n\\0"
    record   4 bytes   payload length L (uint32)
             4 bytes   CRC32 of the payload (zlib.crc32, uint32)
             L bytes   payload: msgpack array [topic (str), receive time (float, Unix s), message (bin)]
                       where message is the daemon's msgpack payload exactly as received.

Every record is self-delimiting and checksummed, so a file cut anywhere (SIGKILL, power loss, full disk)
reads back up to the last complete record; ``read_recording`` reports the torn tail (incomplete length
prefix or payload, or a CRC mismatch) instead of failing. The writer flushes after every record (so a kill
loses at most what the OS had not written), ``--fsync`` adds an fsync per second.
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

import msgpack
import numpy as np

from mrairc_rt import protocol as proto

MAGIC = b"MRREC1\n\0"
_HDR = struct.Struct("<II")
MAX_RECORD = 64 * 1024 * 1024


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


def iter_records(path: str, info: dict | None = None):
    """Yield (topic, t, message bytes) for every intact record; fill ``info`` with what was found
    (records, bytes_ok, torn_tail, torn_reason, torn_bytes, corrupt: damage before the end)."""
    info = {} if info is None else info
    info.update(records=0, bytes_ok=0, torn_tail=False, torn_reason=None, torn_bytes=0, corrupt=False)
    with open(path, "rb") as f:
        data = f.read()
    if data[:len(MAGIC)] != MAGIC:
        if len(data) < len(MAGIC) and MAGIC.startswith(data):
            info.update(torn_tail=True, torn_reason="truncated header", torn_bytes=len(data))
            return
        raise ValueError(f"{path}: not an mrairc-rt recording (bad magic)")
    pos = len(MAGIC)
    n = len(data)
    info["bytes_ok"] = pos
    while pos < n:
        if n - pos < _HDR.size:
            info.update(torn_tail=True, torn_reason="incomplete record header", torn_bytes=n - pos)
            return
        length, crc = _HDR.unpack_from(data, pos)
        if length > MAX_RECORD:
            info.update(torn_tail=True, torn_reason=f"implausible record length {length}", torn_bytes=n - pos)
            return
        end = pos + _HDR.size + length
        if end > n:
            info.update(torn_tail=True, torn_reason="incomplete record payload", torn_bytes=n - pos)
            return
        payload = data[pos + _HDR.size:end]
        if zlib.crc32(payload) & 0xFFFFFFFF != crc:
            if end == n:  # the last record: a torn write
                info.update(torn_tail=True, torn_reason="CRC mismatch in the last record", torn_bytes=n - pos)
            else:  # damage inside the file: stop there, say so
                info.update(corrupt=True, torn_reason=f"CRC mismatch at offset {pos}", torn_bytes=n - pos)
            return
        try:
            topic, t, msg = msgpack.unpackb(payload, raw=False)
        except Exception as e:  # noqa: BLE001
            info.update(torn_tail=True, torn_reason=f"undecodable record ({e})", torn_bytes=n - pos)
            return
        pos = end
        info["records"] += 1
        info["bytes_ok"] = pos
        yield topic, t, msg


def read_recording(path: str) -> dict:
    """Read a recording into numpy arrays.

    Returns a dict with one array per telemetry column (``seq`` plus protocol.COLUMNS, samples in
    arrival order), ``events`` and ``stats`` (lists of dicts), and ``info``: records, blocks, samples,
    gaps (holes in the sequence), missing (samples lost in them), torn_tail (bool), torn_reason,
    torn_bytes (bytes after the last intact record), bytes_ok, corrupt (a bad record before the end)."""
    info: dict = {}
    parts: dict[str, list] = {k: [] for k in ("seq",) + proto.COLUMNS}
    events, stats = [], []
    seq = proto.SeqTracker()
    for topic, _t, msg in iter_records(path, info):
        d = proto.decode_message(msg)
        if topic == "tel":
            s0, s1 = proto.block_seq_range(d)
            seq.add(s0, s1 - s0)
            parts["seq"].append(np.arange(s0, s1, dtype=np.int64))
            for k in proto.COLUMNS:
                parts[k].append(np.asarray(d[k], dtype=np.int64 if k in proto.INT_COLUMNS else np.float64))
        elif topic == "evt":
            events.append(d)
        elif topic == "stats":
            stats.append(d)
    out = {}
    for k, v in parts.items():
        dt = np.int64 if k in proto.INT_COLUMNS or k == "seq" else np.float64
        out[k] = np.concatenate(v) if v else np.zeros(0, dtype=dt)
    info.update(blocks=seq.blocks, samples=int(len(out["seq"])), gaps=seq.gaps, missing=seq.missing)
    out["events"] = events
    out["stats"] = stats
    out["info"] = info
    return out


# ---- CLI ---------------------------------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, metavar="FILE", help="recording file to write")
    parser.add_argument("--telemetry-endpoint", metavar="URL",
                        help="daemon's PUB endpoint (default: from --config, else tcp://127.0.0.1:5556)")
    parser.add_argument("--config", metavar="FILE", help="config to take the telemetry endpoint from")
    parser.add_argument("--seconds", type=float, default=None, help="stop after this long (default: until "
                                                                    "SIGINT/SIGTERM)")
    parser.add_argument("--topics", default="tel,evt,stats", help="comma-separated topics (default: all)")
    parser.add_argument("--fsync", action="store_true", help="fsync the file about once a second")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")


def main(args: argparse.Namespace) -> int:
    import zmq  # noqa: PLC0415

    ep = args.telemetry_endpoint
    if ep is None:
        if args.config:
            from mrairc_rt.config import load_config  # noqa: PLC0415

            ep = load_config(args.config).zmq.telemetry_endpoint
        else:
            ep = "tcp://127.0.0.1:5556"
    topics = [t.strip() for t in args.topics.split(",") if t.strip()]
    stop = {"flag": False}

    def _stop(signum, frame):
        stop["flag"] = True

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    ctx = zmq.Context()
    s = ctx.socket(zmq.SUB)
    s.setsockopt(zmq.LINGER, 0)
    s.setsockopt(zmq.RCVHWM, 200000)
    for t in topics:
        s.setsockopt(zmq.SUBSCRIBE, t.encode())
    s.connect(ep)
    w = RecordingWriter(args.out, 1.0 if args.fsync else None)
    t_end = None if args.seconds is None else time.monotonic() + args.seconds
    seq = proto.SeqTracker()
    t_report = time.monotonic() + 5
    try:
        while not stop["flag"] and (t_end is None or time.monotonic() < t_end):
            if not s.poll(200):
                continue
            frames = s.recv_multipart()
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
    finally:
        w.close()
        s.close(0)
        ctx.term()
    print(json.dumps({"out": args.out, "records": w.records, "bytes": w.bytes, "blocks": seq.blocks,
                      "samples": seq.samples, "gaps": seq.gaps, "missing": seq.missing, "endpoint": ep}))
    return 0


if __name__ == "__main__":
    _p = argparse.ArgumentParser(prog="mrairc-rt record", description=__doc__.split("\n")[0])
    add_arguments(_p)
    sys.exit(main(_p.parse_args()))

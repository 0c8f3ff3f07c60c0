"""Synthetic recordings in the daemon's telemetry layout (docs/protocol.md), written with ``RecordingWriter``: for
tests and for measuring the readers and ``mrairc-rt export`` on recordings of any length without running the
daemon for that long.

    python -m mrairc_rt.clients.synthetic --out long.rec --seconds 600 [--gap-every 1000]

Blocks of ``block`` samples at ``rate_hz`` with every column of ``protocol.COLUMNS`` (a 10 Hz raster in y_d, y
following it with a little noise, gains, errors, seg and scan codes), a ``stats`` message per second, a
``scan_finished`` event every ``scan_every_s`` and a ``meta`` record first, like ``mrairc-rt record`` writes.
``gap_every``: leave out every N-th block (a gap of one block each time). Values are deterministic (``seed``).
"""

from __future__ import annotations

import argparse
import json
import sys

import msgpack
import numpy as np

from mrairc_rt import protocol as proto
from mrairc_rt.clients.recorder import META_TOPIC, RecordingWriter, make_meta

T0_UNIX = 1.8e9  # receive times start here (a fixed epoch keeps files reproducible)


def block(seq0: int, n: int, ts_s: float = 1e-4, rng: np.random.Generator | None = None,
          controller: str = "mrairc", load_est_g: float | None = 400.0) -> dict:
    """One ``tel`` block as the daemon sends it (a map of lists)."""
    rng = rng or np.random.default_rng(seq0)
    k = np.arange(seq0, seq0 + n)
    t = k * ts_s
    phase = (t * 10.0) % 1.0
    y_d = 10.0 + 2.0 * np.where(phase < 0.5, phase, 1.0 - phase) * 2.0 - 1.0
    y = y_d + 1e-3 * rng.standard_normal(n)
    d = {"v": proto.PROTOCOL_VERSION, "seq0": int(seq0), "n": int(n),
         "ts_s": ts_s, "controller": controller, "law": "mmst", "load_est_g": load_est_g,
         "t": t.tolist(), "y_d": y_d.tolist(), "y": y.tolist(), "u": (y / 0.716).tolist(),
         "y_m1": (y + 1e-4).tolist(), "y_m2": (y_d - 2e-4).tolist(), "kd": np.full(n, 1074.0).tolist(),
         "kt": np.full(n, 258.0).tolist(), "eps1": np.full(n, -1e-4).tolist(), "eps2": (y - y_d + 2e-4).tolist(),
         "e2": (y_d - y).tolist(), "seg": np.full(n, proto.SEG_RASTER).tolist(), "scan": np.full(n, 1).tolist()}
    return d


def write_synthetic(path: str, seconds: float, *, rate_hz: float = 10000.0, block_samples: int = 100,
                    gap_every: int | None = None, scan_every_s: float = 10.0, seed: int = 0,
                    meta: bool = True, status: dict | None = None) -> dict:
    """Write a synthetic recording of ``seconds`` of telemetry; returns what was written."""
    ts = 1.0 / rate_hz
    n_blocks = int(round(seconds * rate_hz / block_samples))
    rng = np.random.default_rng(seed)
    per_s = int(round(rate_hz / block_samples))
    written = {"blocks": 0, "samples": 0, "skipped_blocks": 0, "events": 0, "stats": 0}
    with RecordingWriter(path) as w:
        if meta:
            w.write(META_TOPIC, msgpack.packb(make_meta(telemetry_endpoint="synthetic", topics=["tel", "evt", "stats"],
                                                        status=status, now=T0_UNIX), use_bin_type=True), t=T0_UNIX)
        for b in range(n_blocks):
            seq0 = b * block_samples
            t_recv = T0_UNIX + (b + 1) * block_samples * ts
            if gap_every and b % gap_every == gap_every - 1:
                written["skipped_blocks"] += 1
            else:
                w.write("tel", msgpack.packb(block(seq0, block_samples, ts, rng), use_bin_type=True), t=t_recv)
                written["blocks"] += 1
                written["samples"] += block_samples
            if (b + 1) % per_s == 0:
                w.write("stats", msgpack.packb({"ticks": seq0 + block_samples, "missed": 0, "miss_rate": 0.0,
                                                "late_p99_us": 20.0 + b % 7, "state": "run", "seq": seq0 + block_samples,
                                                "uptime_s": (b + 1) * block_samples * ts}), t=t_recv)
                written["stats"] += 1
            if scan_every_s and (b + 1) % max(1, int(round(scan_every_s * per_s))) == 0:
                w.write("evt", msgpack.packb({"event": "scan_finished", "scan_id": 1 + written["events"],
                                              "seq_end": seq0 + block_samples,
                                              "metrics": {"max_um": 0.07, "rms_um": 0.04}}), t=t_recv)
                written["events"] += 1
    written["bytes"] = w.bytes
    return written


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0].replace("\n", " "))
    p.add_argument("--out", required=True)
    p.add_argument("--seconds", type=float, required=True)
    p.add_argument("--gap-every", type=int, default=None)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    print(json.dumps(write_synthetic(a.out, a.seconds, gap_every=a.gap_every, seed=a.seed)))
    return 0


if __name__ == "__main__":
    sys.exit(main())

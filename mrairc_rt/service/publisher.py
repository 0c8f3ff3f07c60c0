"""The telemetry publisher (docs/protocol.md, "Telemetry"): ``tel`` blocks packed from the cycle's rows, ``evt``
events from a bounded queue, ``stats`` about once a second. Everything here runs in spare time, never in the
tick; every send is NOBLOCK on the PUB socket (a slow subscriber loses messages, the loop never waits).

Bounds: the event queue holds at most ``MAX_EVENTS`` encoded events (the oldest are dropped and counted);
each subscriber's queue is the PUB socket's ``SNDHWM`` messages, set from a byte budget
(``zmq.subscriber_queue_mb``) and the largest message (a full block), so that a subscriber that stops
reading costs at most that budget.
"""

from __future__ import annotations

import time
from collections import deque

import msgpack
import zmq

from mrairc_rt import protocol as proto

MAX_EVENTS = 1024


def block_bytes(block: int) -> int:
    """An upper bound of a packed ``tel`` block of ``block`` samples (float columns 9 bytes per value, int
    columns at most 9, plus keys and headers)."""
    return block * 9 * len(proto.COLUMNS) + 1024


class Publisher:
    def __init__(self, sock, rows, ts_s: float, clock_ns=time.perf_counter_ns) -> None:
        self.sock = sock
        self.rows = rows
        self.clock_ns = clock_ns
        self.t0_ns = clock_ns()
        self._packer = msgpack.Packer(use_bin_type=True)
        self._map = {"v": proto.PROTOCOL_VERSION, "seq0": 0, "n": rows.block, "ts_s": ts_s, "controller": "",
                     "law": None, "load_est_g": None}
        self._map.update(rows.cols)
        self.events: deque[bytes] = deque()
        self.blocks_sent = 0
        self.events_sent = 0
        self.events_dropped = 0
        self.stats_sent = 0
        self.send_errors = 0

    def _send(self, topic: bytes, payload: bytes) -> bool:
        try:
            self.sock.send_multipart((topic, payload), flags=zmq.NOBLOCK)
            return True
        except zmq.ZMQError:
            self.send_errors += 1
            return False

    def flush(self, seq: int, controller: str, law: str | None, extra: dict) -> None:
        """Pack and send the rows written since the last flush (``seq``: the next sequence number)."""
        rows = self.rows
        n = rows.n
        if n == 0:
            return
        m = self._map
        m["seq0"] = seq - n
        m["n"] = n
        m["controller"] = controller
        m["law"] = law
        m["load_est_g"] = extra.get("load_est_g")
        if n == rows.block:
            payload = self._packer.pack(m)
        else:  # a partial block (end of a scan, shutdown): slices, off the per-tick path
            mm = dict(m)
            for k, v in rows.cols.items():
                mm[k] = v[:n]
            payload = self._packer.pack(mm)
        rows.n = 0
        if self._send(proto.TOPIC_TEL, payload):
            self.blocks_sent += 1

    def t_s(self) -> float:
        return (self.clock_ns() - self.t0_ns) * 1e-9

    def queue_event(self, ev: dict) -> None:
        ev.setdefault("t_s", self.t_s())
        if len(self.events) >= MAX_EVENTS:
            self.events.popleft()
            self.events_dropped += 1
        self.events.append(proto.encode_reply(ev))

    def send_event(self) -> None:
        """Send the oldest queued event."""
        if self.events and self._send(proto.TOPIC_EVT, self.events.popleft()):
            self.events_sent += 1

    def drain_events(self) -> None:
        while self.events:
            self.send_event()

    def send_event_now(self, ev: dict) -> None:
        """Send at once (teardown: the exit event after everything queued)."""
        self.drain_events()
        if self._send(proto.TOPIC_EVT, proto.encode_reply(ev)):
            self.events_sent += 1

    def send_stats(self, d: dict) -> None:
        if self._send(proto.TOPIC_STATS, proto.encode_reply(d)):
            self.stats_sent += 1

    def counters(self) -> dict:
        return {"blocks_sent": self.blocks_sent, "events_sent": self.events_sent, "stats_sent": self.stats_sent,
                "send_errors": self.send_errors, "events_dropped": self.events_dropped, "block": self.rows.block}

"""Sequence-gap accounting of telemetry blocks (docs/protocol.md, "tel"): one implementation for every
subscriber (the client, the recorder and its reader, the loop benchmark)."""

from __future__ import annotations


class SeqTracker:
    """Sequence numbers count ticks and are contiguous across blocks: a block whose ``seq0`` is past the expected
    one follows a gap of ``seq0 - expected`` lost samples; a smaller ``seq0`` means the daemon restarted (the
    count starts over)."""

    __slots__ = ("next_seq", "blocks", "samples", "gaps", "missing", "restarts")

    def __init__(self) -> None:
        self.next_seq: int | None = None
        self.blocks = 0
        self.samples = 0
        self.gaps = 0
        self.missing = 0
        self.restarts = 0

    def add(self, seq0: int, n: int) -> int:
        """Account one block of ``n`` samples from ``seq0``; returns the samples lost just before it."""
        lost = 0
        if self.next_seq is not None:
            if seq0 > self.next_seq:
                lost = seq0 - self.next_seq
                self.gaps += 1
                self.missing += lost
            elif seq0 < self.next_seq:
                self.restarts += 1
        self.next_seq = seq0 + n
        self.blocks += 1
        self.samples += n
        return lost

    def block(self, block: dict) -> int:
        """``add`` for a decoded ``tel`` block."""
        return self.add(int(block["seq0"]), int(block["n"]))

    def as_dict(self) -> dict:
        return {"blocks": self.blocks, "samples": self.samples, "gaps": self.gaps, "missing": self.missing,
                "restarts": self.restarts}

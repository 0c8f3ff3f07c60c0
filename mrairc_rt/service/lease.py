"""The control lease, sans-I/O (docs/protocol.md, "The control lease"): at most one operator holds control at a
time. An operator's mutating command takes the lease when it is free (or expired) and renews it when it holds
it; another operator's mutating command is refused while it is held. The lease ends ``lease_s`` after the
holder's last command, or after the end of the trajectory (move or scan) that command started if that is later,
or when the holder sends ``release``; ``lease`` takes or renews it explicitly. Observers never need it. A
"session" is a key: two programs using the same operator key share its lease.

Times: ``clock`` (monotonic) decides; ``wall`` (Unix time) is only for the reply fields people read.
"""

from __future__ import annotations

import time

from mrairc_rt.protocol import ProtocolError


def _utc(t_unix: float) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t_unix))


class Lease:
    def __init__(self, lease_s: float, clock=time.monotonic, wall=time.time) -> None:
        if not lease_s > 0:
            raise ValueError(f"lease_s must be > 0, got {lease_s!r}")
        self.lease_s = float(lease_s)
        self.clock = clock
        self.wall = wall
        self.holder = None  # auth.Peer
        self.since = 0.0  # clock
        self.since_unix = 0.0
        self.expires = 0.0  # clock
        self.taken = 0  # times the lease changed hands (incl. from free)
        self.expired = 0  # leases that ran out
        self.refused = 0  # commands refused because another operator held it

    def current(self, now: float | None = None):
        """The holder, or None when free (an expired lease is cleared here)."""
        if self.holder is not None:
            now = self.clock() if now is None else now
            if now >= self.expires:
                self.holder = None
                self.expired += 1
        return self.holder

    def check(self, peer, cmd: str, now: float | None = None) -> None:
        """Raise ProtocolError when another operator holds the lease (``peer`` may not run ``cmd``)."""
        h = self.current(now)
        if h is not None and h.key != peer.key:
            self.refused += 1
            now = self.clock() if now is None else now
            left = self.expires - now
            until = _utc(self.wall() + left)
            raise ProtocolError(f"{cmd}: control held by {h.describe()} until {until} (in {left:.1f} s) or until "
                                f"it sends release")

    def take(self, peer, now: float | None = None, extra_s: float = 0.0) -> None:
        """``peer`` takes the lease (if free) or renews it: it lasts at least ``lease_s + extra_s`` from now.
        Call after ``check``."""
        now = self.clock() if now is None else now
        until = now + self.lease_s + max(0.0, float(extra_s))
        if self.current(now) is None or self.holder.key != peer.key:
            self.holder = peer
            self.since = now
            self.since_unix = self.wall()
            self.expires = until
            self.taken += 1
        elif until > self.expires:
            self.expires = until

    def release(self, peer, now: float | None = None) -> bool:
        """``peer`` gives the lease back: True if it held it, False if nobody did; ProtocolError if another
        operator holds it."""
        h = self.current(now)
        if h is None:
            return False
        if h.key != peer.key:
            self.check(peer, "release", now)
        self.holder = None
        return True

    def status(self, now: float | None = None) -> dict:
        now = self.clock() if now is None else now
        h = self.current(now)
        d = {"lease_s": self.lease_s, "holder": None, "name": None, "since_unix_s": None, "since_utc": None,
             "expires_unix_s": None, "expires_utc": None, "expires_in_s": None, "taken": self.taken,
             "expired": self.expired, "refused": self.refused}
        if h is not None:
            left = self.expires - now
            exp = self.wall() + left
            d.update(holder=h.user_id, name=h.name, since_unix_s=round(self.since_unix, 3),
                     since_utc=_utc(self.since_unix), expires_unix_s=round(exp, 3), expires_utc=_utc(exp),
                     expires_in_s=round(left, 3))
        return d

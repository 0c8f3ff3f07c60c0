"""The loop's deadline clock: absolute deadlines at a fixed period. Waiting is a coarse ``time.sleep`` until
``spin_ns`` before the deadline, then a spin on ``perf_counter_ns``. After an overrun the clock skips to the
next *future* deadline (the skipped deadlines are missed periods); it never bursts to catch up."""

from __future__ import annotations

import time


class DeadlineClock:
    __slots__ = ("period_ns", "spin_ns", "deadline", "next_ns", "_clk", "_sleep")

    def __init__(self, period_ns: int, spin_ns: int, clk=time.perf_counter_ns, sleep=time.sleep) -> None:
        if period_ns <= 0 or spin_ns < 0:
            raise ValueError(f"need period_ns > 0 and spin_ns >= 0, got {period_ns}, {spin_ns}")
        self.period_ns = int(period_ns)
        self.spin_ns = int(spin_ns)
        self._clk = clk
        self._sleep = sleep
        self.deadline = 0  # the deadline of the tick in progress
        self.next_ns = 0  # the next deadline

    def start(self, t0_ns: int) -> None:
        """The first deadline is one period after ``t0_ns``."""
        self.next_ns = t0_ns + self.period_ns

    def wait(self) -> int:
        """RT path. Sleep, then spin, until the next deadline; returns the time the tick starts (>= deadline)."""
        clk = self._clk
        nxt = self.next_ns
        rem = nxt - clk()
        if rem > self.spin_ns:
            self._sleep((rem - self.spin_ns) * 1e-9)
        t0 = clk()
        while t0 < nxt:
            t0 = clk()
        self.deadline = nxt
        self.next_ns = nxt + self.period_ns
        return t0

    def overrun(self, t_end: int) -> int:
        """RT path. After the tick ended at ``t_end``: the number of deadlines skipped (0 when on time); the
        next deadline is then the first one in the future."""
        nxt = self.next_ns
        if t_end < nxt:
            return 0
        k = (t_end - nxt) // self.period_ns + 1
        self.next_ns = nxt + k * self.period_ns
        return k

    def left_ns(self) -> int:
        """Time left before the next deadline (negative when late)."""
        return self.next_ns - self._clk()

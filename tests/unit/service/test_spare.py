"""service/spare.py's handshake step, socket-free: ZAP requests are answered only with time left in the period
(forced after STARVE_TICKS ticks of waiting), at most MAX_ZAP_PER_TICK per tick."""

from __future__ import annotations

from mrairc_rt.service import spare as S


class FakeZap:
    def __init__(self, waiting: int) -> None:
        self.waiting = waiting
        self.answered = 0

    def pending(self) -> bool:
        return self.waiting > 0

    def step(self) -> bool:
        if not self.waiting:
            return False
        self.waiting -= 1
        self.answered += 1
        return True


def _spare(zap, now):
    return S.SpareTime(100_000, publisher=None, cycle=None, commands=None, cmdsock=None, timing=None, scans=None,
                       saturation=None, clk=lambda: now[0], zap=zap)


def test_handshakes_answered_within_the_budget_and_at_most_a_few_per_tick():
    now = [0]
    z = FakeZap(10)
    sp = _spare(z, now)
    sp._handshakes(deadline=100_000)  # plenty of time: the per-tick cap
    assert z.answered == S.MAX_ZAP_PER_TICK
    sp._handshakes(deadline=sp.event_budget)  # not enough time left: wait (1st tick of waiting)
    assert z.answered == S.MAX_ZAP_PER_TICK
    for _ in range(S.STARVE_TICKS - 1):
        sp._handshakes(deadline=0)
    assert z.answered == S.MAX_ZAP_PER_TICK
    sp._handshakes(deadline=0)  # waited more than STARVE_TICKS ticks: forced
    assert z.answered == S.MAX_ZAP_PER_TICK + 1
    sp._handshakes(deadline=100_000)
    sp._handshakes(deadline=100_000)
    assert z.answered == 10 and not z.pending()
    sp._handshakes(deadline=100_000)  # nothing waiting: nothing done
    assert z.answered == 10

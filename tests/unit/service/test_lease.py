"""service/lease.py on a hand-driven clock: who holds control, for how long, and what the others are told."""

from __future__ import annotations

import pytest

from mrairc_rt.protocol import ProtocolError
from mrairc_rt.service.auth import OPERATOR, Peer
from mrairc_rt.service.lease import Lease

ALICE = Peer(OPERATOR, "operator:AAAAAAAA", "alice", "A" * 40)
BOB = Peer(OPERATOR, "operator:BBBBBBBB", "bob", "B" * 40)


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def lease():
    c = Clock()
    return Lease(30.0, clock=c, wall=lambda: 1_700_000_000.0 + c.t), c


def test_free_lease_is_taken_and_renewed_by_its_holder(lease):
    ls, clk = lease
    assert ls.current() is None
    ls.check(ALICE, "set_load")  # free: no error
    ls.take(ALICE)
    assert ls.current() is ALICE and ls.expires == 130.0 and ls.taken == 1
    clk.t = 120.0
    ls.check(ALICE, "set_load")
    ls.take(ALICE)  # renewed from now, same holder, same "since"
    assert ls.expires == 150.0 and ls.since == 100.0 and ls.taken == 1


def test_another_operator_is_refused_with_holder_deadline_and_release(lease):
    ls, clk = lease
    ls.take(ALICE)
    clk.t = 110.0
    with pytest.raises(ProtocolError) as e:
        ls.check(BOB, "start_scan")
    assert str(e.value) == ("start_scan: control held by operator alice (operator:AAAAAAAA) until "
                            "2023-11-14T22:15:30Z (in 20.0 s) or until it sends release")
    assert ls.refused == 1 and ls.current() is ALICE  # nothing changed for alice
    with pytest.raises(ProtocolError, match="release: control held by operator alice"):
        ls.release(BOB)
    assert ls.release(ALICE) is True and ls.current() is None
    assert ls.release(ALICE) is False  # nobody holds it
    ls.check(BOB, "start_scan")
    ls.take(BOB)
    assert ls.current() is BOB and ls.taken == 2


def test_lease_expires_lease_s_after_the_last_command(lease):
    ls, clk = lease
    ls.take(ALICE)
    clk.t = 129.999
    with pytest.raises(ProtocolError):
        ls.check(BOB, "stop")
    clk.t = 130.0
    ls.check(BOB, "stop")  # expired exactly at since + lease_s
    assert ls.expired == 1 and ls.current() is None


def test_a_trajectory_extends_the_lease_to_its_end(lease):
    ls, clk = lease
    ls.take(ALICE, extra_s=100.0)  # e.g. start_scan with duration_s = 100
    assert ls.expires == 230.0
    clk.t = 150.0
    ls.take(ALICE)  # a later short command does not shorten it
    assert ls.expires == 230.0
    clk.t = 229.0
    with pytest.raises(ProtocolError, match=r"in 1\.0 s"):
        ls.check(BOB, "stop")


def test_status_shows_holder_since_and_expiry(lease):
    ls, clk = lease
    assert ls.status()["holder"] is None and ls.status()["lease_s"] == 30.0
    ls.take(ALICE)
    clk.t = 105.0
    st = ls.status()
    assert st["holder"] == "operator:AAAAAAAA" and st["name"] == "alice"
    assert st["since_unix_s"] == 1_700_000_100.0 and st["since_utc"] == "2023-11-14T22:15:00Z"
    assert st["expires_unix_s"] == 1_700_000_130.0 and st["expires_in_s"] == 25.0
    clk.t = 131.0
    st = ls.status()
    assert st["holder"] is None and st["expired"] == 1


def test_lease_s_must_be_positive():
    with pytest.raises(ValueError, match="lease_s"):
        Lease(0.0)

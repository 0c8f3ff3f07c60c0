"""service.scans + metrics_helper (issue 11, defect 2): every reply from the metrics helper is validated; a bad one
marks that scan's metrics failed and the loop goes on (was: one invalid reply killed the daemon from the loop)."""

from __future__ import annotations

import math

import msgpack
import pytest

from mrairc_rt.service import metrics_helper
from mrairc_rt.service.scans import ScanResults

GOOD = {"max_um": 0.05, "rms_um": 0.01, "k_star": 12, "k_max": 200, "k_star_at_bound": False}


@pytest.mark.parametrize("reply, why", [
    ({"metrics": GOOD}, "no pending scan_id"),
    ({"scan_id": 8, "metrics": GOOD}, "no pending scan_id"),
    ({"scan_id": "7", "metrics": GOOD}, "no pending scan_id"),
    ({"scan_id": 7, "metrics": {**GOOD, "rms_um": math.nan}}, "rms_um is not finite"),
    ({"scan_id": 7, "metrics": {**GOOD, "k_star": 1.5}}, "k_star is not int"),
    ({"scan_id": 7, "metrics": {"max_um": 0.1}}, "lacks the metrics keys"),
    ({"scan_id": 7, "metrics": GOOD, "extra": 1}, "lacks the metrics keys"),
    ({"scan_id": 7, "error": 3}, "malformed metrics error reply"),
])
def test_bad_metrics_replies_are_refused_saying_why(reply, why):
    with pytest.raises(ValueError, match=why):
        metrics_helper.validate_reply(reply, {7})


def test_a_good_reply_and_an_error_reply_pass():
    assert metrics_helper.validate_reply({"scan_id": 7, "metrics": GOOD}, {7})["metrics"] == GOOD
    assert metrics_helper.validate_reply({"scan_id": 7, "error": "nope"}, {7})["error"] == "nope"


@pytest.mark.parametrize("raw, why", [(b"\xc1", "not msgpack"), (msgpack.packb([1, 2]), "not a map"),
                                      (b"x" * (metrics_helper.MAX_REPLY_BYTES + 1), "too large")])
def test_undecodable_replies_are_value_errors(raw, why):
    with pytest.raises(ValueError, match=why):
        metrics_helper.decode_reply(raw)


class _Worker:
    alive, bad_replies = True, 0


class _Pub:
    def __init__(self):
        self.events = []

    def queue_event(self, ev):
        self.events.append(ev)


def _results_waiting_for(scan_id: int) -> tuple[ScanResults, _Pub]:
    pub = _Pub()
    r = ScanResults(cycle=None, worker=_Worker(), publisher=pub, flush=lambda: None, true_load=lambda: 0.0,
                    clock=lambda: 0.0)
    r.jobs[scan_id] = {"scan_id": scan_id, "params": {}}
    r._sent[scan_id] = (0.0, {"scan_id": scan_id}, b"", b"")
    return r, pub


def test_a_bad_reply_marks_that_scans_metrics_failed_and_nothing_raises():
    r, pub = _results_waiting_for(3)
    r.on_reply({"scan_id": 3, "metrics": {"max_um": "evil"}})
    assert r.worker.bad_replies == 1 and not r.jobs and not r._sent
    (ev,) = pub.events
    assert ev["event"] == "scan_finished" and ev["scan_id"] == 3 and ev["metrics"] is None
    assert ev["metrics_error"].startswith("bad reply from the metrics worker: metrics reply lacks")


def test_a_good_reply_finishes_the_scan_with_its_metrics():
    r, pub = _results_waiting_for(4)
    r.on_reply({"scan_id": 4, "metrics": GOOD})
    (ev,) = pub.events
    assert ev["metrics"] == GOOD and "metrics_error" not in ev and ev["metrics_inline"] is False

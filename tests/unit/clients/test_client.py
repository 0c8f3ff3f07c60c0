"""Client plumbing without sockets: endpoint validation (issue 11 defect 9: a malformed endpoint used to leave a
socket behind that blocked the context's term forever) and the close-on-failure of a connect."""

from __future__ import annotations

import pytest
import zmq

from mrairc_rt.clients import client as cl


@pytest.mark.parametrize("ep", ["tcp://127.0.0.1:5555", "tcp://localhost:1", "tcp://[::1]:5556", "ipc:///tmp/x.sock",
                                "inproc://daemon", "tcp://stage-pc.lab:65535"])
def test_valid_endpoints_pass(ep):
    assert cl.check_endpoint(ep) == ep


@pytest.mark.parametrize("ep,why", [("localhost:5711", "did you mean tcp://localhost:5711"),
                                    ("127.0.0.1:5555", "did you mean tcp://127.0.0.1:5555"),
                                    ("tcp://127.0.0.1", "HOST:PORT"), ("tcp://127.0.0.1:*", "HOST:PORT"),
                                    ("tcp://127.0.0.1:0", "out of range"), ("tcp://127.0.0.1:70000", "out of range"),
                                    ("htp://127.0.0.1:5555", "unknown transport"), ("", "must be"), (None, "must be"),
                                    ("tcp://:5555", "HOST:PORT")])
def test_malformed_endpoints_are_refused_with_the_expected_form(ep, why):
    with pytest.raises(cl.EndpointError, match="--command-endpoint") as e:
        cl.check_endpoint(ep, "--command-endpoint")
    assert why in str(e.value) and isinstance(e.value, ValueError)


def test_client_and_subscriber_refuse_before_making_anything(monkeypatch):
    made = []
    monkeypatch.setattr(cl.zmq, "Context", lambda *a, **k: made.append(1))
    with pytest.raises(cl.EndpointError, match="command endpoint"):
        cl.Client("localhost:5711")
    with pytest.raises(cl.EndpointError, match="telemetry endpoint"):
        cl.TelemetrySubscriber("localhost:5712")
    with pytest.raises(ValueError, match="timeout"):
        cl.Client("tcp://127.0.0.1:5555", timeout=0)
    assert made == []  # no context, so nothing that could block on term


class _FakeSocket:
    def __init__(self, fail: bool) -> None:
        self.fail = fail
        self.closed_with = None
        self.opts = {}

    def setsockopt(self, opt, val):
        self.opts[opt] = val

    def connect(self, ep):
        if self.fail:
            raise zmq.ZMQError(22, "Invalid argument")

    def close(self, linger=None):
        self.closed_with = linger


class _FakeContext:
    def __init__(self, fail: bool) -> None:
        self.fail = fail
        self.sockets: list[_FakeSocket] = []

    def socket(self, kind):
        s = _FakeSocket(self.fail)
        self.sockets.append(s)
        return s


def test_a_failed_connect_closes_its_socket_at_once():
    ctx = _FakeContext(fail=True)
    with pytest.raises(zmq.ZMQError):
        cl._connect(ctx, zmq.REQ, "tcp://127.0.0.1:5555")
    (s,) = ctx.sockets
    assert s.closed_with == 0 and s.opts[zmq.LINGER] == 0


def test_a_connected_socket_has_linger_0_and_its_options():
    ctx = _FakeContext(fail=False)
    s = cl._connect(ctx, zmq.SUB, "tcp://127.0.0.1:5556", ((zmq.RCVHWM, 10), (zmq.SUBSCRIBE, b"tel")))
    assert s.closed_with is None and s.opts == {zmq.LINGER: 0, zmq.RCVHWM: 10, zmq.SUBSCRIBE: b"tel"}

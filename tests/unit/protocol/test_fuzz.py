"""Property-based fuzzing of the protocol (Hypothesis; a bounded number of examples, deterministic in CI):
whatever bytes or maps a client sends, decoding + validation either returns normalised parameters that satisfy
the spec or raises ProtocolError with a message; it never raises anything else, never hangs, and the command
service answers every request with a reply that encodes — and changes nothing when it refuses."""

from __future__ import annotations

import math

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mrairc_rt import protocol as proto
from mrairc_rt.protocol import Bounds, ProtocolError

FUZZ = settings(max_examples=300, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])

scalars = st.one_of(st.none(), st.booleans(), st.integers(min_value=-2**70, max_value=2**70),
                    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=40), st.binary(max_size=40))
values = st.recursive(scalars, lambda c: st.one_of(st.lists(c, max_size=4), st.dictionaries(st.text(max_size=8), c,
                                                                                              max_size=4)),
                      max_leaves=8)
known = st.sampled_from(proto.COMMANDS)
names = st.one_of(st.sampled_from(sorted({k for s in proto.SPEC.values() for k in s})), st.text(max_size=12))


def _requests():
    """Maps that look like requests: a known or unknown command, known or unknown parameter names, any values."""
    return st.builds(lambda cmd, params: {"cmd": cmd, **params}, st.one_of(known, st.text(max_size=12), scalars),
                     st.dictionaries(names, values, max_size=5))


def _check_normalised(cmd: str, p: dict, b: Bounds) -> None:
    spec = proto.SPEC[cmd]
    assert set(p) <= set(spec)
    for name, ps in spec.items():
        if ps.required:
            assert name in p
        if name not in p:
            continue
        v = p[name]
        if ps.kind == "number":
            assert type(v) is float and math.isfinite(v)
            assert ps.lo is None or (v > ps.lo if ps.lo_open else v >= ps.lo)
            assert ps.hi is None or v <= ps.hi
        elif ps.kind == "bool":
            assert type(v) is bool
        elif ps.kind == "choice":
            assert v in ps.choices


@FUZZ
@given(st.binary(max_size=300))
def test_any_bytes_decode_or_raise_protocol_error(raw):
    try:
        cmd, params = proto.decode_request(raw)
    except ProtocolError as e:
        assert str(e)
        return
    assert isinstance(cmd, str) and isinstance(params, dict)


@FUZZ
@given(_requests())
def test_any_request_validates_or_raises_protocol_error(req):
    b = Bounds()
    try:
        raw = msgpack.packb(req, use_bin_type=True)
    except (OverflowError, ValueError, TypeError):
        return  # not representable in msgpack: no client can send it
    try:
        cmd, params = proto.decode_request(raw)
        p = proto.validate(cmd, params, b)
    except ProtocolError as e:
        assert str(e)
        return
    _check_normalised(cmd, p, b)
    for state in ("run", "fault", "stopping"):
        try:
            proto.check_state(cmd, state, False, "x")
        except ProtocolError as e:
            assert str(e)


@pytest.fixture(scope="module")
def loop(make_loop_module):
    return make_loop_module(controller={"initial": "irc"})


STABLE = ("state", "mode", "controller", "kd", "kt", "load_g", "y_d_um", "scan", "fault")


@FUZZ
@given(_requests())
def test_the_service_answers_everything_and_refusals_change_nothing(loop, req):
    try:
        raw = msgpack.packb(req, use_bin_type=True)
    except (OverflowError, ValueError, TypeError):
        return
    if isinstance(req.get("cmd"), str) and req["cmd"] in ("shutdown",):
        return  # accepted: it ends the daemon (tested elsewhere)
    before = loop.call("status")
    r = loop.commands.handle([raw])
    if not isinstance(r, (dict, bytes)):
        from mrairc_rt.service.timing import run_steps

        r = run_steps(r)
    reply = proto.decode_message(r if isinstance(r, bytes) else proto.encode_reply(r))
    assert isinstance(reply, dict) and isinstance(reply.get("ok"), bool)
    if not reply["ok"]:
        assert reply["error"] and "internal error" not in reply["error"], reply
        after = loop.call("status")
        assert {k: after[k] for k in STABLE} == {k: before[k] for k in STABLE}
    else:
        loop.call("stop")  # leave the loop at rest for the next example
        loop.ticks(5)

"""The one place the operator's tools build their clients: endpoints from flags or a config, the CURVE key flags
passed through as ``curve=`` only to client classes that take it (refused otherwise), nothing connected early."""

from __future__ import annotations

import argparse

import pytest

from mrairc_rt.clients import connection as cx
from mrairc_rt.clients.client import DEFAULT_COMMAND_ENDPOINT, DEFAULT_TELEMETRY_ENDPOINT, EndpointError


def parse(*argv):
    p = argparse.ArgumentParser()
    cx.add_connection_arguments(p)
    return p.parse_args(list(argv))


def test_defaults_are_the_protocols_endpoints():
    c = cx.connection_from_args(parse())
    assert (c.command_endpoint, c.telemetry_endpoint, c.timeout, c.curve) == (
        DEFAULT_COMMAND_ENDPOINT, DEFAULT_TELEMETRY_ENDPOINT, 2.0, None)


def test_endpoints_come_from_a_config_unless_given(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("zmq:\n  command_endpoint: tcp://127.0.0.1:6001\n  telemetry_endpoint: tcp://127.0.0.1:6002\n")
    c = cx.connection_from_args(parse("--config", str(cfg)))
    assert (c.command_endpoint, c.telemetry_endpoint) == ("tcp://127.0.0.1:6001", "tcp://127.0.0.1:6002")
    c = cx.connection_from_args(parse("--config", str(cfg), "--command-endpoint", "tcp://127.0.0.1:7001"))
    assert (c.command_endpoint, c.telemetry_endpoint) == ("tcp://127.0.0.1:7001", "tcp://127.0.0.1:6002")


def test_a_configs_wildcard_bind_address_is_a_usage_error_naming_the_config(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("zmq:\n  command_endpoint: tcp://127.0.0.1:*\n")
    with pytest.raises(EndpointError, match="command endpoint of --config"):
        cx.connection_from_args(parse("--config", str(cfg)))


def test_malformed_endpoint_flag_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as e:
        parse("--telemetry-endpoint", "localhost:5556")
    assert e.value.code == 2 and "tcp://localhost:5556" in capsys.readouterr().err


def _keys(tmp_path):
    """A client key pair and a server key made as `mrairc-rt keys` makes them (zmq.auth certificates)."""
    import zmq.auth

    ck = tmp_path / "client.key_secret"
    _, secret = zmq.auth.create_certificates(str(tmp_path), "client")
    server_public, _ = zmq.auth.create_certificates(str(tmp_path), "server")
    return ck if ck.exists() else type(ck)(secret), type(ck)(server_public)


def test_keys_are_loaded_and_passed_as_curve_to_both_classes(tmp_path, monkeypatch):
    from mrairc_rt.clients.keys import load_curve

    made = []

    class Curvy:
        def __init__(self, endpoint, arg=None, curve=None, **kw):
            made.append((type(self).__name__, endpoint, arg, curve))

    class FakeClient(Curvy): ...

    class FakeSub(Curvy): ...

    monkeypatch.setattr(cx, "Client", FakeClient)
    monkeypatch.setattr(cx, "TelemetrySubscriber", FakeSub)
    ck, sk = _keys(tmp_path)
    c = cx.connection_from_args(parse("--client-key", str(ck), "--server-key", str(sk), "--timeout", "0.5"))
    want = load_curve(ck, sk)
    assert c.curve == want and c.describe()["curve"] is True
    c.client()
    c.subscriber()
    assert made == [("FakeClient", DEFAULT_COMMAND_ENDPOINT, 0.5, want), ("FakeSub", DEFAULT_TELEMETRY_ENDPOINT,
                                                                        cx.TOPICS, want)]
    cx.Connection(timeout=1.5).client()
    assert made[-1] == ("FakeClient", DEFAULT_COMMAND_ENDPOINT, 1.5, None)


def test_one_key_alone_or_a_bad_key_file_is_a_usage_error(tmp_path):
    ck, sk = _keys(tmp_path)
    with pytest.raises(cx.UsageError, match="--server-key"):
        cx.connection_from_args(parse("--client-key", str(ck)))
    bad = tmp_path / "bad.key_secret"
    bad.write_text("not a key")
    with pytest.raises(cx.UsageError, match="--client-key"):
        cx.connection_from_args(parse("--client-key", str(bad), "--server-key", str(sk)))


def test_the_real_clients_are_built_without_connecting():
    # zmq connects lazily: the Client has no socket until its first request, the subscriber's connect is async
    c = cx.Connection("tcp://127.0.0.1:1", "tcp://127.0.0.1:2", 0.2)
    cl = c.client()
    assert cl.endpoint == "tcp://127.0.0.1:1" and cl.timeout == 0.2 and cl._sock is None
    cl.close()

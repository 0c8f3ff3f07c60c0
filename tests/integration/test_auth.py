"""CURVE authentication and roles against the real daemon (loopback, SIL): the handshake refuses unknown keys on
both sockets, observers read but cannot command, operators command under the control lease, and a non-loopback
bind without CURVE does not start. No wall-clock time is asserted: waits poll the daemon's own status."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mrairc_rt.clients.client import Client, DaemonAuthError, DaemonError, DaemonTimeout, TelemetrySubscriber

from mrairc_rt.clients.recorder import read_recording
from mrairc_rt.clients.connection import free_tcp_port as free_port

pytestmark = pytest.mark.integration
ROOT = Path(__file__).resolve().parents[2]


def run(*argv: str, timeout: float = 120) -> subprocess.CompletedProcess:
    """A tool as a user runs it (the timeout only guards against a hang, it measures nothing)."""
    return subprocess.run([sys.executable, *argv], capture_output=True, text=True, timeout=timeout, cwd=str(ROOT),
                          stdin=subprocess.DEVNULL)


def _auth(c: Client) -> dict:
    return c.status()["auth"]


def test_unknown_key_cannot_command_handshake_refused_and_counted(curve_daemon, keys):
    olga = curve_daemon.client(curve=keys.olga)
    before = _auth(olga)["handshakes_refused"]
    c = curve_daemon.client(timeout=2.0, curve=keys.mallory)
    with pytest.raises(DaemonTimeout) as e:  # no reply ever comes: the handshake was refused
        c.set_load(900)
    assert isinstance(e.value, DaemonAuthError) and "refused the handshake (ZAP status 400)" in str(e.value)
    a = _auth(olga)
    assert a["handshakes_refused"] > before and a["enabled"] and a["mechanism"] == "CURVE"
    assert a["last_refusals"][-1]["key"] == keys.mallory.public[:8]
    assert a["last_refusals"][-1]["reason"] == "unknown key"
    assert olga.status()["load_g"] != 900.0


def test_unknown_key_cannot_subscribe(curve_daemon, keys):
    olga = curve_daemon.client(curve=keys.olga)
    before = _auth(olga)["handshakes_refused"]
    sub = curve_daemon.subscriber(curve=keys.mallory)
    with pytest.raises(TimeoutError, match="refused the handshake"):
        sub.wait_connected(timeout=3.0)
    assert sub.blocks_received == 0
    assert _auth(olga)["handshakes_refused"] > before


def test_a_client_without_curve_is_refused_by_mechanism(curve_daemon):
    c = curve_daemon.client(timeout=2.0)
    # ZeroMQ reports a mechanism mismatch, or (depending on who closes first) a failure without detail
    with pytest.raises(DaemonAuthError, match="requires CURVE .*give --client-key and --server-key"):
        c.status()
    with pytest.raises(TimeoutError, match="requires CURVE"):
        curve_daemon.subscriber().wait_connected(timeout=3.0)


def test_observer_subscribes_and_reads_but_cannot_command(curve_daemon, keys):
    sub = curve_daemon.subscriber(curve=keys.olga)
    sub.wait_connected(timeout=20.0)
    assert sub.blocks_received >= 1
    c = curve_daemon.client(curve=keys.olga)
    st = c.status()
    assert st["peer"] == {"role": "observer", "user_id": f"observer:{keys.olga.public[:8]}", "name": "olga"}
    assert c.request("config")["config"]["zmq"]["auth"]["enabled"] is True
    for cmd, params in (("set_load", {"load_g": 700}), ("stop", {}), ("lease", {}), ("shutdown", {})):
        with pytest.raises(DaemonError, match=f"{cmd}: not allowed for an observer key"):
            c.request(cmd, **params)
    st2 = c.status()
    assert st2["state"] == "run" and st2["load_g"] == st["load_g"]  # nothing changed
    assert st2["control"]["holder"] != st2["peer"]["user_id"]  # an observer never holds the lease


def test_operator_commands_and_the_second_operator_waits_for_release(curve_daemon, keys):
    alice, bob = curve_daemon.client(curve=keys.alice), curve_daemon.client(curve=keys.bob)
    olga = curve_daemon.client(curve=keys.olga)
    for c in (alice, bob):  # whoever may hold it from an earlier test gives it back
        c.release()
    assert alice.set_load(300)["load_g"] == 300.0
    ctl = olga.status()["control"]
    assert ctl["holder"] == f"operator:{keys.alice.public[:8]}" and ctl["name"] == "alice"
    assert ctl["expires_in_s"] > 0 and ctl["since_utc"].endswith("Z")
    with pytest.raises(DaemonError) as e:
        bob.set_load(600)
    msg = str(e.value)
    assert msg.startswith(f"set_load: control held by operator alice (operator:{keys.alice.public[:8]}) until ")
    assert msg.endswith("or until it sends release")
    assert olga.status()["load_g"] == 300.0  # bob's refused command changed nothing
    with pytest.raises(DaemonError, match="release: control held by operator alice"):
        bob.release()
    assert alice.release()["released"] is True
    assert bob.set_load(600)["load_g"] == 600.0
    assert olga.status()["control"]["name"] == "bob"
    bob.release()


def test_lease_expiry_lets_the_second_operator_in(make_daemon, keys):
    d = make_daemon(*keys.daemon_settings(lease_s=1.0))
    d.curve = keys.alice
    alice, bob = d.client(curve=keys.alice), d.client(curve=keys.bob)
    olga = d.client(curve=keys.olga)
    assert alice.set_load(100)["ok"]
    t_end = time.monotonic() + 60
    while olga.status()["control"]["holder"] is not None:  # polled: the daemon says when it has expired
        assert time.monotonic() < t_end, "the lease never expired"
        time.sleep(0.2)
    assert bob.set_load(200)["ok"]
    ctl = olga.status()["control"]
    assert ctl["name"] == "bob" and ctl["expired"] >= 1
    bob.release()


@pytest.mark.parametrize("bind", ["tcp://0.0.0.0:{port}", "tcp://*:{port}"])
def test_non_loopback_bind_without_curve_refuses_to_start(tmp_path, bind):
    cmd_ep = bind.format(port=free_port())
    p = subprocess.run([sys.executable, "-m", "mrairc_rt.service.daemon", "--command-endpoint", cmd_ep,
                        "--telemetry-endpoint", f"tcp://127.0.0.1:{free_port()}", "--set", "loop.sched_fifo_priority=0"],
                       capture_output=True, text=True, timeout=120, cwd=str(ROOT), stdin=subprocess.DEVNULL)
    assert p.returncode == 2 and p.stdout == ""
    assert f"refusing to bind {cmd_ep} (command) without authentication" in p.stderr
    assert "zmq.auth.enabled: true" in p.stderr and "zmq.auth.allow_insecure_non_loopback: true" in p.stderr


def test_insecure_non_loopback_only_when_asked_and_then_warned(tmp_path):
    tel_ep = f"tcp://0.0.0.0:{free_port()}"  # start_daemon binds loopback: this one binds the telemetry everywhere
    argv = [sys.executable, "-m", "mrairc_rt.service.daemon", "--command-endpoint", f"tcp://127.0.0.1:{free_port()}",
            "--telemetry-endpoint", tel_ep, "--set", "loop.sched_fifo_priority=0", "--set", "loop.cpu=0",
            "--set", "zmq.auth.allow_insecure_non_loopback=true"]
    proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=str(ROOT))
    try:
        ready = json.loads(proc.stdout.readline())
        assert ready["event"] == "ready" and ready["auth"] == "none"
        (w,) = [w for w in ready["warnings"] if "without authentication" in w]
        assert f"binding {tel_ep} (telemetry) without authentication" in w
        with Client(ready["command_endpoint"], 5.0) as c:
            st = c.status()
            assert w in st["warnings"] and st["auth"]["insecure_non_loopback"] == {"telemetry": tel_ep}
            c.shutdown()
        _, err = proc.communicate(timeout=30)
        assert proc.returncode == 0 and w in err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=10)


# ---- the tools with --client-key / --server-key -----------------------------------------------------------------
def test_record_with_an_observer_key(curve_daemon, keys, tmp_path):
    out = tmp_path / "run.rec"
    p = run("-m", "mrairc_rt.cli", "record", "--out", str(out), "--seconds", "1.5", "--quiet",
            "--telemetry-endpoint", curve_daemon.telemetry_endpoint, "--command-endpoint", curve_daemon.command_endpoint,
            "--client-key", keys.file("olga"), "--server-key", keys.file("server", secret=False))
    assert p.returncode == 0, p.stderr
    summary = json.loads(p.stdout.strip().splitlines()[-1])
    assert summary["samples"] > 0 and summary["status_stored"]
    meta = read_recording(out)["meta"]
    assert meta["status"]["peer"]["name"] == "olga" and meta["status"]["config"]["zmq"]["auth"]["enabled"]


def test_record_with_an_unknown_key_stops_with_the_reason(curve_daemon, keys, tmp_path):
    p = run("-m", "mrairc_rt.cli", "record", "--out", str(tmp_path / "x.rec"), "--seconds", "60", "--warn-after-s", "1",
            "--status-timeout", "1", "--telemetry-endpoint", curve_daemon.telemetry_endpoint,
            "--command-endpoint", curve_daemon.command_endpoint,
            "--client-key", keys.file("mallory"), "--server-key", keys.file("server", secret=False))
    assert p.returncode == 1
    assert "record: error: no telemetry from" in p.stderr and "refused the handshake (ZAP status 400)" in p.stderr


@pytest.mark.parametrize("flags,msg", [
    (["--client-key", "/nonexistent/alice.key_secret", "--server-key", "{server}"], "--client-key: no such file"),
    (["--client-key", "{alice_public}", "--server-key", "{server}"], "holds no secret key (that is the public half"),
    (["--client-key", "{alice}"], "--server-key is missing"),
])
def test_bad_key_files_are_clear_errors_in_every_tool(keys, tmp_path, flags, msg):
    sub = {"server": keys.file("server", secret=False), "alice": keys.file("alice"),
           "alice_public": keys.file("alice", secret=False)}
    flags = [f.format(**sub) for f in flags]
    dead = f"tcp://127.0.0.1:{free_port()}"
    for argv in (["-m", "mrairc_rt.cli", "record", "--out", str(tmp_path / "r.rec"), "--telemetry-endpoint", dead],
                 ["-m", "mrairc_rt.clients.scan", "--command-endpoint", dead],
                 ["-m", "mrairc_rt.clients.load_step", "--no-plot", "--command-endpoint", dead],
                 ["-m", "mrairc_rt.cli", "probe", "--command-endpoint", dead],
                 ["-m", "mrairc_rt.cli", "bench", "loop", "--seconds", "1"]):
        p = run(*argv, *flags, timeout=60)
        assert p.returncode == 2 and msg in p.stderr and "Traceback" not in p.stderr, (argv, p.stderr)
    assert not (tmp_path / "r.rec").exists()


def test_scan_with_an_operator_key_gives_the_lease_back(curve_daemon, keys):
    olga = curve_daemon.client(curve=keys.olga)
    for k in (keys.alice, keys.bob):
        curve_daemon.client(curve=k).release()
    p = run("-m", "mrairc_rt.clients.scan", "--json", "--periods", "2", "--command-endpoint", curve_daemon.command_endpoint,
            "--telemetry-endpoint", curve_daemon.telemetry_endpoint, "--client-key", keys.file("bob"),
            "--server-key", keys.file("server", secret=False))
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["samples"] > 0
    ctl = olga.status()["control"]
    assert ctl["holder"] is None and ctl["taken"] >= 1  # bob had it for the scan and released it


def test_probe(curve_daemon, keys, tmp_path, daemon):
    cfg = tmp_path / "curve.yaml"
    settings = dict(s.split("=", 1) for s in keys.daemon_settings())
    cfg.write_text("zmq:\n  auth:\n" + "".join(f"    {k.split('.')[-1]}: {v}\n" for k, v in settings.items()))
    # a generous reply timeout: on a loaded 2-core machine the handshake and reply can take seconds
    p = run("-m", "mrairc_rt.cli", "probe", "--config", str(cfg), "--command-endpoint", curve_daemon.command_endpoint,
            "--timeout", "20")
    assert p.returncode == 0, (p.stdout, p.stderr)  # the daemon's own key pair is an observer key
    assert json.loads(p.stdout) == {"healthy": True, "state": "run", "mode": "hold",
                                    "endpoint": curve_daemon.command_endpoint, "error": None}
    p = run("-m", "mrairc_rt.cli", "probe", "--config", str(cfg), "--command-endpoint", curve_daemon.command_endpoint,
            "--client-key", keys.file("mallory"), "--server-key", keys.file("server", secret=False), "--timeout", "1")
    assert p.returncode == 1 and "refused the handshake" in json.loads(p.stdout)["error"]
    p = run("-m", "mrairc_rt.cli", "probe", "--command-endpoint", daemon.command_endpoint, "--timeout", "20")
    assert json.loads(p.stdout)["error"] is None or "state" in json.loads(p.stdout)["error"], p.stdout
    assert p.returncode == (0 if json.loads(p.stdout)["state"] == "run" else 1)  # no authentication: it answers
    p = run("-m", "mrairc_rt.cli", "probe", "--command-endpoint", f"tcp://127.0.0.1:{free_port()}", "--timeout", "0.5")
    assert p.returncode == 1 and "no reply" in json.loads(p.stdout)["error"]


def test_ctl_with_keys_and_without(curve_daemon, keys):
    # the operator's command line passes the same key flags: an observer key reads, no key cannot connect (exit 4)
    ep = ["--command-endpoint", curve_daemon.command_endpoint, "--telemetry-endpoint", curve_daemon.telemetry_endpoint]
    p = run("-m", "mrairc_rt.cli", "ctl", "status", "--json", *ep, "--timeout", "20", "--client-key",
            keys.file("olga"), "--server-key", keys.file("server", secret=False))
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["state"] == "run"
    p = run("-m", "mrairc_rt.cli", "ctl", "status", *ep, "--timeout", "2")
    assert p.returncode == 4 and "Traceback" not in p.stderr, (p.returncode, p.stderr)
    p = run("-m", "mrairc_rt.cli", "ctl", "load", "10", *ep, "--timeout", "20", "--client-key", keys.file("olga"),
            "--server-key", keys.file("server", secret=False))
    assert p.returncode == 3 and "observer" in p.stderr, p.stderr

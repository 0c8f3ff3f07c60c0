"""service/auth.py, socket-free: which binds count as loopback, the key ring, the ZAP decision (RFC 27 frames in,
frames out) and the start-up checks of ``zmq.auth``."""

from __future__ import annotations

import os

import pytest
import zmq
from zmq.utils import z85

from mrairc_rt.config import AuthConfig
from mrairc_rt.protocol.keys import KeyFileError, write_key_pair
from mrairc_rt.service import auth as A


@pytest.mark.parametrize("ep", ["tcp://127.0.0.1:5555", "tcp://127.0.0.1:*", "tcp://127.3.4.5:1", "tcp://localhost:5555",
                                "tcp://LOCALHOST:5555", "tcp://[::1]:5555", "tcp://::1:5555",
                                "tcp://[::ffff:127.0.0.1]:5555", "ipc:///tmp/mrairc.sock", "inproc://x"])
def test_loopback_binds(ep):
    assert A.is_loopback_endpoint(ep)


@pytest.mark.parametrize("ep", ["tcp://*:5555", "tcp://0.0.0.0:5555", "tcp://[::]:5555", "tcp://192.168.1.20:5555",
                                "tcp://10.0.0.1:*", "tcp://eth0:5555", "tcp://lab-host:5555", "tcp://128.0.0.1:5555",
                                "tcp://[::ffff:10.0.0.1]:5555", "ws://127.0.0.1:5555", "pgm://eth0;239.1.1.1:5555",
                                "tcp://", "5555", ""])
def test_non_loopback_binds(ep):
    assert not A.is_loopback_endpoint(ep)


def _key() -> tuple[str, bytes]:
    pub, _ = zmq.curve_keypair()
    return pub.decode(), z85.decode(pub)


def _request(raw_key: bytes, *, mechanism=b"CURVE", domain=b"mrairc-rt", version=b"1.0", rid=b"7") -> list[bytes]:
    return [version, rid, domain, b"192.168.1.9", b"", mechanism, raw_key]


@pytest.fixture
def ring():
    r = A.KeyRing()
    op, op_raw = _key()
    ob, ob_raw = _key()
    r.add(op, A.OPERATOR, "alice")
    r.add(ob, A.OBSERVER)
    return r, (op, op_raw), (ob, ob_raw)


def test_zap_accepts_known_keys_with_their_role_as_user_id(ring):
    r, (op, op_raw), (ob, ob_raw) = ring
    zap = A.Zap(r)
    v, rid, code, text, uid, meta = zap.answer(_request(op_raw))
    assert (v, rid, code, text, meta) == (b"1.0", b"7", b"200", b"OK", b"")
    assert uid == f"operator:{op[:8]}".encode()
    assert r.by_user_id[uid.decode()].name == "alice" and r.by_user_id[uid.decode()].operator
    uid2 = zap.answer(_request(ob_raw))[4]
    assert uid2 == f"observer:{ob[:8]}".encode()
    assert r.by_user_id[uid2.decode()].name == ob[:8]  # a key given in the config is named by its prefix
    assert zap.allowed == {"observer": 1, "operator": 1} and zap.refused == 0


def test_zap_refuses_an_unknown_key_and_keeps_a_bounded_record(ring):
    r, _, _ = ring
    zap = A.Zap(r, clock=lambda: 1000.0)
    stranger, raw = _key()
    reply = zap.answer(_request(raw))
    assert reply[2] == b"400" and reply[3] == b"unknown key" and reply[4] == b""
    assert zap.refused == 1
    assert zap.refusals == [{"t_unix_s": 1000.0, "address": "192.168.1.9", "key": stranger[:8], "reason": "unknown key"}]
    for _ in range(100):
        zap.answer(_request(raw))
    assert zap.refused == 101 and len(zap.refusals) == A.Zap.MAX_REFUSALS_KEPT


@pytest.mark.parametrize("frames,code,text", [
    (_request(bytes(32), mechanism=b"NULL")[:6], b"400", b"CURVE is required"),
    (_request(bytes(32), mechanism=b"PLAIN") + [b"pw"], b"400", b"CURVE is required"),
    (_request(bytes(32), domain=b"other"), b"400", b"unknown ZAP domain"),
    (_request(bytes(32), version=b"2.0"), b"500", b"unsupported ZAP version"),
    (_request(bytes(31)), b"500", b"malformed CURVE credentials"),
    (_request(bytes(32))[:6], b"500", b"malformed CURVE credentials"),
    ([b"1.0", b"9"], b"500", b"malformed ZAP request"),
    ([b"1.0", b"9"] + [b""] * 30, b"500", b"malformed ZAP request"),
])
def test_zap_refuses_what_is_not_a_curve_request_of_ours(ring, frames, code, text):
    zap = A.Zap(ring[0])
    reply = zap.answer(frames)
    assert len(reply) == 6 and reply[2] == code and reply[3] == text and reply[4] == b""
    assert reply[1] == frames[1]  # the request id is echoed, so ZeroMQ can match the answer
    assert zap.refused == 1


def test_a_key_has_one_role():
    r = A.KeyRing()
    k, _ = _key()
    r.add(k, A.OPERATOR, "a")
    assert r.add(k, A.OPERATOR, "b").name == "a"  # the same key twice in one role: kept once
    with pytest.raises(ValueError, match="both operator and observer"):
        r.add(k, A.OBSERVER)
    with pytest.raises(ValueError, match="unknown role"):
        r.add(_key()[0], "admin")


def test_load_keyring_reads_role_directories_and_lists(tmp_path):
    _, _, alice = write_key_pair(tmp_path / "operators", "alice")
    _, _, scope = write_key_pair(tmp_path / "observers", "scope")
    (tmp_path / "observers" / "README").write_text("not a key")
    listed, _ = _key()
    server, _ = _key()
    a = AuthConfig(enabled=True, server_secret_file="x", operators_dir=str(tmp_path / "operators"),
                   observers_dir=str(tmp_path / "observers"), observers=(listed,))
    r = A.load_keyring(a, server)
    assert {k: (p.role, p.name) for k, p in r.by_key.items()} == {
        alice: ("operator", "alice"), scope: ("observer", "scope"), listed: ("observer", listed[:8]),
        server: ("observer", "server")}
    r2 = A.load_keyring(a.model_copy(update={"server_key_is_observer": False}), server)
    assert server not in r2.by_key


def test_load_keyring_errors_name_the_config_key(tmp_path):
    a = AuthConfig(enabled=True, server_secret_file="x", operators_dir=str(tmp_path / "missing"))
    with pytest.raises(KeyFileError, match=r"zmq.auth.operators_dir: no such directory"):
        A.load_keyring(a)
    (tmp_path / "ops").mkdir()
    (tmp_path / "ops" / "bad.key").write_text('public-key = "short"\n')
    with pytest.raises(KeyFileError, match="zmq.auth.operators_dir.*40-character"):
        A.load_keyring(a.model_copy(update={"operators_dir": str(tmp_path / "ops")}))
    (tmp_path / "ops" / "bad.key").unlink()
    with pytest.raises(ValueError, match="no client key found"):  # an empty directory: nobody could connect
        A.load_keyring(a.model_copy(update={"operators_dir": str(tmp_path / "ops"), "server_key_is_observer": False}))
    pub, _, _ = write_key_pair(tmp_path / "ops", "same")
    (tmp_path / "obs").mkdir()
    (tmp_path / "obs" / "same.key").write_text(pub.read_text())  # one key in both roles' directories
    with pytest.raises(ValueError, match="zmq.auth.observers_dir: key .* is both operator and observer"):
        A.load_keyring(a.model_copy(update={"operators_dir": str(tmp_path / "ops"),
                                            "observers_dir": str(tmp_path / "obs")}))


ENDPOINTS_LOCAL = {"command": "tcp://127.0.0.1:5555", "telemetry": "ipc:///tmp/t"}


def test_setup_auth_refuses_a_non_loopback_bind_without_curve():
    with pytest.raises(A.AuthConfigError) as e:
        A.setup_auth(AuthConfig(), {"command": "tcp://0.0.0.0:5555", "telemetry": "tcp://127.0.0.1:5556"})
    msg = str(e.value)
    assert "tcp://0.0.0.0:5555 (command)" in msg and "telemetry" not in msg.split("without")[0]
    assert "zmq.auth.enabled" in msg and "zmq.auth.allow_insecure_non_loopback" in msg
    with pytest.raises(A.AuthConfigError, match=r"tcp://\*:5556 \(telemetry\)"):
        A.setup_auth(AuthConfig(), {"command": "tcp://127.0.0.1:5555", "telemetry": "tcp://*:5556"})
    assert A.setup_auth(AuthConfig(), ENDPOINTS_LOCAL) == A.AuthSetup(False)


def test_setup_auth_allows_insecure_only_explicitly_and_warns():
    s = A.setup_auth(AuthConfig(allow_insecure_non_loopback=True), {"command": "tcp://*:5555",
                                                                     "telemetry": "tcp://127.0.0.1:5556"})
    assert not s.enabled and s.insecure == {"command": "tcp://*:5555"}
    (w,) = s.warnings
    assert "tcp://*:5555 (command) without authentication" in w and "allow_insecure_non_loopback" in w
    assert s.status()["insecure_non_loopback"] == {"command": "tcp://*:5555"}


def test_setup_auth_with_curve_reads_the_keys_and_warns_about_a_readable_secret(tmp_path):
    _, sec, pub = write_key_pair(tmp_path, "server")
    write_key_pair(tmp_path / "ops", "alice")
    a = AuthConfig(enabled=True, server_secret_file=str(sec), operators_dir=str(tmp_path / "ops"))
    s = A.setup_auth(a, {"command": "tcp://0.0.0.0:5555", "telemetry": "tcp://*:5556"})  # CURVE: any bind
    assert s.enabled and s.public_key == pub and len(s.secret_key) == 40 and s.warnings == ()
    assert s.ring.counts() == {"observer": 1, "operator": 1}  # alice, and the server's own key as observer
    os.chmod(sec, 0o644)
    (w,) = A.setup_auth(a, ENDPOINTS_LOCAL).warnings
    assert w.startswith("zmq.auth.server_secret_file: ") and "mode 0644" in w and "chmod 600" in w
    with pytest.raises(KeyFileError, match="zmq.auth.server_secret_file: no such file"):
        A.setup_auth(a.model_copy(update={"server_secret_file": str(tmp_path / "nope")}), ENDPOINTS_LOCAL)
    with pytest.raises(KeyFileError, match="zmq.auth.server_secret_file: .*server.key holds no secret key"):
        A.setup_auth(a.model_copy(update={"server_secret_file": str(tmp_path / "server.key")}), ENDPOINTS_LOCAL)

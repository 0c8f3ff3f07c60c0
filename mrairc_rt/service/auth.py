"""Authentication and roles, sans-I/O (docs/protocol.md, "Authentication"): which bind addresses count as
loopback, the allow-list of client keys by role (``KeyRing``), and the ZAP decision (``Zap.answer``: one ZAP
request's frames -> the reply's frames, RFC 27) that ``service/zapsock.py`` feeds from the ZAP socket in the
loop's spare time. Nothing here touches a socket, so every rule is unit-tested without one.

Roles: ``observer`` (telemetry, ``status``, ``config``) and ``operator`` (every command; mutating ones under the
control lease, ``service/lease.py``). A handshake from a key in neither list is refused (ZAP status 400): the
client gets no subscription and no command through. An accepted handshake gets the User-Id
``"<role>:<first 8 characters of its Z85 public key>"``, which ZeroMQ attaches to every message of that
connection; the command socket reads it back and maps it to the ``Peer`` made here.
"""

from __future__ import annotations

import ipaddress
import re
import time
from dataclasses import dataclass
from pathlib import Path

OBSERVER = "observer"
OPERATOR = "operator"
ROLES = (OBSERVER, OPERATOR)
ZAP_VERSION = b"1.0"
ZAP_DOMAIN = "mrairc-rt"
ZAP_ENDPOINT = "inproc://zeromq.zap.01"
USER_ID_KEY_CHARS = 8
MAX_ZAP_FRAMES = 16  # a CURVE request has 7 frames (PLAIN 8); more is not a request of ours

_LOCAL_TRANSPORTS = ("ipc", "inproc")
_ENDPOINT = re.compile(r"^(?P<transport>[a-z]+)://(?P<address>.*)$")


# ---- bind addresses ------------------------------------------------------------------------------------------
def endpoint_host(endpoint: str) -> tuple[str, str | None]:
    """(transport, host) of a bind endpoint; host None for ipc/inproc (and for anything unparsable)."""
    m = _ENDPOINT.match(endpoint.strip())
    if m is None:
        return "", None
    transport, addr = m["transport"], m["address"]
    if transport in _LOCAL_TRANSPORTS:
        return transport, None
    if ";" in addr:  # tcp://source;address is a connect form: the bound part is the last
        addr = addr.rsplit(";", 1)[1]
    if addr.startswith("["):  # [IPv6]:port
        host = addr[1:addr.find("]")] if "]" in addr else addr[1:]
    elif addr.count(":") > 1:  # bare IPv6 with a port: the last colon separates it
        host = addr.rsplit(":", 1)[0]
    else:
        host = addr.split(":", 1)[0]
    return transport, host


def is_loopback_endpoint(endpoint: str) -> bool:
    """True when a bind on ``endpoint`` is reachable from this machine only: ``ipc://``, ``inproc://``, or tcp on
    127.0.0.0/8, ::1 (also as ::ffff:127.x.x.x) or ``localhost``. Everything else is not: wildcards (``*``,
    ``0.0.0.0``, ``::``), other addresses, host and interface names, other transports."""
    transport, host = endpoint_host(endpoint)
    if transport in _LOCAL_TRANSPORTS:
        return True
    if transport != "tcp" or not host:
        return False
    if host.lower() == "localhost":
        return True
    try:
        ip = ipaddress.ip_address(host.split("%", 1)[0])
    except ValueError:
        return False  # a host or interface name, or the wildcard *
    if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
        ip = ip.ipv4_mapped
    return ip.is_loopback


def insecure_binds(endpoints: dict[str, str]) -> dict[str, str]:
    """The endpoints (by name) that are not loopback."""
    return {k: v for k, v in endpoints.items() if not is_loopback_endpoint(v)}


# ---- who may do what -----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Peer:
    """An authenticated client: its role, the User-Id of its connection, and a name (the key file's stem, or the
    key's prefix for keys listed in the config)."""

    role: str
    user_id: str
    name: str
    key: str  # Z85 public key

    @property
    def operator(self) -> bool:
        return self.role == OPERATOR

    def describe(self) -> str:
        """``operator alice (operator:Ab3dE9xY)``."""
        return f"{self.role} {self.name} ({self.user_id})"


class KeyRing:
    """The allow-list: Z85 public key -> Peer. Built once at start-up; lookups are dict lookups."""

    def __init__(self) -> None:
        self.by_key: dict[str, Peer] = {}
        self.by_user_id: dict[str, Peer] = {}

    def add(self, key: str, role: str, name: str | None = None) -> Peer:
        if role not in ROLES:
            raise ValueError(f"unknown role {role!r} (roles: {', '.join(ROLES)})")
        old = self.by_key.get(key)
        if old is not None:
            if old.role != role:
                raise ValueError(f"key {key[:USER_ID_KEY_CHARS]}... ({old.name}) is both {old.role} and {role}: give "
                                 f"each key one role")
            return old
        uid = f"{role}:{key[:USER_ID_KEY_CHARS]}"
        if uid in self.by_user_id:  # two keys with the same 8-character prefix (about 1 in 2^51 per pair)
            uid = f"{role}:{key}"
        p = Peer(role, uid, name or key[:USER_ID_KEY_CHARS], key)
        self.by_key[key] = p
        self.by_user_id[uid] = p
        return p

    def counts(self) -> dict:
        return {r: sum(1 for p in self.by_key.values() if p.role == r) for r in ROLES}


def load_keyring(auth, server_public: str | None = None) -> KeyRing:
    """The KeyRing of a ``zmq.auth`` config section (directories read now); KeyFileError / ValueError name the
    config key at fault."""
    from mrairc_rt.protocol.keys import read_public_dir  # noqa: PLC0415

    ring = KeyRing()
    for role, dir_field, list_field in ((OPERATOR, "operators_dir", "operators"),
                                        (OBSERVER, "observers_dir", "observers")):
        d = getattr(auth, dir_field)
        if d:
            for key, name in read_public_dir(Path(d), f"zmq.auth.{dir_field}").items():
                try:
                    ring.add(key, role, name)
                except ValueError as e:
                    raise ValueError(f"zmq.auth.{dir_field}: {e}") from None
        for key in getattr(auth, list_field):
            try:
                ring.add(key, role)
            except ValueError as e:
                raise ValueError(f"zmq.auth.{list_field}: {e}") from None
    if server_public is not None and auth.server_key_is_observer and server_public not in ring.by_key:
        ring.add(server_public, OBSERVER, "server")
    if not ring.by_key:
        raise ValueError("zmq.auth: no client key found in operators_dir / observers_dir (NAME.key files) nor in "
                         "operators / observers: nobody could connect")
    return ring


# ---- ZAP (RFC 27) ----------------------------------------------------------------------------------------------
class Zap:
    """The ZAP decision for CURVE handshakes. ``answer(frames)`` takes one request's frames and returns the reply's
    (always one: ZeroMQ waits for it) and counts the outcome. Bounded: a request is at most MAX_ZAP_FRAMES
    frames of ZeroMQ's own making; the work is a dict lookup and a Z85 encoding of 32 bytes."""

    MAX_REFUSALS_KEPT = 16

    def __init__(self, ring: KeyRing, domain: str = ZAP_DOMAIN, clock=time.time) -> None:
        from zmq.utils import z85  # noqa: PLC0415

        self.ring = ring
        self.domain = domain
        self.clock = clock
        self._z85 = z85.encode
        self.allowed = {OBSERVER: 0, OPERATOR: 0}
        self.refused = 0
        self.malformed = 0
        self.refusals: list[dict] = []  # the most recent refusals, oldest first

    def _refuse(self, request_id: bytes, code: bytes, text: bytes, address: bytes, key: str | None) -> list[bytes]:
        self.refused += 1
        r = {"t_unix_s": round(self.clock(), 3), "address": address.decode("utf-8", "replace")[:64],
             "key": key, "reason": text.decode()}
        self.refusals.append(r)
        if len(self.refusals) > self.MAX_REFUSALS_KEPT:
            del self.refusals[0]
        return [ZAP_VERSION, request_id, code, text, b"", b""]

    def answer(self, frames: list[bytes]) -> list[bytes]:
        if len(frames) < 6 or len(frames) > MAX_ZAP_FRAMES:
            self.malformed += 1
            rid = frames[1] if len(frames) > 1 else b""
            return self._refuse(rid, b"500", b"malformed ZAP request", b"", None)
        version, request_id, domain, address, _routing_id, mechanism = frames[:6]
        creds = frames[6:]
        if version != ZAP_VERSION:
            self.malformed += 1
            return self._refuse(request_id, b"500", b"unsupported ZAP version", address, None)
        if domain.decode("utf-8", "replace") != self.domain:
            return self._refuse(request_id, b"400", b"unknown ZAP domain", address, None)
        if mechanism != b"CURVE":
            return self._refuse(request_id, b"400", b"CURVE is required", address, None)
        if len(creds) != 1 or len(creds[0]) != 32:
            self.malformed += 1
            return self._refuse(request_id, b"500", b"malformed CURVE credentials", address, None)
        key = self._z85(creds[0]).decode("ascii")
        peer = self.ring.by_key.get(key)
        if peer is None:
            return self._refuse(request_id, b"400", b"unknown key", address, key[:USER_ID_KEY_CHARS])
        self.allowed[peer.role] += 1
        return [ZAP_VERSION, request_id, b"200", b"OK", peer.user_id.encode("ascii"), b""]

    def status(self) -> dict:
        return {"handshakes_allowed": dict(self.allowed), "handshakes_refused": self.refused,
                "zap_malformed": self.malformed, "last_refusals": list(self.refusals)}


# ---- start-up ------------------------------------------------------------------------------------------------------
class AuthConfigError(ValueError):
    """The daemon must not start with this configuration (the message names the config key)."""


@dataclass
class AuthSetup:
    """What the daemon needs from ``zmq.auth`` once its files are read: its key pair, the allow-list, and the
    warnings to print and report (in ``status.warnings``)."""

    enabled: bool
    public_key: str | None = None
    secret_key: str | None = None
    ring: KeyRing | None = None
    lease_s: float = 30.0
    insecure: dict | None = None  # non-loopback endpoints bound without CURVE (allowed explicitly)
    warnings: tuple[str, ...] = ()

    def status(self) -> dict:
        return {"enabled": self.enabled, "mechanism": "CURVE" if self.enabled else "NULL",
                "keys": self.ring.counts() if self.ring else None,
                "server_public_key": self.public_key, "insecure_non_loopback": dict(self.insecure or {})}


def setup_auth(auth, endpoints: dict[str, str]) -> AuthSetup:
    """Check ``zmq.auth`` against the endpoints the daemon will bind and read its key files. Raises
    AuthConfigError for a non-loopback bind without CURVE (unless ``allow_insecure_non_loopback``), KeyFileError
    / ValueError for a key file or directory that cannot be used (each naming its config key)."""
    from mrairc_rt.protocol.keys import read_key_pair, secret_file_warning  # noqa: PLC0415

    exposed = insecure_binds(endpoints)
    if not auth.enabled:
        if not exposed:
            return AuthSetup(False)
        where = ", ".join(f"{ep} ({name})" for name, ep in exposed.items())
        if not auth.allow_insecure_non_loopback:
            raise AuthConfigError(
                f"refusing to bind {where} without authentication: that address is not loopback, so anyone who "
                f"can reach it could drive the stage. Set zmq.auth.enabled: true (CURVE keys and roles, "
                f"docs/protocol.md \"Authentication\"), bind 127.0.0.1, or set "
                f"zmq.auth.allow_insecure_non_loopback: true to accept that")
        return AuthSetup(False, insecure=exposed, warnings=(
            f"binding {where} without authentication (zmq.auth.allow_insecure_non_loopback: true): anyone who can "
            f"reach it can drive the stage",))
    public, secret = read_key_pair(auth.server_secret_file, "zmq.auth.server_secret_file")
    ring = load_keyring(auth, public)
    w = secret_file_warning(auth.server_secret_file)
    return AuthSetup(True, public, secret, ring, auth.lease_s, warnings=(f"zmq.auth.server_secret_file: {w}",)
                     if w else ())

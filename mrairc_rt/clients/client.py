"""A small Python client for the daemon's ZeroMQ protocol (docs/protocol.md).

    from mrairc_rt.clients.client import Client, TelemetrySubscriber, run_scan

    with Client("tcp://127.0.0.1:5555") as c, TelemetrySubscriber("tcp://127.0.0.1:5556") as sub:
        c.set_controller("mrairc")
        rec = run_scan(c, sub, freq_hz=10, amplitude_um=2, periods=5)
        print(rec.metrics().rms_um, rec.gaps)

``Client`` methods return the daemon's reply map and raise ``DaemonError`` (with the daemon's message)
when the reply has ``ok: false``, ``DaemonTimeout`` when no reply arrives in ``timeout`` seconds (the REQ
socket is then rebuilt, so the client stays usable); ``DaemonAuthError`` (a DaemonTimeout) when the reason is
that the daemon refused the handshake (an unknown CURVE key, CURVE on one side only).

A daemon with ``zmq.auth.enabled`` (CURVE, docs/protocol.md "Authentication") needs ``curve=``: a
``clients.keys.CurveKeys``, e.g. ``load_curve("alice.key_secret", "server.key")``.
"""

from __future__ import annotations

import re
import time
from dataclasses import dataclass, field

import numpy as np
import zmq

from mrairc_rt import protocol as proto

DEFAULT_COMMAND_ENDPOINT = "tcp://127.0.0.1:5555"
DEFAULT_TELEMETRY_ENDPOINT = "tcp://127.0.0.1:5556"


#: ``transport://address`` as ZeroMQ takes it for ``connect``; tcp needs ``HOST:PORT`` (a port number: a client
#: cannot connect to a wildcard)
_ENDPOINT = re.compile(r"^(?P<transport>[a-z]+)://(?P<address>.+)$")
_TCP_ADDRESS = re.compile(r"^(?P<host>\[[0-9A-Fa-f:.]+\]|[^:\[\]/\s]+):(?P<port>[0-9]{1,5})$")
_TRANSPORTS = ("tcp", "ipc", "inproc", "ws", "wss", "pgm", "epgm", "udp", "vmci")


class EndpointError(ValueError):
    """An endpoint ZeroMQ would refuse (``localhost:5555`` without ``tcp://``, a port out of range, ...)."""


def check_endpoint(endpoint, what: str = "endpoint") -> str:
    """``endpoint`` if it is one a client can connect to, else EndpointError naming ``what`` (e.g. the flag) and
    showing the expected form. Checked before any socket exists, so nothing is left open (ZeroMQ itself answers
    a malformed address with a bare ``Invalid argument`` and leaves the socket to block the context's term)."""
    hint = "a ZeroMQ endpoint such as tcp://127.0.0.1:5555"
    if not isinstance(endpoint, str) or not endpoint.strip():
        raise EndpointError(f"{what} must be {hint}, got {endpoint!r}")
    m = _ENDPOINT.match(endpoint)
    if m is None:
        fix = f" (did you mean tcp://{endpoint}?)" if _TCP_ADDRESS.match(endpoint) else ""
        raise EndpointError(f"{what} must be {hint}, got {endpoint!r}{fix}")
    transport = m["transport"]
    if transport not in _TRANSPORTS:
        raise EndpointError(f"{what}: unknown transport {transport!r} in {endpoint!r} (ZeroMQ knows "
                            f"{', '.join(_TRANSPORTS)}); expected {hint}")
    if transport == "tcp":
        a = _TCP_ADDRESS.match(m["address"])
        if a is None:
            raise EndpointError(f"{what}: {endpoint!r} is not tcp://HOST:PORT with a port number; expected {hint}")
        if not 1 <= int(a["port"]) <= 65535:
            raise EndpointError(f"{what}: port {a['port']} in {endpoint!r} is out of range (1-65535)")
    return endpoint


def _connect(ctx: zmq.Context, kind: int, endpoint: str, options: tuple = (), curve=None) -> zmq.Socket:
    """A socket of ``kind`` connected to ``endpoint`` (as a CURVE client with ``curve``, a CurveKeys); closed
    again (LINGER 0) if anything fails, so a failed connect never leaves a socket behind that would block
    ``ctx.term()``."""
    s = ctx.socket(kind)
    try:
        s.setsockopt(zmq.LINGER, 0)
        for opt, val in options + (curve.socket_options() if curve is not None else ()):
            s.setsockopt(opt, val)
        s.connect(endpoint)
    except BaseException:
        s.close(0)
        raise
    return s


class _Handshakes:
    """The handshake outcomes of one socket (ZeroMQ's socket monitor), so that a refused key or a CURVE/NULL
    mismatch is told apart from a daemon that is not there. ``explain()`` says what went wrong, or None."""

    EVENTS = (zmq.EVENT_HANDSHAKE_SUCCEEDED | zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL
              | zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL | zmq.EVENT_HANDSHAKE_FAILED_AUTH)

    def __init__(self, sock: zmq.Socket, curve) -> None:
        self.sock = sock
        self.curve = curve
        self.mon = sock.get_monitor_socket(self.EVENTS)
        self.failed: tuple[int, int] | None = None  # (event, value) of the last failure
        self.succeeded = False

    def poll(self) -> None:
        from zmq.utils.monitor import parse_monitor_message  # noqa: PLC0415

        for _ in range(64):  # bounded: a reconnecting socket adds one pair of events per attempt
            try:
                ev = parse_monitor_message(self.mon.recv_multipart(zmq.NOBLOCK))
            except (zmq.Again, zmq.ZMQError):
                return
            if ev["event"] == zmq.EVENT_HANDSHAKE_SUCCEEDED:
                self.succeeded, self.failed = True, None
            else:
                self.failed = (ev["event"], ev["value"])

    def explain(self) -> str | None:
        self.poll()
        if self.failed is None:
            return None
        ev, value = self.failed
        if ev == zmq.EVENT_HANDSHAKE_FAILED_AUTH:
            who = f"this client's key {self.curve.public[:8]}..." if self.curve is not None else "this client"
            return (f"the daemon refused the handshake (ZAP status {value}): {who} is in none of its allow-lists "
                    f"(zmq.auth.operators_dir / observers_dir)")
        if ev == zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL and value == zmq.PROTOCOL_ERROR_ZMTP_MECHANISM_MISMATCH:
            return ("handshake failed: security mechanism mismatch: " + (
                "this client uses CURVE (--client-key/--server-key), the daemon does not" if self.curve is not None
                else "the daemon requires CURVE (zmq.auth.enabled): give --client-key and --server-key"))
        if self.curve is not None:
            return (f"the CURVE handshake failed (ZeroMQ event {ev}, value {value}): is --server-key the public key "
                    f"of the daemon at this endpoint, and does that daemon use CURVE?")
        return (f"the handshake failed (ZeroMQ event {ev}, value {value}): the daemon probably requires CURVE "
                f"(zmq.auth.enabled): give --client-key and --server-key")

    def close(self) -> None:
        try:
            self.sock.disable_monitor()
        except zmq.ZMQError:
            pass
        self.mon.close(0)


class DaemonError(RuntimeError):
    """The daemon refused a command (``ok: false``); ``str(e)`` is its message."""

    def __init__(self, message: str, cmd: str | None = None, reply: dict | None = None) -> None:
        super().__init__(message)
        self.cmd = cmd
        self.reply = reply or {}


class DaemonTimeout(DaemonError, TimeoutError):
    """No reply within the timeout (daemon down, busy, or the request was dropped as oversize)."""


class DaemonAuthError(DaemonTimeout):
    """No reply because the daemon refused the handshake (unknown key, CURVE on one side only, wrong server
    key); ``str(e)`` says which."""


class Client:
    def __init__(self, command_endpoint: str = DEFAULT_COMMAND_ENDPOINT, timeout: float = 2.0,
                 context: zmq.Context | None = None, *, curve=None) -> None:
        self.endpoint = check_endpoint(command_endpoint, "command endpoint")
        self.curve = curve  # clients.keys.CurveKeys, or None (no authentication)
        self.timeout = float(timeout)
        if not (self.timeout > 0 and self.timeout < float("inf")):
            raise ValueError(f"timeout must be a finite number of seconds > 0, got {timeout!r}")
        self._own_ctx = context is None
        self.ctx = context or zmq.Context()
        self._sock: zmq.Socket | None = None
        self._hs: _Handshakes | None = None

    # ---- plumbing -------------------------------------------------------------------------------------
    def _socket(self) -> zmq.Socket:
        if self._sock is None:
            self._sock = _connect(self.ctx, zmq.REQ, self.endpoint, curve=self.curve)
            self._hs = _Handshakes(self._sock, self.curve)
        return self._sock

    def _reset(self) -> None:
        if self._hs is not None:
            self._hs.close()
            self._hs = None
        if self._sock is not None:
            self._sock.close(0)
            self._sock = None

    def call_raw(self, payload: bytes | list[bytes], timeout: float | None = None) -> dict:
        """Send raw frame(s) as one request and return the decoded reply map (no ok-check)."""
        s = self._socket()
        frames = [payload] if isinstance(payload, (bytes, bytearray, memoryview)) else list(payload)
        s.send_multipart(frames)
        t = self.timeout if timeout is None else timeout
        if not s.poll(int(t * 1000)):
            why = self._hs.explain() if self._hs is not None else None
            self._reset()
            if why:
                raise DaemonAuthError(f"no reply from {self.endpoint} within {t:g} s: {why}")
            raise DaemonTimeout(f"no reply from {self.endpoint} within {t:g} s")
        return proto.decode_message(s.recv())

    def request(self, cmd: str, timeout: float | None = None, **params) -> dict:
        params = {k: v for k, v in params.items() if v is not None}
        reply = self.call_raw(proto.encode_request(cmd, **params), timeout)
        if not isinstance(reply, dict) or not reply.get("ok"):
            msg = reply.get("error", repr(reply)) if isinstance(reply, dict) else repr(reply)
            raise DaemonError(msg, cmd, reply if isinstance(reply, dict) else None)
        return reply

    def wait_ready(self, timeout: float = 30.0) -> dict:
        """Poll ``status`` until the daemon answers (e.g. right after starting it); DaemonTimeout after
        ``timeout`` seconds in all, saying so (not the last poll's remainder)."""
        t_end = time.monotonic() + timeout
        while True:
            left = t_end - time.monotonic()
            if left <= 0:
                raise DaemonTimeout(f"no reply from {self.endpoint} within {timeout:g} s", "status")
            try:
                return self.status(timeout=min(1.0, left))
            except DaemonAuthError as e:  # refused: waiting longer will not help
                e.cmd = "status"
                raise
            except DaemonTimeout:
                continue

    # ---- commands ---------------------------------------------------------------------------------------
    def status(self, histograms: bool = False, timeout: float | None = None) -> dict:
        return self.request("status", timeout=timeout, histograms=True if histograms else None)

    def set_controller(self, controller: str) -> dict:
        return self.request("set_controller", controller=controller)

    def set_gains(self, kd: float | None = None, kt: float | None = None, gamma_d: float | None = None,
                  gamma_t: float | None = None) -> dict:
        return self.request("set_gains", kd=kd, kt=kt, gamma_d=gamma_d, gamma_t=gamma_t)

    def adapt(self, mode: str) -> dict:
        return self.request("adapt", mode=mode)

    def set_setpoint(self, y_um: float, ramp_um_s: float | None = None) -> dict:
        return self.request("set_setpoint", y_um=y_um, ramp_um_s=ramp_um_s)

    def start_scan(self, freq_hz: float | None = None, amplitude_um: float | None = None,
                   offset_um: float | None = None, periods: float | None = None, hold_s: float | None = None,
                   ramp_um_s: float | None = None) -> dict:
        return self.request("start_scan", freq_hz=freq_hz, amplitude_um=amplitude_um, offset_um=offset_um,
                            periods=periods, hold_s=hold_s, ramp_um_s=ramp_um_s)

    def stop(self) -> dict:
        return self.request("stop")

    def set_load(self, load_g: float) -> dict:
        return self.request("set_load", load_g=load_g)

    def reset_fault(self) -> dict:
        return self.request("reset_fault")

    def inject_fault(self, kind: str, duration_s: float, value: float | None = None) -> dict:
        """An emulated sensor/actuator fault (SIL, emulated dSPACE board; docs/faults.md)."""
        return self.request("inject_fault", kind=kind, duration_s=duration_s, value=value)

    def reset_stats(self) -> dict:
        return self.request("reset_stats")

    def shutdown(self) -> dict:
        return self.request("shutdown")

    def lease(self) -> dict:
        """Take or renew the control lease (authentication on; docs/protocol.md, "The control lease")."""
        return self.request("lease")

    def release(self) -> dict:
        """Give the control lease back."""
        return self.request("release")

    def close(self) -> None:
        """Close the socket (LINGER 0: unsent requests are dropped) and, if the client made it, the context.
        Never blocks."""
        self._reset()
        if self._own_ctx and not self.ctx.closed:
            self.ctx.destroy(linger=0)

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class TelemetrySubscriber:
    """SUB socket on the daemon's PUB endpoint. ``recv()`` returns (topic, message); telemetry blocks are
    checked for sequence gaps (``gaps`` = number of holes, ``missing`` = samples lost in them)."""

    def __init__(self, endpoint: str = DEFAULT_TELEMETRY_ENDPOINT,
                 topics: tuple[bytes, ...] = proto.TOPICS, context: zmq.Context | None = None,
                 rcvhwm: int = 200000, *, curve=None) -> None:
        self.endpoint = check_endpoint(endpoint, "telemetry endpoint")
        self.curve = curve
        self._own_ctx = context is None
        self.ctx = context or zmq.Context()
        try:
            self.sock = _connect(self.ctx, zmq.SUB, endpoint,
                                 ((zmq.RCVHWM, rcvhwm),) + tuple((zmq.SUBSCRIBE, t) for t in topics), curve)
            self._hs = _Handshakes(self.sock, curve)
        except BaseException:
            if self._own_ctx:
                self.ctx.destroy(linger=0)
            raise
        self.seq = proto.SeqTracker()
        self.events: list[dict] = []
        self.stats: list[dict] = []

    # sequence accounting (protocol.SeqTracker)
    gaps = property(lambda self: self.seq.gaps)
    missing = property(lambda self: self.seq.missing)
    samples = property(lambda self: self.seq.samples)
    blocks_received = property(lambda self: self.seq.blocks)

    def recv(self, timeout: float = 1.0) -> tuple[str, dict] | None:
        if not self.sock.poll(int(timeout * 1000)):
            return None
        frames = self.sock.recv_multipart()
        topic = frames[0].decode("ascii", "replace")
        msg = proto.decode_message(frames[-1])
        if topic == "tel":
            self.seq.block(msg)
        elif topic == "evt":
            self.events.append(msg)
        elif topic == "stats":
            self.stats.append(msg)
        return topic, msg

    def blocks(self, timeout: float = 1.0, duration: float | None = None):
        """Yield telemetry blocks; stops after ``duration`` seconds (None = forever) or when nothing arrives
        for ``timeout`` seconds."""
        t_end = None if duration is None else time.monotonic() + duration
        while t_end is None or time.monotonic() < t_end:
            r = self.recv(timeout)
            if r is None:
                return
            if r[0] == "tel":
                yield r[1]

    def wait_connected(self, timeout: float = 10.0) -> None:
        """Block until the first telemetry block arrives (the subscription is then in place)."""
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            r = self.recv(0.2)
            if r is not None and r[0] == "tel":
                return
        why = self.handshake_error()
        raise TimeoutError(f"no telemetry from {self.endpoint} within {timeout:g} s" + (f": {why}" if why else ""))

    def handshake_error(self) -> str | None:
        """Why the subscription cannot work (a refused handshake, a CURVE mismatch), or None."""
        return self._hs.explain()

    def close(self) -> None:
        """Close the socket (LINGER 0) and, if the subscriber made it, the context. Never blocks."""
        self._hs.close()
        self.sock.close(0)
        if self._own_ctx and not self.ctx.closed:
            self.ctx.destroy(linger=0)

    def __enter__(self) -> "TelemetrySubscriber":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class ScanRecord:
    """What a subscriber received for one scan: all of its samples (ramp, hold, raster) by column."""

    scan_id: int
    params: dict
    reply: dict
    event: dict | None
    columns: dict[str, np.ndarray]
    gaps: int
    missing: int
    ts_s: float
    extra: dict = field(default_factory=dict)

    @property
    def samples(self) -> int:
        return len(self.columns.get("y", ()))

    def metric_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(y_d, y) over the scan's hold and raster segments (what Eqs. 21-22 are taken over)."""
        seg = self.columns["seg"]
        m = (seg == proto.SEG_SCAN_HOLD) | (seg == proto.SEG_RASTER)
        return self.columns["y_d"][m], self.columns["y"][m]

    def metrics(self):
        from mrairc_rt.control.metrics import scan_metrics  # noqa: PLC0415

        yd, y = self.metric_arrays()
        return scan_metrics(yd, y, self.ts_s, self.params["freq_hz"], min(2.0, float(self.params["periods"])))

    @property
    def finished(self) -> bool:
        return self.event is not None and self.event.get("event") == "scan_finished"


def run_scan(client: Client, sub: TelemetrySubscriber, timeout: float | None = None, **params) -> ScanRecord:
    """Start a scan and collect its telemetry until the daemon's ``scan_finished`` (or ``scan_aborted``)
    event for it arrives. ``params`` are start_scan's (freq_hz, amplitude_um, offset_um, periods, hold_s,
    ramp_um_s)."""
    sub.wait_connected()
    gaps0, missing0 = sub.gaps, sub.missing
    reply = client.start_scan(**params)
    sid = int(reply["scan_id"])
    if timeout is None:
        timeout = 10.0 + 5.0 * float(reply["duration_s"])
    parts: dict[str, list] = {k: [] for k in ("seq",) + proto.COLUMNS}
    event = None
    ts_s = None
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        r = sub.recv(0.5)
        if r is None:
            continue
        topic, msg = r
        if topic == "tel":
            ts_s = float(msg["ts_s"])
            sc = np.asarray(msg["scan"])
            idx = np.nonzero(sc == sid)[0]
            if len(idx):
                parts["seq"].append(msg["seq0"] + idx)
                for k in proto.COLUMNS:
                    parts[k].append(np.asarray(msg[k])[idx])
        elif topic == "evt" and msg.get("scan_id") == sid and msg.get("event") in ("scan_finished",
                                                                                   "scan_aborted"):
            event = msg
            break
    cols = {k: (np.concatenate(v) if v else np.zeros(0)) for k, v in parts.items()}
    return ScanRecord(scan_id=sid, params=reply.get("params", params), reply=reply, event=event, columns=cols,
                      gaps=sub.gaps - gaps0, missing=sub.missing - missing0,
                      ts_s=ts_s if ts_s is not None else float(reply["duration_s"]) / max(1, int(reply["samples"])))

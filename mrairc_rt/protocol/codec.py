"""The protocol's codec: request decoding (bounded), reply encoding, and decoding of the daemon's messages.
Pure functions (no sockets); see docs/protocol.md for the wire description. Every failure raises
``ProtocolError`` with a message meant for the client."""

from __future__ import annotations

import msgpack

PROTOCOL_VERSION = 1

#: Requests are small maps; anything longer than this is refused before it is unpacked (the socket's own
#: cap, ``zmq.max_message_bytes``, drops bigger frames outright).
MAX_REQUEST_BYTES = 4096

_UNPACK_LIMITS = dict(max_str_len=1024, max_bin_len=1024, max_array_len=64, max_map_len=64, max_ext_len=0)


class ProtocolError(ValueError):
    """A request the daemon refuses; ``str(e)`` is the client-facing message."""


# ---- framing ----------------------------------------------------------------------------------------------------
def decode_request(raw: bytes, max_bytes: int = MAX_REQUEST_BYTES) -> tuple[str, dict]:
    """One request frame -> (command name, parameters). Raises ProtocolError."""
    if not isinstance(raw, (bytes, bytearray, memoryview)):
        raise ProtocolError("request must be bytes")
    n = len(raw)
    if n == 0:
        raise ProtocolError("empty request: expected a msgpack map with a 'cmd' key")
    if n > max_bytes:
        raise ProtocolError(f"request of {n} bytes exceeds the limit of {max_bytes} bytes")
    try:
        obj = msgpack.unpackb(raw, raw=False, strict_map_key=False, use_list=True, **_UNPACK_LIMITS)
    except Exception as e:  # noqa: BLE001 - msgpack raises several types; all mean "not a valid request"
        raise ProtocolError(f"request is not valid msgpack ({type(e).__name__}: {e})") from None
    if not isinstance(obj, dict):
        raise ProtocolError(f"request must be a msgpack map, got {_tname(obj)}")
    for k in obj:
        if not isinstance(k, str):
            raise ProtocolError(f"request keys must be strings, got {_tname(k)} {k!r:.40}")
    cmd = obj.pop("cmd", None)
    if cmd is None:
        raise ProtocolError("request has no 'cmd' key")
    if not isinstance(cmd, str):
        raise ProtocolError(f"'cmd' must be a string, got {_tname(cmd)}")
    return cmd, obj


def encode_request(cmd: str, **params) -> bytes:
    d = {"cmd": cmd}
    d.update(params)
    return msgpack.packb(d, use_bin_type=True)


def ok_reply(cmd: str | None = None, **fields) -> dict:
    d = {"ok": True}
    if cmd is not None:
        d["cmd"] = cmd
    d.update(fields)
    return d


def error_reply(message: str, cmd: str | None = None) -> dict:
    d = {"ok": False, "error": message}
    if cmd is not None:
        d["cmd"] = cmd
    return d


def encode_reply(reply: dict) -> bytes:
    return msgpack.packb(reply, use_bin_type=True, default=_default)


def pack_map_items(d: dict) -> tuple[bytes, int]:
    """A map's key/value pairs packed without the map header, and their count: a fixed part of a reply packed
    once, to be joined to the changing part by ``join_map_items`` (the keys must not repeat)."""
    raw = encode_reply(d)
    return raw[_map_header_len(raw):], len(d)


def join_map_items(items: bytes, n_items: int, d: dict) -> bytes:
    """One msgpack map: the pre-packed pairs of ``pack_map_items`` followed by the pairs of ``d``."""
    raw = encode_reply(d)
    hl = _map_header_len(raw)
    n = n_items + len(d)
    if n < 16:
        hdr = bytes((0x80 | n,))
    elif n < 0x10000:
        hdr = b"\xde" + n.to_bytes(2, "big")
    else:
        hdr = b"\xdf" + n.to_bytes(4, "big")
    return hdr + items + raw[hl:]


def _map_header_len(raw: bytes) -> int:
    b0 = raw[0]
    if b0 & 0xF0 == 0x80:
        return 1
    if b0 == 0xDE:
        return 3
    if b0 == 0xDF:
        return 5
    raise ValueError("not a msgpack map")


def _default(o):
    # numpy scalars, tuples of odd types etc. in status: degrade to float/str rather than fail the reply
    try:
        return float(o)
    except (TypeError, ValueError):
        return str(o)


def _tname(v) -> str:
    if v is None:
        return "nil"
    return {bool: "bool", int: "int", float: "float", str: "string", bytes: "binary", list: "array",
            dict: "map"}.get(type(v), type(v).__name__)


# ---- the daemon's messages -----------------------------------------------------------------------------------
def decode_message(payload: bytes):
    """Decode a telemetry/event/stats payload (trusted: it comes from the daemon)."""
    return msgpack.unpackb(payload, raw=False, strict_map_key=False)

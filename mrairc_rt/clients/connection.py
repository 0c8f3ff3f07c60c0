"""Where the operator's tools (``mrairc-rt ctl``, ``mrairc-rt scope``) find the daemon: the one place that takes the
connection flags and builds ``Client`` / ``TelemetrySubscriber`` from them.

Flags (``add_connection_arguments``): ``--command-endpoint``, ``--telemetry-endpoint`` (default: from ``--config``,
else the protocol's defaults), ``--timeout`` (every command's reply), and ``--client-key FILE`` / ``--server-key FILE``
for the daemon's ZeroMQ CURVE authentication (``clients.keys``: the same flags and the same key loading as every
other client tool; a key file that cannot be used is a usage error naming the flag).
"""

from __future__ import annotations

import argparse
import socket
from dataclasses import dataclass
from pathlib import Path

from mrairc_rt.argtypes import _endpoint, _positive
from mrairc_rt.clients.client import (DEFAULT_COMMAND_ENDPOINT, DEFAULT_TELEMETRY_ENDPOINT, Client,
                                      TelemetrySubscriber, check_endpoint)
from mrairc_rt.clients.keys import CurveKeys, curve_from_args
from mrairc_rt.protocol import TOPICS


class UsageError(ValueError):
    """Flags that do not fit together (exit code 2)."""


@dataclass
class Connection:
    """Endpoints, timeout and (optional) CURVE keys of one daemon; ``client()`` and ``subscriber()`` build the
    sockets. Nothing connects until they are called."""

    command_endpoint: str = DEFAULT_COMMAND_ENDPOINT
    telemetry_endpoint: str = DEFAULT_TELEMETRY_ENDPOINT
    timeout: float = 2.0
    curve: CurveKeys | None = None

    def __post_init__(self) -> None:
        check_endpoint(self.command_endpoint, "--command-endpoint")
        check_endpoint(self.telemetry_endpoint, "--telemetry-endpoint")

    def client(self, timeout: float | None = None) -> Client:
        return Client(self.command_endpoint, self.timeout if timeout is None else timeout, curve=self.curve)

    def subscriber(self, topics: tuple[bytes, ...] = TOPICS, **kw) -> TelemetrySubscriber:
        return TelemetrySubscriber(self.telemetry_endpoint, topics, **kw, curve=self.curve)

    def describe(self) -> dict:
        return {"command_endpoint": self.command_endpoint, "telemetry_endpoint": self.telemetry_endpoint,
                "timeout_s": self.timeout, "curve": self.curve is not None}


def _key_file(name: str):
    def conv(s: str) -> str:
        if not Path(s).is_file():
            raise argparse.ArgumentTypeError(f"{name}: no such file: {s!r}")
        return s
    return conv


def add_connection_arguments(p: argparse.ArgumentParser, *, timeout: float = 2.0, suppress: bool = False) -> None:
    """The connection flags. ``suppress``: leave the defaults to another parser (a subcommand's copy of the flags,
    so that they may be given before or after the subcommand)."""
    def d(v):
        return argparse.SUPPRESS if suppress else v
    p.add_argument("--command-endpoint", type=_endpoint("--command-endpoint"), default=d(None), metavar="URL",
                   help=f"the daemon's command endpoint (default: from --config, else {DEFAULT_COMMAND_ENDPOINT})")
    p.add_argument("--telemetry-endpoint", type=_endpoint("--telemetry-endpoint"), default=d(None), metavar="URL",
                   help=f"the daemon's telemetry endpoint (default: from --config, else {DEFAULT_TELEMETRY_ENDPOINT})")
    p.add_argument("--config", default=d(None), metavar="FILE",
                   help="take the endpoints from this config (a path or a shipped config's name)")
    p.add_argument("--timeout", type=_positive("--timeout"), default=d(timeout), metavar="S",
                   help=f"seconds to wait for each reply of the daemon (default: {timeout:g})")
    p.add_argument("--client-key", type=_key_file("--client-key"), default=d(None), metavar="FILE",
                   help="CURVE authentication: this client's key pair (NAME.key_secret from `mrairc-rt keys`; with "
                        "--server-key)")
    p.add_argument("--server-key", type=_key_file("--server-key"), default=d(None), metavar="FILE",
                   help="CURVE authentication: the daemon's public key (server.key; with --client-key)")


def connection_from_args(a: argparse.Namespace) -> Connection:
    """The Connection the flags describe; UsageError (a ValueError) for flags that do not fit together."""
    cfg = None
    if getattr(a, "config", None):
        from mrairc_rt.config import load_config  # noqa: PLC0415

        cfg = load_config(a.config)
    cmd = a.command_endpoint or (cfg.zmq.command_endpoint if cfg is not None else DEFAULT_COMMAND_ENDPOINT)
    tel = a.telemetry_endpoint or (cfg.zmq.telemetry_endpoint if cfg is not None else DEFAULT_TELEMETRY_ENDPOINT)
    try:
        curve = curve_from_args(a)
    except ValueError as e:  # KeyFileError: names the flag and the file
        raise UsageError(str(e)) from None
    if cfg is not None:  # a config's endpoints are the daemon's bind addresses: a wildcard port cannot be connected
        check_endpoint(cmd, "--command-endpoint" if a.command_endpoint else "the command endpoint of --config")
        check_endpoint(tel, "--telemetry-endpoint" if a.telemetry_endpoint else "the telemetry endpoint of --config")
    return Connection(cmd, tel, float(a.timeout), curve)


def parse_connected_args(p: argparse.ArgumentParser, argv=None) -> argparse.Namespace:
    """``p.parse_args(argv)`` with the connection resolved into ``command_endpoint``, ``telemetry_endpoint`` and
    ``curve``; a missing or unusable key file or a wildcard endpoint from --config is a usage error (exit 2)."""
    a = p.parse_args(argv)
    try:
        conn = connection_from_args(a)
    except ValueError as e:
        p.error(str(e))
    a.command_endpoint, a.telemetry_endpoint, a.curve = conn.command_endpoint, conn.telemetry_endpoint, conn.curve
    return a


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on ``host`` right now (the OS picks it), for a daemon or server started next."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host or "127.0.0.1", 0))
        return s.getsockname()[1]


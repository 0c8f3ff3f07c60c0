"""Where the operator's tools (``mrairc-rt ctl``, ``mrairc-rt scope``) find the daemon: the one place that takes the
connection flags and builds ``Client`` / ``TelemetrySubscriber`` from them.

Flags (``add_connection_arguments``): ``--command-endpoint``, ``--telemetry-endpoint`` (default: from ``--config``,
else the protocol's defaults), ``--timeout`` (every command's reply), and ``--client-key FILE`` / ``--server-key FILE``
for the daemon's ZeroMQ CURVE authentication. The keys are passed to the client classes as ``curve=`` (a
``CurveFiles``) when those classes take that keyword; a client without CURVE support refuses the flags as a usage
error rather than connect unauthenticated. Loading the key files into whatever the client expects is the auth
work's (``curve_from_files`` below is the single place to change).
"""

from __future__ import annotations

import argparse
import inspect
from dataclasses import dataclass
from pathlib import Path

from mrairc_rt.argtypes import _endpoint, _positive
from mrairc_rt.clients.client import (DEFAULT_COMMAND_ENDPOINT, DEFAULT_TELEMETRY_ENDPOINT, Client,
                                      TelemetrySubscriber, check_endpoint)
from mrairc_rt.protocol import TOPICS


class UsageError(ValueError):
    """Flags that do not fit together (exit code 2)."""


@dataclass(frozen=True)
class CurveFiles:
    """The CURVE key files given on the command line: ``client_key`` (the client's secret key certificate) and
    ``server_key`` (the daemon's public key)."""

    client_key: Path
    server_key: Path


def curve_from_files(client_key: Path, server_key: Path):
    """The object handed to ``Client(..., curve=)`` / ``TelemetrySubscriber(..., curve=)``. Until the auth branch
    defines its own (e.g. keys loaded with ``zmq.auth.load_certificate``), the two paths."""
    return CurveFiles(Path(client_key), Path(server_key))


def supports_curve(cls) -> bool:
    """Whether ``cls`` (Client, TelemetrySubscriber) takes a ``curve=`` keyword."""
    try:
        return "curve" in inspect.signature(cls).parameters
    except (TypeError, ValueError):
        return False


@dataclass
class Connection:
    """Endpoints, timeout and (optional) CURVE keys of one daemon; ``client()`` and ``subscriber()`` build the
    sockets. Nothing connects until they are called."""

    command_endpoint: str = DEFAULT_COMMAND_ENDPOINT
    telemetry_endpoint: str = DEFAULT_TELEMETRY_ENDPOINT
    timeout: float = 2.0
    curve: object | None = None

    def __post_init__(self) -> None:
        check_endpoint(self.command_endpoint, "--command-endpoint")
        check_endpoint(self.telemetry_endpoint, "--telemetry-endpoint")
        if self.curve is not None:
            missing = [c.__name__ for c in (Client, TelemetrySubscriber) if not supports_curve(c)]
            if missing:
                raise UsageError("--client-key/--server-key: this installation's clients have no CURVE support "
                                 f"yet ({' and '.join(missing)} take no curve= keyword); refusing to connect "
                                 "without authentication")

    def _curve_kw(self) -> dict:
        return {} if self.curve is None else {"curve": self.curve}

    def client(self, timeout: float | None = None) -> Client:
        return Client(self.command_endpoint, self.timeout if timeout is None else timeout, **self._curve_kw())

    def subscriber(self, topics: tuple[bytes, ...] = TOPICS, **kw) -> TelemetrySubscriber:
        return TelemetrySubscriber(self.telemetry_endpoint, topics, **kw, **self._curve_kw())

    def describe(self) -> dict:
        return {"command_endpoint": self.command_endpoint, "telemetry_endpoint": self.telemetry_endpoint,
                "timeout_s": self.timeout, "curve": self.curve is not None}


def _key_file(name: str):
    def conv(s: str) -> Path:
        p = Path(s)
        if not p.is_file():
            raise argparse.ArgumentTypeError(f"{name}: no such file: {s!r}")
        return p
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
                   help="CURVE authentication: this client's secret key file (with --server-key)")
    p.add_argument("--server-key", type=_key_file("--server-key"), default=d(None), metavar="FILE",
                   help="CURVE authentication: the daemon's public key file (with --client-key)")


def connection_from_args(a: argparse.Namespace) -> Connection:
    """The Connection the flags describe; UsageError (a ValueError) for flags that do not fit together."""
    cfg = None
    if getattr(a, "config", None):
        from mrairc_rt.config import load_config  # noqa: PLC0415

        cfg = load_config(a.config)
    cmd = a.command_endpoint or (cfg.zmq.command_endpoint if cfg is not None else DEFAULT_COMMAND_ENDPOINT)
    tel = a.telemetry_endpoint or (cfg.zmq.telemetry_endpoint if cfg is not None else DEFAULT_TELEMETRY_ENDPOINT)
    ck, sk = getattr(a, "client_key", None), getattr(a, "server_key", None)
    if (ck is None) != (sk is None):
        raise UsageError("--client-key and --server-key go together (CURVE needs both)")
    curve = curve_from_files(ck, sk) if ck is not None else None
    if cfg is not None:  # a config's endpoints are the daemon's bind addresses: a wildcard port cannot be connected
        check_endpoint(cmd, "--command-endpoint" if a.command_endpoint else "the command endpoint of --config")
        check_endpoint(tel, "--telemetry-endpoint" if a.telemetry_endpoint else "the telemetry endpoint of --config")
    return Connection(cmd, tel, float(a.timeout), curve)

"""CURVE keys for clients, and ``mrairc-rt keys`` (docs/protocol.md, "Authentication").

    mrairc-rt keys --dir keys server                       # the daemon's pair: keys/server.key(_secret)
    mrairc-rt keys --dir keys --role operator alice        # + a copy of alice.key in keys/operators/
    mrairc-rt keys --dir keys --role observer scope1       # + a copy of scope1.key in keys/observers/

Each NAME makes ``DIR/NAME.key`` (the public key, mode 0644: give it away) and ``DIR/NAME.key_secret`` (public and
secret key, mode 0600: it stays with its owner; the directory is made mode 0700). ``--role`` also copies the
public file into ``DIR/operators/`` or ``DIR/observers/`` (making both), the directories a daemon's ``zmq.auth.operators_dir`` /
``observers_dir`` name. Existing keys are never overwritten unless ``--force``.

Clients: ``load_curve(client_secret_file, server_public_file)`` -> ``CurveKeys``, passed as
``Client(..., curve=keys)`` / ``TelemetrySubscriber(..., curve=keys)``; every tool takes the same two flags
(``add_key_arguments(parser)``, ``curve_from_args(args)``): ``--client-key FILE`` (your ``.key_secret``) and
``--server-key FILE`` (the daemon's ``server.key``).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

from mrairc_rt.protocol.keys import KeyFileError, read_key_pair, read_public_key, write_key_pair

ROLE_DIRS = {"operator": "operators", "observer": "observers"}


@dataclass(frozen=True)
class CurveKeys:
    """A client's CURVE settings: its key pair and the daemon's public key (Z85 strings)."""

    public: str
    secret: str
    server_public: str

    def __repr__(self) -> str:  # never print a secret
        return f"CurveKeys(public={self.public[:8]}..., server_public={self.server_public[:8]}...)"

    def socket_options(self) -> tuple:
        """(option, value) pairs for a client socket, set before it connects."""
        import zmq  # noqa: PLC0415

        return ((zmq.CURVE_SERVERKEY, self.server_public.encode("ascii")),
                (zmq.CURVE_PUBLICKEY, self.public.encode("ascii")),
                (zmq.CURVE_SECRETKEY, self.secret.encode("ascii")))


def load_curve(client_secret_file, server_public_file, *, client_what: str = "--client-key",
               server_what: str = "--server-key") -> CurveKeys:
    """The CurveKeys from a client's ``.key_secret`` file and the daemon's public key file (``server.key``, or
    its ``.key_secret``). KeyFileError (a ValueError) names the flag and the file when one cannot be used."""
    public, secret = read_key_pair(client_secret_file, client_what)
    return CurveKeys(public, secret, read_public_key(server_public_file, server_what))


def add_key_arguments(parser: argparse.ArgumentParser) -> None:
    """``--client-key FILE --server-key FILE``: the same two flags in every client tool."""
    parser.add_argument("--client-key", metavar="FILE", default=None,
                        help="this client's CURVE key pair (NAME.key_secret from `mrairc-rt keys`); with --server-key, "
                             "for a daemon with zmq.auth.enabled")
    parser.add_argument("--server-key", metavar="FILE", default=None,
                        help="the daemon's public key (server.key)")


def curve_from_args(args: argparse.Namespace) -> CurveKeys | None:
    """CurveKeys from ``--client-key``/``--server-key`` (None when neither is given); KeyFileError when only one
    is, or a file cannot be used."""
    c, s = getattr(args, "client_key", None), getattr(args, "server_key", None)
    if c is None and s is None:
        return None
    if c is None or s is None:
        raise KeyFileError(f"{'--server-key' if c else '--client-key'} is missing: CURVE needs both --client-key "
                           f"(your .key_secret) and --server-key (the daemon's server.key)")
    return load_curve(c, s)


# ---- mrairc-rt keys -------------------------------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("names", nargs="+", metavar="NAME", help="key pair names, e.g. server alice")
    parser.add_argument("--dir", default="keys", metavar="DIR", help="where the files go (made mode 0700)")
    parser.add_argument("--role", choices=tuple(ROLE_DIRS), default=None,
                        help="also copy each public key into DIR/operators/ or DIR/observers/")
    parser.add_argument("--force", action="store_true", help="replace existing key files")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def main(args: argparse.Namespace) -> int:
    d = Path(args.dir).expanduser()
    if len(set(args.names)) != len(args.names):
        raise ValueError("a NAME is given twice")
    made = []
    for name in args.names:
        pub, sec, key = write_key_pair(d, name, overwrite=args.force)
        entry = {"name": name, "public_file": str(pub), "secret_file": str(sec), "public_key": key}
        if args.role:
            for sub in ROLE_DIRS.values():  # both, so a daemon's operators_dir and observers_dir exist
                (d / sub).mkdir(mode=0o755, exist_ok=True)
            rd = d / ROLE_DIRS[args.role]
            dst = rd / pub.name
            if dst.exists() and not args.force:
                raise ValueError(f"{dst} exists; refusing to overwrite a key (pass --force to replace it)")
            shutil.copyfile(pub, dst)
            os.chmod(dst, 0o644)
            entry.update(role=args.role, role_file=str(dst))
        made.append(entry)
    if args.json:
        print(json.dumps({"dir": str(d), "keys": made}))
        return 0
    for e in made:
        print(f"{e['name']}: public {e['public_file']} (mode 0644), secret {e['secret_file']} (mode 0600)"
              + (f", {e['role']}: {e['role_file']}" if args.role else ""))
        print(f"    public key {e['public_key']}")
    print("The secret files stay with their owners: the daemon needs server.key_secret "
          "(zmq.auth.server_secret_file), a client its own NAME.key_secret (--client-key) and server.key "
          "(--server-key). Allow a client by putting its NAME.key in the daemon's zmq.auth.operators_dir or "
          "observers_dir (docs/protocol.md, \"Authentication\").", file=sys.stderr)
    return 0


def release_quietly(client) -> None:
    """A tool's last word to a daemon with authentication: give the control lease back (when its key holds it),
    so another operator need not wait for it to expire. Best effort, at most a second; nothing without CURVE."""
    if getattr(client, "curve", None) is None:
        return
    from mrairc_rt.clients.client import DaemonError  # noqa: PLC0415

    try:
        client.request("release", timeout=min(1.0, client.timeout))
    except DaemonError:
        pass

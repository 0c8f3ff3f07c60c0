"""``mrairc-rt probe``: is the daemon there and its loop running? One ``status`` request with a short timeout
(the container's HEALTHCHECK). Prints one JSON line ``{"healthy", "state", "mode", "endpoint", "error"}``.

The endpoint and the keys come from the daemon's config (``--config``, default ``default.yaml`` in the configs
directory, as the daemon's): a wildcard bind (``tcp://*:5555``, ``tcp://0.0.0.0:5555``) is probed on
127.0.0.1; with ``zmq.auth.enabled`` the probe uses the daemon's own key pair (``server_secret_file``, accepted
as an observer key while ``zmq.auth.server_key_is_observer`` is true) unless ``--client-key``/``--server-key``
are given.

Exit status: 0 the loop runs (state ``run``), 1 no reply, refused, or another state (``fault``, ``stopping``),
2 bad arguments or configuration.
"""

from __future__ import annotations

import argparse
import json
import re


def local_endpoint(bind: str) -> str:
    """The address to connect to for a bind endpoint: a wildcard host becomes 127.0.0.1."""
    m = re.match(r"^tcp://(\*|0\.0\.0\.0):(.+)$", bind)
    return f"tcp://127.0.0.1:{m.group(2)}" if m else bind


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from mrairc_rt.argtypes import _positive  # noqa: PLC0415
    from mrairc_rt.clients.keys import add_key_arguments  # noqa: PLC0415

    parser.add_argument("--config", metavar="FILE", default=None,
                        help="the daemon's config (its command endpoint and zmq.auth); default: default.yaml")
    parser.add_argument("--command-endpoint", metavar="URL", default=None,
                        help="probe this endpoint instead of the config's")
    parser.add_argument("--timeout", type=_positive("--timeout"), default=2.0, metavar="S", help="reply timeout, s")
    add_key_arguments(parser)


def main(args: argparse.Namespace) -> int:
    from mrairc_rt.clients.client import Client, DaemonError, check_endpoint  # noqa: PLC0415
    from mrairc_rt.clients.keys import CurveKeys, curve_from_args  # noqa: PLC0415
    from mrairc_rt.config import load_config  # noqa: PLC0415
    from mrairc_rt.protocol.keys import read_key_pair  # noqa: PLC0415

    cfg = load_config(args.config)
    ep = args.command_endpoint or local_endpoint(cfg.zmq.command_endpoint)
    check_endpoint(ep, "--command-endpoint" if args.command_endpoint else "zmq.command_endpoint of the config")
    curve = curve_from_args(args)
    a = cfg.zmq.auth
    if curve is None and a.enabled:
        pub, sec = read_key_pair(a.server_secret_file, "zmq.auth.server_secret_file")
        curve = CurveKeys(pub, sec, pub)
    out = {"healthy": False, "state": None, "mode": None, "endpoint": ep, "error": None}
    try:
        with Client(ep, args.timeout, curve=curve) as c:
            st = c.status()
        out.update(state=st.get("state"), mode=st.get("mode"), healthy=st.get("state") == "run")
        if not out["healthy"]:
            out["error"] = f"the loop is in state {st.get('state')}" + (
                f" ({st['fault'].get('reason')})" if isinstance(st.get("fault"), dict) else "")
    except DaemonError as e:
        out["error"] = str(e)
    print(json.dumps(out))
    return 0 if out["healthy"] else 1

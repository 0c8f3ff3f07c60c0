"""The Dockerfile, read (no Docker engine runs here): a non-root user, a HEALTHCHECK that probes the daemon, and a
default command that binds no non-loopback address without CURVE."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

from mrairc_rt.cli import build_parser
from mrairc_rt.config import load_config
from mrairc_rt.service.auth import setup_auth

ROOT = Path(__file__).resolve().parents[2]
TEXT = (ROOT / "Dockerfile").read_text()
# instructions, with continuation lines joined and comments dropped
LINES = [ln.strip() for ln in re.sub(r"\\\n\s*", " ", "\n".join(
    ln for ln in TEXT.splitlines() if not ln.lstrip().startswith("#"))).splitlines() if ln.strip()]


def _instr(name: str) -> list[str]:
    return [ln[len(name):].strip() for ln in LINES if ln.upper().startswith(name + " ")]


def _env() -> dict:
    env = {}
    for e in _instr("ENV"):
        for k, v in re.findall(r"(\w+)=(\S+)", e):
            env[k] = v
    return env


def test_runs_as_a_non_root_user():
    users = _instr("USER")
    assert users and users[-1] not in ("root", "0")
    assert any(f"useradd --system --uid {users[-1]}" in ln or f"--shell /usr/sbin/nologin {users[-1]}" in ln
               for ln in _instr("RUN"))


def test_healthcheck_probes_the_daemon_with_a_short_timeout():
    (hc,) = _instr("HEALTHCHECK")
    cmd = hc.split(" CMD ", 1)[1]
    argv = shlex.split(cmd.split("||")[0].replace('"$MRAIRC_CONFIG"', _env()["MRAIRC_CONFIG"]))
    assert argv[:2] == ["mrairc-rt", "probe"]
    a = build_parser().parse_args(argv[1:])  # the probe's flags exist
    assert a.timeout <= 5 and a.config == _env()["MRAIRC_CONFIG"]


def test_default_command_binds_nothing_unauthenticated_beyond_loopback():
    (cmd,) = _instr("CMD")
    assert "0.0.0.0" not in cmd and "*" not in cmd
    argv = shlex.split(cmd.replace('"$MRAIRC_CONFIG"', _env()["MRAIRC_CONFIG"]))
    assert argv[0] == "exec" and argv[1:3] == ["mrairc-rt", "daemon"]  # exec: SIGTERM reaches the daemon
    a = build_parser().parse_args(argv[2:])
    cfg = load_config(a.config)
    eps = {"command": a.command_endpoint or cfg.zmq.command_endpoint,
           "telemetry": a.telemetry_endpoint or cfg.zmq.telemetry_endpoint}
    s = setup_auth(cfg.zmq.auth, eps)  # raises for a non-loopback bind without CURVE
    assert not s.insecure and not s.warnings

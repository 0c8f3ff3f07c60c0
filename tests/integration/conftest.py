"""Start the real daemon as a subprocess (SIL, lockstep) on free loopback ports; never leave it behind."""

from __future__ import annotations

import json
import os
import selectors
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from mrairc_rt.clients.client import Client, TelemetrySubscriber
from mrairc_rt.clients.connection import free_tcp_port as free_port

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_CONFIG = ROOT / "configs" / "default.yaml"


@dataclass
class DaemonProc:
    proc: subprocess.Popen
    command_endpoint: str
    telemetry_endpoint: str
    stderr_path: Path
    ready: dict = field(default_factory=dict)
    clients: list = field(default_factory=list)
    curve: object = None  # an operator's CurveKeys, for shutting a daemon with authentication down

    def client(self, timeout: float = 3.0, curve=None) -> Client:
        c = Client(self.command_endpoint, timeout, curve=curve)
        self.clients.append(c)
        return c

    def subscriber(self, curve=None) -> TelemetrySubscriber:
        s = TelemetrySubscriber(self.telemetry_endpoint, curve=curve)
        self.clients.append(s)
        return s

    @property
    def stderr(self) -> str:
        return self.stderr_path.read_text(errors="replace")

    def read_rest_of_stdout(self, timeout: float = 15.0) -> list[str]:
        """Wait for exit; return the remaining stdout lines."""
        out, _ = self.proc.communicate(timeout=timeout)
        return [ln for ln in out.splitlines() if ln.strip()]

    def exit_line(self, lines: list[str]) -> dict:
        for ln in reversed(lines):
            try:
                d = json.loads(ln)
            except ValueError:
                continue
            if d.get("event") == "exit":
                return d
        raise AssertionError(f"no exit line in stdout {lines!r}; stderr:\n{self.stderr}")

    def stop(self) -> None:
        for c in self.clients:
            try:
                c.close()
            except Exception:  # noqa: BLE001, S110
                pass
        self.clients.clear()
        p = self.proc
        if p.poll() is None:
            try:
                with Client(self.command_endpoint, 2.0, curve=self.curve) as c:
                    c.shutdown()
                p.wait(10)
            except Exception:  # noqa: BLE001
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait(5)
        if p.stdout is not None:
            p.stdout.close()


def start_daemon(tmp_path: Path, *settings: str, config: Path = DEFAULT_CONFIG,
                 ready_timeout: float = 60.0, curve=None) -> DaemonProc:
    """``settings`` are ``--set KEY=VALUE`` overrides; ``curve``: an operator's CurveKeys (to stop it)."""
    cmd_ep = f"tcp://127.0.0.1:{free_port()}"
    tel_ep = f"tcp://127.0.0.1:{free_port()}"
    err = tmp_path / f"daemon-{time.monotonic_ns()}.stderr"
    argv = [sys.executable, "-m", "mrairc_rt.service.daemon", "--config", str(config), "--command-endpoint", cmd_ep,
            "--telemetry-endpoint", tel_ep]
    for s in settings:
        argv += ["--set", s]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    with open(err, "wb") as ferr:
        proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=ferr, text=True,
                                cwd=str(ROOT), env=env)
    d = DaemonProc(proc, cmd_ep, tel_ep, err, curve=curve)
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    t_end = time.monotonic() + ready_timeout
    try:
        while True:
            if proc.poll() is not None:
                raise RuntimeError(f"daemon exited with {proc.returncode} before ready:\n{d.stderr}")
            if time.monotonic() > t_end:
                raise RuntimeError(f"daemon not ready within {ready_timeout} s:\n{d.stderr}")
            if sel.select(0.2):
                line = proc.stdout.readline()
                if line.strip().startswith("{"):
                    msg = json.loads(line)
                    if msg.get("event") == "ready":
                        d.ready = msg
                        break
    except BaseException:
        sel.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        raise
    sel.close()
    return d


@pytest.fixture(scope="module")
def daemon(tmp_path_factory):
    """The shared daemon: SIL lockstep, default config, SCHED_FIFO asked for (tolerated if refused)."""
    d = start_daemon(tmp_path_factory.mktemp("daemon"))
    yield d
    d.stop()


@pytest.fixture
def make_daemon(tmp_path):
    """Factory for extra daemons with their own settings. They run SCHED_OTHER on CPU 0 so they don't
    fight the shared daemon (SCHED_FIFO on the last CPU) for its CPU."""
    started: list[DaemonProc] = []

    def make(*settings: str, **kw) -> DaemonProc:
        base = ("loop.sched_fifo_priority=0", "loop.cpu=0")
        d = start_daemon(tmp_path, *base, *settings, **kw)
        started.append(d)
        return d

    yield make
    for d in started:
        d.stop()


# ---- CURVE authentication ----------------------------------------------------------------------------------------
@dataclass
class Keys:
    """Key pairs made by `mrairc-rt keys`'s code in ``dir``: the daemon's, two operators, an observer, and a stranger
    whose public key is in no allow-list; each ``CurveKeys`` as a client would load it."""

    dir: Path
    alice: object
    bob: object
    olga: object
    mallory: object

    def file(self, name: str, secret: bool = True) -> str:
        for sub in ("", "operators", "observers", "strangers"):
            p = self.dir / sub / (name + (".key_secret" if secret else ".key"))
            if p.exists():
                return str(p)
        raise FileNotFoundError(name)

    def daemon_settings(self, lease_s: float = 30.0) -> tuple[str, ...]:
        return ("zmq.auth.enabled=true", f"zmq.auth.server_secret_file={self.dir / 'server.key_secret'}",
                f"zmq.auth.operators_dir={self.dir / 'operators'}", f"zmq.auth.observers_dir={self.dir / 'observers'}",
                f"zmq.auth.lease_s={lease_s}")


def make_keys(d: Path) -> Keys:
    from mrairc_rt.clients.keys import load_curve  # noqa: PLC0415
    from mrairc_rt.protocol.keys import write_key_pair  # noqa: PLC0415

    write_key_pair(d, "server")
    for sub, name in (("operators", "alice"), ("operators", "bob"), ("observers", "olga"), ("strangers", "mallory")):
        write_key_pair(d / sub, name)
    server = d / "server.key"  # the daemon reads only the NAME.key files of its role directories
    return Keys(d, *(load_curve(next(d.glob(f"*/{n}.key_secret")), server) for n in ("alice", "bob", "olga",
                                                                                     "mallory")))


@pytest.fixture(scope="module")
def keys(tmp_path_factory) -> Keys:
    return make_keys(tmp_path_factory.mktemp("keys"))


@pytest.fixture(scope="module")
def curve_daemon(tmp_path_factory, keys):
    """A daemon with CURVE on both sockets: alice and bob operators, olga observer, mallory unknown. SCHED_OTHER
    on CPU 0, like make_daemon's, so it does not fight the shared daemon."""
    d = start_daemon(tmp_path_factory.mktemp("curve-daemon"), "loop.sched_fifo_priority=0", "loop.cpu=0",
                     *keys.daemon_settings(), curve=keys.alice)
    yield d
    d.stop()

"""Work that costs milliseconds runs in a small helper *process*, fed over a ZeroMQ PAIR socket: the scan metrics
(Eqs. 21-22, ``control.metrics.scan_metrics``), and for the live ``identify`` command the session's planning
(its excitation table) and the fit of its recording. A job is ``[meta map, binary frames...]`` with
``meta["job"]`` naming it (``metrics`` by default); the reply is one map with the same ``job``.

The channel is private to the daemon: an ``ipc://`` socket in a directory only the daemon's user can enter
(``mkdtemp``, mode 0700), removed at close; nothing listens on the network. Every reply is validated
(``validate_reply``): a malformed one marks that scan's metrics failed and the loop runs on. If the helper is
unavailable, the daemon computes the metrics inline after the scan (costing some missed periods, flagged in
the event).
"""

from __future__ import annotations

import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile

import msgpack
import zmq

from mrairc_rt.service import rt

_WORKER_CODE = ("import sys; from mrairc_rt.service.metrics_helper import worker_main; "
                "sys.exit(worker_main(sys.argv[1], int(sys.argv[2])))")
#: the metrics a reply may carry, and their types
METRIC_KEYS = {"max_um": float, "rms_um": float, "k_star": int, "k_max": int, "k_star_at_bound": bool}
MAX_REPLY_BYTES = 4 * 1024 * 1024  # an identification's excitation table is the largest (~0.1 MB)
_UNPACK = dict(raw=False, max_str_len=65536, max_bin_len=MAX_REPLY_BYTES, max_array_len=100_000, max_map_len=256,
               max_ext_len=0)


def _set_pdeathsig() -> None:
    try:
        import ctypes  # noqa: PLC0415

        ctypes.CDLL(None).prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def compute(meta: dict, yd: bytes, y: bytes) -> dict:
    """The reply for one job (also the daemon's inline fallback): ``{"scan_id", "metrics"}`` or ``"error"``."""
    import numpy as np  # noqa: PLC0415

    from mrairc_rt.control.metrics import scan_metrics  # noqa: PLC0415

    out = {"scan_id": meta["scan_id"]}
    try:
        m = scan_metrics(np.frombuffer(yd, dtype=np.float64), np.frombuffer(y, dtype=np.float64), meta["ts_s"],
                         meta["freq_hz"], meta["periods"])
        out["metrics"] = m.as_dict()
    except Exception as e:  # noqa: BLE001
        out["error"] = f"{type(e).__name__}: {e}"
    return out


def _ident_prepare(meta: dict, frames: list) -> dict:
    from mrairc_rt.config import Config  # noqa: PLC0415
    from mrairc_rt.ident.identify import prepare_session, session_spec  # noqa: PLC0415

    cfg = Config.model_validate(meta["config"])
    prior = cfg.stage.model_for(meta["load_g"])
    s, notes = prepare_session(cfg, meta["load_g"], prior)
    return {"spec": session_spec(s, prior, notes)}


def _ident_fit(meta: dict, frames: list) -> dict:
    import numpy as np  # noqa: PLC0415

    from mrairc_rt.config import Config  # noqa: PLC0415
    from mrairc_rt.ident.identify import finish_recording  # noqa: PLC0415
    from mrairc_rt.ident.session import Recording  # noqa: PLC0415

    cfg = Config.model_validate(meta["config"])
    u, y, r = (np.frombuffer(f, dtype=np.float64).copy() for f in frames[:3])
    rec = Recording(u=u, y=y, r=r, **meta["recording"])
    return {"result": finish_recording(cfg, rec, meta["load_g"], meta.get("notes")).as_dict()}


#: the jobs the helper runs besides the metrics: meta -> reply fields (an exception becomes ``error``)
JOBS = {"ident_prepare": _ident_prepare, "ident_fit": _ident_fit}


def run_job(frames: list) -> dict:
    """One job's reply (the helper's loop; also the daemon's inline fallback for the metrics)."""
    meta = msgpack.unpackb(frames[0], raw=False)
    kind = meta.get("job", "metrics")
    if kind == "metrics":
        return compute(meta, frames[1], frames[2])
    out = {"job": kind, "id": meta.get("id")}
    try:
        out.update(JOBS[kind](meta, frames[1:]))
    except Exception as e:  # noqa: BLE001
        out["error"] = f"{type(e).__name__}: {e}"
    return out


def worker_main(endpoint: str, parent_pid: int) -> int:
    """Helper process: receives [meta, binary frames...], replies with one msgpack map."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _set_pdeathsig()
    ctx = zmq.Context()
    s = ctx.socket(zmq.PAIR)
    s.setsockopt(zmq.LINGER, 0)
    s.connect(endpoint)
    try:
        while True:
            if os.getppid() != parent_pid:
                return 0
            if not s.poll(500):
                continue
            frames = s.recv_multipart()
            if frames[0] == b"quit":
                return 0
            s.send(msgpack.packb(run_job(frames), default=_json_default))
    finally:
        s.close()
        ctx.term()


def _json_default(o):
    import numpy as np  # noqa: PLC0415

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"cannot pack {type(o).__name__}")


def decode_reply(raw: bytes) -> dict:
    """A reply from the helper, decoded within bounds: a map. Raises ValueError saying what is wrong."""
    if not isinstance(raw, bytes) or len(raw) > MAX_REPLY_BYTES:
        raise ValueError("helper reply too large or not bytes")
    try:
        d = msgpack.unpackb(raw, **_UNPACK)
    except Exception as e:  # noqa: BLE001 - any decoding error means a bad reply
        raise ValueError(f"helper reply is not msgpack ({type(e).__name__})") from None
    if not isinstance(d, dict):
        raise ValueError("helper reply is not a map")
    return d


def validate_reply(d: dict, pending: set) -> dict:
    """A metrics reply, checked: a pending ``scan_id`` and either ``metrics`` (the known keys, each of its type,
    finite) or an ``error`` string. Raises ValueError saying what is wrong."""
    if type(d.get("scan_id")) is not int or d["scan_id"] not in pending:
        raise ValueError("metrics reply has no pending scan_id")
    if "error" in d:
        if not isinstance(d["error"], str) or set(d) != {"scan_id", "error"}:
            raise ValueError("malformed metrics error reply")
        return d
    m = d.get("metrics")
    if set(d) != {"scan_id", "metrics"} or not isinstance(m, dict) or set(m) != set(METRIC_KEYS):
        raise ValueError("metrics reply lacks the metrics keys")
    for k, t in METRIC_KEYS.items():
        v = m[k]
        if type(v) is not t and not (t is float and type(v) is int):
            raise ValueError(f"metrics reply: {k} is not {t.__name__}")
        if t is float and not math.isfinite(v):
            raise ValueError(f"metrics reply: {k} is not finite")
    return d


class MetricsWorker:
    def __init__(self, ctx: zmq.Context) -> None:
        self.dir = tempfile.mkdtemp(prefix="mrairc-metrics-")  # mode 0700: only this user can enter
        self.endpoint = f"ipc://{self.dir}/metrics"
        self.sock = ctx.socket(zmq.PAIR)
        self.sock.setsockopt(zmq.LINGER, 0)
        self.sock.setsockopt(zmq.SNDHWM, 16)
        self.sock.setsockopt(zmq.RCVHWM, 16)
        self.sock.setsockopt(zmq.MAXMSGSIZE, MAX_REPLY_BYTES)
        self.sock.bind(self.endpoint)
        self.proc: subprocess.Popen | None = None
        self.error: str | None = None
        self.bad_replies = 0
        try:
            self.proc = subprocess.Popen([sys.executable, "-c", _WORKER_CODE, self.endpoint, str(os.getpid())],
                                         stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
        except OSError as e:
            self.error = str(e)

    def step(self) -> rt.RtStep:
        if self.proc is not None:
            return rt.RtStep("metrics_worker", True, f"pid {self.proc.pid}, {self.endpoint}")
        return rt.RtStep("metrics_worker", False, self.error or "",
                         f"metrics worker not started ({self.error}); scan metrics will be computed inline "
                         f"after each scan (a few missed periods)")

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def submit(self, meta: dict, *frames: bytes) -> bool:
        if not self.alive:
            return False
        try:
            self.sock.send_multipart([msgpack.packb(meta), *frames], flags=zmq.NOBLOCK)
            return True
        except zmq.Again:
            return False

    def poll(self) -> list[dict]:
        """Replies waiting, decoded (bounded; one that does not decode is counted and given as
        ``{"job": None, "error": ...}`` so that whoever waits can fail)."""
        out = []
        while self.sock.getsockopt(zmq.EVENTS) & zmq.POLLIN:
            raw = self.sock.recv(zmq.NOBLOCK)
            try:
                out.append(decode_reply(raw))
            except ValueError as e:
                self.bad_replies += 1
                out.append({"job": None, "error": f"bad reply from the helper: {e}"})
        return out

    def close(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            try:
                self.sock.send(b"quit", flags=zmq.NOBLOCK)
            except zmq.ZMQError:
                pass
            try:
                self.proc.wait(1.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(1.0)
        self.sock.close(0)
        shutil.rmtree(self.dir, ignore_errors=True)

"""``mrairc-rt bench loop``: the daemon's real loop under load, optionally against cyclictest.

The daemon is spawned as a subprocess (SIL, the given config). This process attaches a telemetry
subscriber and a REQ client sending ``status`` at ``--cmd-rate`` per second (100 by default), both off the
loop's CPU when there is another one. After a warm-up it resets the daemon's statistics, runs
``--seconds``, and takes the loop figures from the daemon's own histograms (``status``):

    ticks, missed, miss_rate, late_p50_us, late_p99_us, late_p999_us, late_max_us,
    compute_p50_us, compute_p99_us, stalls, longest_stall_ms

plus the command round trip (cmd_rtt_p50_ms, cmd_rtt_p99_ms, cmd_rtt_p999_ms, cmd_rtt_max_ms: send to reply,
time-stamped as soon as the reply is there, before any telemetry is decoded) and the same without the requests
that overlapped one of the daemon's stall episodes (``*_no_stall``, ``commands_overlapping_stalls``; the
episodes come from ``status {"stall_log": true}`` in the same CLOCK_MONOTONIC), and the subscriber's
received/gaps/missing.

Options: ``--record FILE`` runs ``mrairc-rt record --out FILE`` beside the subscriber for the whole run and
reads the file back (``clients.recorder``: lost samples counted by sequence number over the measured
window); ``--raw-out FILE`` writes every request's (send, reply) ns and the stall episodes; the client's own
scheduling is SCHED_OTHER unless ``--client-fifo PRIO`` or ``--client-slice-us US`` (a SCHED_OTHER client on a
busy CPU can wait up to a scheduler tick, 1/CONFIG_HZ, for each wake-up: that is the client's latency, not
the daemon's, and these options tell the two apart).

With CURVE: ``--set zmq.auth.enabled=true --set zmq.auth.server_secret_file=keys/server.key_secret --set
zmq.auth.operators_dir=keys/operators --client-key keys/alice.key_secret --server-key keys/server.key`` (an
operator key: the bench sends ``reset_stats`` and ``shutdown``); the subscriber, the request socket and the
recorder then all use CURVE, so the same run measures the loop with authentication on.

``--vs-cyclictest`` then (after the daemon has exited, never concurrently) runs
``cyclictest -m -p <prio> -a <cpu> -i <period_us> -D <seconds> -h <max_us> -q`` on the same CPU at the same
priority and period, parses its histogram the same way (1 us bins, numpy-style percentiles on the order
statistics), and prints ``{"loop": {...}, "cyclictest": {...}, "ratios": {...}}`` with the same keys in both
(cyclictest has no compute time: those are null; its missed periods are estimated from the latencies
larger than a period, as its absolute-timer loop skips them). Timing is measured here and never
asserted in tests.
"""

from __future__ import annotations

import argparse
import json
import re
import selectors
import shutil
import subprocess
import sys
import tempfile
import time

LOOP_KEYS = ("ticks", "missed", "miss_rate", "late_p50_us", "late_p99_us", "late_p999_us", "late_max_us",
             "compute_p50_us", "compute_p99_us", "stalls", "longest_stall_ms")
CYCLICTEST_MAX_US = 10000
STALL_US = 1000.0


def _pct(values, q):
    import numpy as np  # noqa: PLC0415

    return float(np.percentile(np.asarray(values, float), q)) if len(values) else None


# ---- the daemon under load -----------------------------------------------------------------------------
def run_loop_bench(seconds: float, config: str | None = None, settings: list[str] | None = None,
                   cmd_rate: float = 100.0, warmup_s: float = 2.0, log=None, record: str | None = None,
                   raw_out: str | None = None, client_slice_us: float = 0.0, client_fifo: int = 0,
                   curve=None, key_files: tuple[str, str] | None = None) -> dict:
    """``curve``: the clients' CurveKeys (``key_files``: the same as (client secret, server public) files, for the
    recorder)."""
    import zmq  # noqa: PLC0415

    from mrairc_rt import protocol as proto  # noqa: PLC0415
    from mrairc_rt.service import rt  # noqa: PLC0415

    log = log or (lambda m: None)
    from mrairc_rt.clients.connection import free_tcp_port  # noqa: PLC0415

    cmd_ep, tel_ep = f"tcp://127.0.0.1:{free_tcp_port()}", f"tcp://127.0.0.1:{free_tcp_port()}"
    argv = [sys.executable, "-m", "mrairc_rt.service.daemon", "--command-endpoint", cmd_ep, "--telemetry-endpoint", tel_ep]
    if config:
        argv += ["--config", config]
    for s in settings or []:
        argv += ["--set", s]
    errf = tempfile.TemporaryFile()
    proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=errf, text=True)
    recorder = None
    try:
        ready = _wait_ready(proc, errf, 90.0)
        cpu = ready.get("cpu")
        if cpu is not None:
            rt.confine_to_other_cpus(int(cpu))  # this process stays off the loop's CPU where possible
        log(f"daemon pid {ready['pid']} ready on CPU {cpu}; warnings: {ready.get('warnings') or 'none'}")
        if record:  # `mrairc-rt record` beside the subscriber (its own process; inherits the CPU mask)
            keys = ["--client-key", key_files[0], "--server-key", key_files[1]] if key_files else []
            recorder = subprocess.Popen([sys.executable, "-m", "mrairc_rt.clients.recorder", "--out", record, "--quiet",
                                         "--telemetry-endpoint", tel_ep, *keys], stdin=subprocess.DEVNULL,
                                        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            log(f"recorder pid {recorder.pid} -> {record}")
        ctx = zmq.Context()
        sub = ctx.socket(zmq.SUB)
        sub.setsockopt(zmq.RCVHWM, 200000)
        sub.setsockopt(zmq.LINGER, 0)
        sub.setsockopt(zmq.SUBSCRIBE, b"")
        curve_opts = curve.socket_options() if curve is not None else ()
        for opt, val in curve_opts:
            sub.setsockopt(opt, val)
        sub.connect(tel_ep)
        req = None

        def new_req():
            s = ctx.socket(zmq.REQ)
            s.setsockopt(zmq.LINGER, 0)
            for opt, val in curve_opts:
                s.setsockopt(opt, val)
            s.connect(cmd_ep)
            return s

        req = new_req()
        # the client's own scheduling (this process's threads, incl. its ZeroMQ I/O thread; not the daemon's)
        client_sched = "SCHED_OTHER"
        if client_fifo > 0:
            st_ = rt.fifo_threads(rt.thread_ids(), client_fifo, "bench client threads")
            client_sched = f"SCHED_FIFO {client_fifo}" if st_.ok else f"SCHED_OTHER (FIFO refused: {st_.detail})"
        elif client_slice_us > 0:
            st_ = rt.fair_slice(client_slice_us)
            client_sched = f"SCHED_OTHER, {client_slice_us:g} us slice" if st_.ok else \
                f"SCHED_OTHER (slice refused: {st_.detail})"
        log(f"client scheduling: {client_sched}")
        poller = zmq.Poller()
        poller.register(sub, zmq.POLLIN)
        poller.register(req, zmq.POLLIN)
        status_req = proto.encode_request("status")
        seqs = [proto.SeqTracker()]  # replaced by a fresh one when the measured window starts

        def drain_sub(count: bool) -> None:
            while sub.getsockopt(zmq.EVENTS) & zmq.POLLIN:
                frames = sub.recv_multipart(zmq.NOBLOCK)
                if frames[0] != proto.TOPIC_TEL:
                    continue
                if count:
                    seqs[0].block(proto.decode_message(frames[-1]))

        def request(payload: bytes, timeout_s: float = 2.0, stamps: list | None = None):
            """Send, wait for the reply; the subscriber is drained while waiting, but the reply is taken
            (and time-stamped) first when both are ready, so the RTT is not inflated by decoding telemetry."""
            nonlocal req
            ts = time.perf_counter_ns()
            req.send(payload)
            t_end = time.monotonic() + timeout_s
            while True:
                ev = dict(poller.poll(max(0, int((t_end - time.monotonic()) * 1000))))
                if req in ev:
                    raw = req.recv()
                    tr = time.perf_counter_ns()
                    if stamps is not None:
                        stamps.append((ts, tr))
                    return proto.decode_message(raw)
                if sub in ev:
                    drain_sub(True)
                if time.monotonic() >= t_end:
                    poller.unregister(req)
                    req.close(0)
                    req = new_req()
                    poller.register(req, zmq.POLLIN)
                    return None

        # warm-up: subscription in place, caches warm
        t_end = time.monotonic() + warmup_s
        while time.monotonic() < t_end:
            if sub.poll(100):
                drain_sub(False)
        if recorder is not None:  # the recorder must be receiving before the measured window starts
            import os  # noqa: PLC0415

            t_end = time.monotonic() + 60.0
            while os.path.getsize(record) <= 8 if os.path.exists(record) else True:
                if recorder.poll() is not None or time.monotonic() > t_end:
                    raise RuntimeError(f"the recorder did not start: {recorder.stderr.read()[-2000:]}")
                if sub.poll(100):
                    drain_sub(False)
        if request(proto.encode_request("reset_stats")) is None:
            raise RuntimeError("daemon did not answer reset_stats")
        st0 = request(status_req)
        if st0 is None:
            raise RuntimeError("daemon did not answer status")
        seq_start = int(st0["seq"])
        seqs[0] = proto.SeqTracker()  # count the subscriber's gaps from here on
        stamps: list[tuple[int, int]] = []
        timeouts = 0
        sent = 0
        period = 1.0 / cmd_rate if cmd_rate > 0 else None
        t0 = time.monotonic()
        t_stop = t0 + seconds
        t_next = t0
        while True:
            now = time.monotonic()
            if now >= t_stop:
                break
            if period is not None and now >= t_next:
                r = request(status_req, stamps=stamps)
                sent += 1
                if r is None:
                    timeouts += 1
                t_next += period
                if t_next < time.monotonic():  # fell behind: next slot from now, no burst
                    t_next = time.monotonic() + period
                continue
            wait = min(t_stop, t_next if period is not None else t_stop) - time.monotonic()
            ev = dict(poller.poll(max(0, int(wait * 1000))))
            if sub in ev:
                drain_sub(True)
        st = request(proto.encode_request("status", fresh=True, stall_log=True), 5.0)
        if st is None:
            raise RuntimeError("daemon did not answer the final status")
        seq_end = int(st["seq"])
        t = st["timing"]
        loop = {k: t[k] for k in LOOP_KEYS}
        # drain what is still in flight, then stop the daemon cleanly
        t_end = time.monotonic() + 0.3
        while time.monotonic() < t_end:
            if sub.poll(50):
                drain_sub(True)
        rec = None
        if recorder is not None:
            rec = _stop_recorder(recorder, record, seq_start, seq_end)
            recorder = None
        request(proto.encode_request("shutdown"))
        sub.close(0)
        req.close(0)
        ctx.term()
        try:
            out, _ = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.terminate()
            out, _ = proc.communicate(timeout=10)
        stall_eps = st.get("stall_log", {}).get("episodes", [])
        clients = rtt_stats(stamps, stall_eps)
        if raw_out:
            with open(raw_out, "w") as f:
                json.dump({"clock": "CLOCK_MONOTONIC ns", "requests": stamps, "stall_episodes": stall_eps,
                           "stall_log_dropped": st.get("stall_log", {}).get("dropped")}, f)
        clients.update({"commands_sent": sent, "command_timeouts": timeouts, "received": seqs[0].samples,
                        "gaps": seqs[0].gaps, "missing": seqs[0].missing})
        if rec is not None:
            clients["recorder"] = rec
        setup = {"seconds": seconds, "rate_hz": st["rate_hz"], "cpu": cpu, "cmd_rate_hz": cmd_rate,
                 "client_sched": client_sched,
                 "rt": {s["name"]: s["ok"] for s in st["rt"]}, "warnings": st["warnings"],
                 "daemon_exit_code": proc.returncode,
                 **{k: t.get(k) for k in ("compute_max_us", "spare_work_p99_us", "spare_work_max_us",
                                          "tel_flush_p50_us", "tel_flush_p99_us", "cmd_step_p50_us",
                                          "cmd_step_p99_us", "cmd_step_max_us", "overruns", "overruns_after_cmd",
                                          "missed_after_cmd", "cmd_ticks", "percentiles_age_ms")},
                 "sched_fifo_priority": _prio_from(st), "auth": st.get("auth", {}).get("mechanism")}
        return {"loop": loop, "clients": clients, "setup": setup}
    finally:
        if recorder is not None and recorder.poll() is None:
            recorder.kill()
            recorder.wait(5)
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        errf.close()


def rtt_stats(stamps: list, stall_episodes: list, margin_ns: int = 0) -> dict:
    """Command round trips from (send, receive) perf_counter_ns pairs: all of them, and without the requests
    whose interval overlaps one of the daemon's stall episodes ([start, end] in the same CLOCK_MONOTONIC
    ns, ``status {"stall_log": true}``), i.e. the machine's freezes separated from the command path."""
    rtts = [(b - a) * 1e-6 for a, b in stamps]
    eps = sorted((int(a) - margin_ns, int(b) + margin_ns) for a, b in stall_episodes)
    clean, hit = [], 0
    for (a, b), r in zip(stamps, rtts):
        if any(ea <= b and a <= eb for ea, eb in eps):
            hit += 1
        else:
            clean.append(r)
    return {"cmd_rtt_p50_ms": _pct(rtts, 50), "cmd_rtt_p99_ms": _pct(rtts, 99),
            "cmd_rtt_p999_ms": _pct(rtts, 99.9), "cmd_rtt_max_ms": max(rtts) if rtts else None,
            "cmd_rtt_p50_ms_no_stall": _pct(clean, 50), "cmd_rtt_p99_ms_no_stall": _pct(clean, 99),
            "cmd_rtt_max_ms_no_stall": max(clean) if clean else None,
            "commands_overlapping_stalls": hit, "stall_episodes": len(eps)}


def _stop_recorder(p: subprocess.Popen, path: str, seq_start: int, seq_end: int) -> dict:
    """SIGTERM the recorder (clean close), read its file back and count what it lost in [seq_start, seq_end)
    by sequence numbers."""
    import numpy as np  # noqa: PLC0415

    from mrairc_rt.clients.recorder import read_recording  # noqa: PLC0415

    p.terminate()
    try:
        out, err = p.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        p.kill()
        out, err = p.communicate(timeout=5)
    r = read_recording(path)
    info = r["info"]
    seq = r["seq"]
    inwin = seq[(seq >= seq_start) & (seq < seq_end)]
    uniq = np.unique(inwin)
    expected = seq_end - seq_start
    return {"file": path, "exit_code": p.returncode, "records": info["records"], "blocks": info["blocks"],
            "samples": info["samples"], "gaps": info["gaps"], "missing": info["missing"],
            "torn_tail": info["torn_tail"], "corrupt": info["corrupt"],
            "seq_first": int(seq[0]) if len(seq) else None, "seq_last": int(seq[-1]) if len(seq) else None,
            "window": [seq_start, seq_end], "window_expected": expected, "window_recorded": int(len(uniq)),
            "window_lost": int(expected - len(uniq)), "duplicates": int(len(inwin) - len(uniq)),
            "monotonic": bool(np.all(np.diff(seq) == 1)) if len(seq) > 1 else True}


def _prio_from(st: dict):
    for s in st.get("rt", []):
        if s["name"] == "sched_fifo" and s["ok"]:
            m = re.search(r"priority (\d+)", s["detail"])
            return int(m.group(1)) if m else None
    return None


def _wait_ready(proc: subprocess.Popen, errf, timeout: float) -> dict:
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    t_end = time.monotonic() + timeout
    try:
        while time.monotonic() < t_end:
            if proc.poll() is not None:
                break
            if sel.select(0.2):
                line = proc.stdout.readline()
                if line.startswith("{"):
                    d = json.loads(line)
                    if d.get("event") == "ready":
                        return d
    finally:
        sel.close()
    errf.seek(0)
    raise RuntimeError(f"daemon did not start: {errf.read().decode(errors='replace')[-2000:]}")


# ---- cyclictest ------------------------------------------------------------------------------------------------
def parse_cyclictest(text: str, interval_us: int) -> dict:
    """cyclictest -h output -> the LOOP_KEYS dict (compute_* are None)."""
    from mrairc_rt.service.rt import Histogram  # noqa: PLC0415

    bins: dict[int, int] = {}
    summ: dict[str, int] = {}
    for line in text.splitlines():
        m = re.match(r"^(\d+)\s+(\d+)", line)
        if m:
            bins[int(m.group(1))] = bins.get(int(m.group(1)), 0) + int(m.group(2))
            continue
        m = re.match(r"^#\s*(Total|Min Latencies|Avg Latencies|Max Latencies|Histogram Overflows):\s*(\d+)", line)
        if m:
            summ[m.group(1)] = int(m.group(2))
    if not bins and "Total" not in summ:
        raise ValueError("no histogram in cyclictest output")
    hmax = max(bins) + 1 if bins else CYCLICTEST_MAX_US
    h = Histogram(max_us=hmax, bin_us=1.0)
    for b, c in bins.items():
        h.bins[b] += c
    over = summ.get("Histogram Overflows", 0)
    h.bins[h.nbins] += over
    h.count = sum(bins.values()) + over
    mx = summ.get("Max Latencies", max((b for b, c in bins.items() if c), default=0))
    h.max_ns = mx * 1000
    ticks = summ.get("Total", h.count)
    missed = sum(c * (b // interval_us) for b, c in bins.items())
    if over:  # values unknown beyond the histogram: the max for one, the histogram edge for the others
        missed += mx // interval_us + (over - 1) * (hmax // interval_us)
    stalls = sum(c for b, c in bins.items() if b > STALL_US) + over
    ps = h.percentiles_ns((50, 99, 99.9))
    return {"ticks": ticks, "missed": missed, "miss_rate": missed / max(1, ticks + missed),
            "late_p50_us": ps[0] / 1000 if ps[0] is not None else None,
            "late_p99_us": ps[1] / 1000 if ps[1] is not None else None,
            "late_p999_us": ps[2] / 1000 if ps[2] is not None else None,
            "late_max_us": float(mx), "compute_p50_us": None, "compute_p99_us": None, "stalls": stalls,
            "longest_stall_ms": mx / 1000.0 if mx > STALL_US else 0.0}


def run_cyclictest(seconds: float, prio: int | None, cpu: int | None, interval_us: int,
                   exe: str | None = None) -> dict:
    exe = exe or shutil.which("cyclictest")
    if exe is None:
        return {"error": "cyclictest not found; install it with: apt-get install rt-tests"}
    argv = [exe, "-m", "-i", str(interval_us), "-D", str(max(1, int(round(seconds)))), "-h",
            str(CYCLICTEST_MAX_US), "-q"]
    if prio:
        argv[1:1] = ["-p", str(prio)]
    if cpu is not None:
        argv[1:1] = ["-a", str(cpu)]
    p = subprocess.run(argv, capture_output=True, text=True, timeout=seconds + 60)
    if p.returncode != 0:
        return {"error": f"cyclictest failed ({p.returncode}): {p.stderr.strip()[-500:]}", "argv": argv}
    d = parse_cyclictest(p.stdout, interval_us)
    d["_argv"] = " ".join(argv)
    return d


def ratios(loop: dict, ct: dict) -> dict:
    out = {}
    for k in LOOP_KEYS:
        a, b = loop.get(k), ct.get(k)
        out[k] = (a / b) if isinstance(a, (int, float)) and isinstance(b, (int, float)) and b else None
    return out


# ---- CLI ---------------------------------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seconds", type=float, default=10.0, help="measurement time (default 10; e.g. 60)")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--vs-cyclictest", action="store_true",
                        help="then run cyclictest on the same CPU/priority/period for the same time")
    parser.add_argument("--config", metavar="FILE", help="daemon config (default: configs/default.yaml)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="daemon config override")
    parser.add_argument("--cmd-rate", type=float, default=100.0, help="status commands per second (default 100)")
    parser.add_argument("--warmup-s", type=float, default=2.0)
    parser.add_argument("--cyclictest", metavar="PATH", default=None, help="cyclictest binary")
    parser.add_argument("--record", metavar="FILE", default=None,
                        help="also run `mrairc-rt record --out FILE` beside the subscriber for the whole run, then "
                             "read the file back and count lost samples by sequence number (clients.recorder)")
    parser.add_argument("--client-slice-us", type=float, default=0.0, metavar="US",
                        help="run this client's threads SCHED_OTHER with a short EEVDF slice (Linux >= 6.12), so "
                             "they are not kept waiting up to a scheduler tick on a busy CPU (default: off)")
    parser.add_argument("--client-fifo", type=int, default=0, metavar="PRIO",
                        help="run this client's threads SCHED_FIFO at PRIO (below the loop's; default: off)")
    parser.add_argument("--raw-out", metavar="FILE", default=None,
                        help="write every request's (send, reply) CLOCK_MONOTONIC ns and the daemon's stall "
                             "episodes as JSON")
    from mrairc_rt.clients.keys import add_key_arguments  # noqa: PLC0415

    add_key_arguments(parser)  # with --set zmq.auth.enabled=true ...: the same benchmark with CURVE


def main(args: argparse.Namespace) -> int:
    from mrairc_rt.clients.keys import curve_from_args  # noqa: PLC0415
    from mrairc_rt.config import load_config  # noqa: PLC0415
    from mrairc_rt.service.daemon import _parse_set  # noqa: PLC0415

    cfg = load_config(args.config, _parse_set(args.set))
    curve = curve_from_args(args)
    if cfg.zmq.auth.enabled and curve is None:
        raise ValueError("zmq.auth.enabled: the bench's clients need --client-key (an operator key) and --server-key")
    log = (lambda m: print(f"bench loop: {m}", file=sys.stderr)) if not args.json else (lambda m: None)
    res = run_loop_bench(args.seconds, args.config, args.set, args.cmd_rate, args.warmup_s, log, args.record, args.raw_out,
                         args.client_slice_us, args.client_fifo, curve,
                         (args.client_key, args.server_key) if curve is not None else None)
    if not args.vs_cyclictest:
        out = dict(res["loop"])
        out.update(res["clients"])
        out["setup"] = res["setup"]
    else:
        period_us = int(round(1e6 / cfg.loop.rate_hz))
        prio = res["setup"]["sched_fifo_priority"] or (cfg.loop.sched_fifo_priority or None)
        log(f"cyclictest on CPU {res['setup']['cpu']}, priority {prio}, {period_us} us, {args.seconds:g} s")
        ct = run_cyclictest(args.seconds, prio, res["setup"]["cpu"], period_us, args.cyclictest)
        out = {"loop": res["loop"], "cyclictest": {k: ct.get(k) for k in LOOP_KEYS} if "error" not in ct else ct,
               "ratios": ratios(res["loop"], ct) if "error" not in ct else None, "clients": res["clients"],
               "setup": dict(res["setup"], cyclictest_cmd=ct.get("_argv"))}
    if args.json:
        print(json.dumps(out))
    else:
        _print_table(out)
    return 0


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _print_table(out: dict) -> None:
    if "loop" in out:
        ct = out["cyclictest"]
        print(f"{'':18s} {'loop':>12s} {'cyclictest':>12s} {'ratio':>8s}")
        for k in LOOP_KEYS:
            print(f"{k:18s} {_fmt(out['loop'][k]):>12s} {_fmt(ct.get(k)):>12s} "
                  f"{_fmt((out['ratios'] or {}).get(k)):>8s}")
        extra = dict(out["clients"])
        rec = extra.pop("recorder", None)
        if rec is not None:
            extra["recorder_window_lost"] = rec["window_lost"]
    else:
        for k in LOOP_KEYS:
            print(f"{k:18s} {_fmt(out[k]):>12s}")
        extra = {k: out[k] for k in ("cmd_rtt_p50_ms", "cmd_rtt_p99_ms", "cmd_rtt_p99_ms_no_stall",
                                     "commands_overlapping_stalls", "received", "gaps")}
        if "recorder" in out:
            extra["recorder_window_lost"] = out["recorder"]["window_lost"]
    for k, v in extra.items():
        print(f"{k:18s} {_fmt(v):>12s}")


if __name__ == "__main__":
    _p = argparse.ArgumentParser(prog="mrairc-rt bench loop", description=__doc__.split("\n")[0])
    add_arguments(_p)
    sys.exit(main(_p.parse_args()))

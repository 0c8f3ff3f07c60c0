"""``mrairc-rt bench loop``: the daemon's real loop under load, optionally against cyclictest.

The daemon is spawned as a subprocess (SIL, the given config). This process attaches a telemetry
subscriber and a REQ client sending ``status`` at ``--cmd-rate`` per second (100 by default), both off the
loop's CPU when there is another one. After a warm-up it resets the daemon's statistics, runs
``--seconds``, and takes the loop figures from the daemon's own histograms (``status``):

    ticks, missed, miss_rate, late_p50_us, late_p99_us, late_p999_us, late_max_us,
    compute_p50_us, compute_p99_us, stalls, longest_stall_ms

plus the command round trip (cmd_rtt_p50_ms, cmd_rtt_p99_ms) and the subscriber's received/gaps.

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
import socket
import subprocess
import sys
import tempfile
import time

LOOP_KEYS = ("ticks", "missed", "miss_rate", "late_p50_us", "late_p99_us", "late_p999_us", "late_max_us",
             "compute_p50_us", "compute_p99_us", "stalls", "longest_stall_ms")
CYCLICTEST_MAX_US = 10000
STALL_US = 1000.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _pct(values, q):
    import numpy as np  # noqa: PLC0415

    return float(np.percentile(np.asarray(values, float), q)) if len(values) else None


# ---- the daemon under load -----------------------------------------------------------------------------
def run_loop_bench(seconds: float, config: str | None = None, settings: list[str] | None = None,
                   cmd_rate: float = 100.0, warmup_s: float = 2.0, log=None) -> dict:
    import zmq  # noqa: PLC0415

    from mrairc_rt import protocol as proto  # noqa: PLC0415
    from mrairc_rt import rt  # noqa: PLC0415

    log = log or (lambda m: None)
    cmd_ep, tel_ep = f"tcp://127.0.0.1:{_free_port()}", f"tcp://127.0.0.1:{_free_port()}"
    argv = [sys.executable, "-m", "mrairc_rt.daemon", "--command-endpoint", cmd_ep, "--telemetry-endpoint", tel_ep]
    if config:
        argv += ["--config", config]
    for s in settings or []:
        argv += ["--set", s]
    errf = tempfile.TemporaryFile()
    proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=errf, text=True)
    try:
        ready = _wait_ready(proc, errf, 90.0)
        cpu = ready.get("cpu")
        if cpu is not None:
            rt.confine_to_other_cpus(int(cpu))  # this process stays off the loop's CPU where possible
        log(f"daemon pid {ready['pid']} ready on CPU {cpu}; warnings: {ready.get('warnings') or 'none'}")
        ctx = zmq.Context()
        sub = ctx.socket(zmq.SUB)
        sub.setsockopt(zmq.RCVHWM, 200000)
        sub.setsockopt(zmq.LINGER, 0)
        sub.setsockopt(zmq.SUBSCRIBE, b"")
        sub.connect(tel_ep)
        req = None

        def new_req():
            s = ctx.socket(zmq.REQ)
            s.setsockopt(zmq.LINGER, 0)
            s.connect(cmd_ep)
            return s

        req = new_req()
        poller = zmq.Poller()
        poller.register(sub, zmq.POLLIN)
        poller.register(req, zmq.POLLIN)
        status_req = proto.encode_request("status")
        counters = {"received": 0, "blocks": 0, "gaps": 0, "missing": 0}
        next_seq = [None]

        def drain_sub(count: bool) -> None:
            while sub.getsockopt(zmq.EVENTS) & zmq.POLLIN:
                frames = sub.recv_multipart(zmq.NOBLOCK)
                if frames[0] != proto.TOPIC_TEL:
                    continue
                b = proto.decode_message(frames[-1])
                s0, s1 = proto.block_seq_range(b)
                if count:
                    if next_seq[0] is not None and s0 > next_seq[0]:
                        counters["gaps"] += 1
                        counters["missing"] += s0 - next_seq[0]
                    counters["received"] += s1 - s0
                    counters["blocks"] += 1
                next_seq[0] = s1

        def request(payload: bytes, timeout_s: float = 2.0):
            nonlocal req
            req.send(payload)
            t_end = time.monotonic() + timeout_s
            while True:
                ev = dict(poller.poll(max(0, int((t_end - time.monotonic()) * 1000))))
                if sub in ev:
                    drain_sub(True)
                if req in ev:
                    return proto.decode_message(req.recv())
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
        if request(proto.encode_request("reset_stats")) is None:
            raise RuntimeError("daemon did not answer reset_stats")
        rtts: list[float] = []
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
                ts = time.perf_counter()
                r = request(status_req)
                sent += 1
                if r is None:
                    timeouts += 1
                else:
                    rtts.append((time.perf_counter() - ts) * 1e3)
                t_next += period
                if t_next < time.monotonic():  # fell behind: next slot from now, no burst
                    t_next = time.monotonic() + period
                continue
            wait = min(t_stop, t_next if period is not None else t_stop) - time.monotonic()
            ev = dict(poller.poll(max(0, int(wait * 1000))))
            if sub in ev:
                drain_sub(True)
        st = request(status_req, 5.0)
        if st is None:
            raise RuntimeError("daemon did not answer the final status")
        t = st["timing"]
        loop = {k: t[k] for k in LOOP_KEYS}
        # drain what is still in flight, then stop the daemon cleanly
        t_end = time.monotonic() + 0.3
        while time.monotonic() < t_end:
            if sub.poll(50):
                drain_sub(True)
        request(proto.encode_request("shutdown"))
        sub.close(0)
        req.close(0)
        ctx.term()
        try:
            out, _ = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.terminate()
            out, _ = proc.communicate(timeout=10)
        clients = {"cmd_rtt_p50_ms": _pct(rtts, 50), "cmd_rtt_p99_ms": _pct(rtts, 99),
                   "cmd_rtt_max_ms": max(rtts) if rtts else None, "commands_sent": sent,
                   "command_timeouts": timeouts, "received": counters["received"], "gaps": counters["gaps"],
                   "missing": counters["missing"]}
        setup = {"seconds": seconds, "rate_hz": st["rate_hz"], "cpu": cpu, "cmd_rate_hz": cmd_rate,
                 "rt": {s["name"]: s["ok"] for s in st["rt"]}, "warnings": st["warnings"],
                 "daemon_exit_code": proc.returncode,
                 **{k: t.get(k) for k in ("compute_max_us", "spare_work_p99_us", "spare_work_max_us",
                                          "tel_flush_p50_us", "tel_flush_p99_us", "cmd_step_p50_us",
                                          "cmd_step_p99_us", "cmd_step_max_us", "overruns")},
                 "sched_fifo_priority": _prio_from(st)}
        return {"loop": loop, "clients": clients, "setup": setup}
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        errf.close()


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
    from mrairc_rt.rt import Histogram  # noqa: PLC0415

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


def main(args: argparse.Namespace) -> int:
    from mrairc_rt.config import load_config  # noqa: PLC0415
    from mrairc_rt.daemon import _parse_set  # noqa: PLC0415

    cfg = load_config(args.config, _parse_set(args.set))
    log = (lambda m: print(f"bench loop: {m}", file=sys.stderr)) if not args.json else (lambda m: None)
    res = run_loop_bench(args.seconds, args.config, args.set, args.cmd_rate, args.warmup_s, log)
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
        extra = out["clients"]
    else:
        for k in LOOP_KEYS:
            print(f"{k:18s} {_fmt(out[k]):>12s}")
        extra = {k: out[k] for k in ("cmd_rtt_p50_ms", "cmd_rtt_p99_ms", "received", "gaps")}
    for k, v in extra.items():
        print(f"{k:18s} {_fmt(v):>12s}")


if __name__ == "__main__":
    _p = argparse.ArgumentParser(prog="mrairc-rt bench loop", description=__doc__.split("\n")[0])
    add_arguments(_p)
    sys.exit(main(_p.parse_args()))

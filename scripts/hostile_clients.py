#!/usr/bin/env python3
"""Measure what a careless or hostile client costs the daemon (issue 11, defects 1, 3, 8, 10): starts a daemon
(SIL, lockstep, SCHED_OTHER), runs each scenario, prints one JSON object with the figures.

    scripts/hostile_clients.py [--daemon-module mrairc_rt.service.daemon] [--pythonpath DIR] [--frames 300000]

``--pythonpath``/``--daemon-module`` run another version of the daemon (e.g. an old checkout:
``--pythonpath /work/baseline --daemon-module mrairc_rt.daemon``), so that before and after are measured by the
same script in the same session. Figures: RSS (VmRSS of the daemon) around a slow-ramp command; the longest
stall and the missed periods while a many-frame request is refused, beside a quiet interval of the same length
measured just before; RSS growth with three subscribers that never read; what a 0-100 um scan reports.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import msgpack
import zmq

from mrairc_rt.clients.connection import free_tcp_port as free_port


def rss_kb(pid: int) -> int:
    with open(f"/proc/{pid}/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS:"))


class Req:
    def __init__(self, ctx, ep):
        self.ctx, self.ep, self.s = ctx, ep, None

    def __call__(self, cmd, timeout=10.0, **p):
        if self.s is None:
            self.s = self.ctx.socket(zmq.REQ)
            self.s.setsockopt(zmq.LINGER, 0)
            self.s.connect(self.ep)
        self.s.send(msgpack.packb({"cmd": cmd, **p}))
        if not self.s.poll(int(timeout * 1000)):
            self.s.close(0)
            self.s = None
            return None
        return msgpack.unpackb(self.s.recv(), strict_map_key=False)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--daemon-module", default="mrairc_rt.service.daemon")
    ap.add_argument("--pythonpath", default=None, help="PYTHONPATH for the daemon (another checkout)")
    ap.add_argument("--frames", type=int, default=300_000)
    ap.add_argument("--subscriber-seconds", type=float, default=10.0)
    ap.add_argument("--skip", action="append", default=[], choices=("slow_ramp", "many_frames", "slow_subscribers",
                                                                    "saturation"),
                    help="leave a scenario out (e.g. slow_ramp against an old daemon, whose memory it exhausts)")
    a = ap.parse_args(argv)
    cmd_ep, tel_ep = f"tcp://127.0.0.1:{free_port()}", f"tcp://127.0.0.1:{free_port()}"
    env = dict(os.environ)
    if a.pythonpath:
        env["PYTHONPATH"] = a.pythonpath
    proc = subprocess.Popen([sys.executable, "-m", a.daemon_module, "--command-endpoint", cmd_ep, "--telemetry-endpoint",
                             tel_ep, "--set", "loop.sched_fifo_priority=0", "--set", "controller.initial=irc"],
                            stdout=subprocess.PIPE, stderr=(err := tempfile.TemporaryFile("w+")), text=True, env=env,
                            cwd=a.pythonpath)  # -m puts the cwd first on sys.path: run from the other checkout
    out: dict = {"daemon": a.daemon_module, "pythonpath": a.pythonpath}
    ctx = zmq.Context()
    req = Req(ctx, cmd_ep)
    try:
        while '"ready"' not in (line := proc.stdout.readline()):
            if not line:  # EOF: the daemon did not start
                raise SystemExit(f"hostile_clients: the daemon exited with {proc.wait()}: {(err.seek(0), err.read())[1][-2000:]}")
        time.sleep(1.0)
        pid = proc.pid
        # defect 1: a slow ramp
        if "slow_ramp" not in a.skip:
            r0 = rss_kb(pid)
            rep = req("set_setpoint", y_um=90.0, ramp_um_s=1e-3)
            time.sleep(3.0)
            out["slow_ramp"] = {"reply_ok": rep and rep.get("ok"), "error": rep and rep.get("error"),
                                "rss_before_mb": r0 / 1024, "rss_after_3s_mb": rss_kb(pid) / 1024}
            req("stop")
            req("set_setpoint", y_um=10.0, ramp_um_s=500.0)
            time.sleep(1.0)
        if "many_frames" not in a.skip:
            # defect 3: a request of many frames, beside a quiet interval of the same length
            req("reset_stats")
            dealer = ctx.socket(zmq.DEALER)
            dealer.setsockopt(zmq.LINGER, 0)
            dealer.setsockopt(zmq.SNDHWM, 0)
            dealer.connect(cmd_ep)
            time.sleep(0.2)
            t0 = time.monotonic()
            dealer.send(b"", zmq.SNDMORE)
            for _ in range(a.frames - 1):
                dealer.send(b"x", zmq.SNDMORE)
            dealer.send(b"x")
            got = dealer.poll(120_000)
            dt = time.monotonic() - t0
            reply = msgpack.unpackb(dealer.recv_multipart()[-1]) if got else None
            st = req("status")["timing"]
            attack = {"longest_stall_ms": st["longest_stall_ms"], "missed": st["missed"], "stalls": st["stalls"],
                      "seconds": round(dt, 3), "reply": reply and reply.get("error")}
            req("reset_stats")
            time.sleep(max(dt, 1.0))
            st = req("status")["timing"]
            out["many_frames"] = {"attack": attack, "quiet": {"longest_stall_ms": st["longest_stall_ms"],
                                                              "missed": st["missed"], "stalls": st["stalls"],
                                                              "seconds": round(max(dt, 1.0), 3)}}
            dealer.close(0)
        if "slow_subscribers" not in a.skip:
            # defect 8: subscribers that never read
            r0 = rss_kb(pid)
            subs = []
            for _ in range(3):
                s = ctx.socket(zmq.SUB)
                s.setsockopt(zmq.RCVHWM, 1)
                s.setsockopt(zmq.RCVBUF, 4096)
                s.setsockopt(zmq.SUBSCRIBE, b"")
                s.connect(tel_ep)
                subs.append(s)
            time.sleep(a.subscriber_seconds)
            out["slow_subscribers"] = {"subscribers": 3, "seconds": a.subscriber_seconds,
                                       "rss_growth_mb": round((rss_kb(pid) - r0) / 1024, 2)}
            for s in subs:
                s.close(0)
        if "saturation" not in a.skip:
            # defect 10: a scan beyond the drive's reach
            rep = req("start_scan", freq_hz=5.0, amplitude_um=100.0, offset_um=50.0, periods=1.0, hold_s=0.0,
                      ramp_um_s=200.0)
            time.sleep(2.0)
            st = req("status")
            out["saturation"] = {"reply_ok": rep.get("ok"), "reply_warnings": rep.get("warnings"),
                                 "status_saturation": st.get("saturation"), "state": st["state"],
                                 "hal_dac_saturations": st["hal"].get("dac_saturations"),
                                 "last_scan_state": (st.get("last_scan") or {}).get("state")}
        req("shutdown")
        proc.wait(20)
    finally:
        if proc.poll() is None:
            proc.kill()
        ctx.destroy(0)
    print(json.dumps(out, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""`mrairc-rt ctl` against a fake connection (no sockets): argument parsing (flags before or after the subcommand),
what each subcommand sends, the tables and JSON it prints, and the exit status for each outcome."""

from __future__ import annotations

import io
import json

import pytest

from mrairc_rt.cli import build_parser as cli_parser
from mrairc_rt.clients import ctl
from mrairc_rt.clients.client import DaemonError, DaemonTimeout
from mrairc_rt.clients.connection import Connection

STATUS = {"ok": True, "cmd": "status", "state": "run", "mode": "hold", "fault": None, "controller": "mrairc",
          "law": "mmst", "adapting": True, "y_um": 10.0, "y_d_um": 10.0, "u_v": 14.5, "saturated": False,
          "kd": 1082.5, "kt": 296.25, "gamma_d": -8.4e9, "gamma_t": -1.2e9, "load_g": 0.0, "load_est_g": 0.0,
          "driver": "sil", "scan": None, "last_scan": None, "rate_hz": 10000.0,
          "hal": {"state": "active", "timing": "lockstep", "capabilities": ["settable_load"]},
          "timing": {"ticks": 990, "missed": 10, "miss_rate": 0.01, "late_p50_us": 3.0, "late_p99_us": 20.0,
                     "stalls": 1, "longest_stall_ms": 2.5},
          "commands": {"handled": 4, "errors": 1}, "telemetry": {"blocks_sent": 10}}


class FakeClient:
    """Records the commands; ``replies[cmd]`` is a reply map or an exception to raise."""

    def __init__(self, log: list, replies: dict) -> None:
        self.log, self.replies = log, replies

    def request(self, cmd: str, timeout=None, **params):
        params = {k: v for k, v in params.items() if v is not None}
        self.log.append((cmd, params))
        r = self.replies.get(cmd, {"ok": True, "cmd": cmd, **params})
        if isinstance(r, BaseException):
            raise r
        return r

    def status(self, histograms=False, timeout=None):
        return self.request("status")

    def __getattr__(self, name):  # set_load(load_g=...) -> request("set_load", load_g=...)
        return lambda **kw: self.request(name, **kw)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.log.append(("close", {}))


class FakeSub:
    def __init__(self, messages: list) -> None:
        self.messages = list(messages)
        self.unsubscribed = []
        self.sock = self
        self.closed = False

    def wait_connected(self, timeout=10.0):
        if self.messages and self.messages[0] == "no telemetry":
            raise TimeoutError(f"no telemetry from tcp://x:1 within {timeout:g} s")

    def setsockopt(self, opt, value):
        self.unsubscribed.append(value)

    def recv(self, timeout=1.0):
        if not self.messages:
            return None
        m = self.messages.pop(0)
        if isinstance(m, BaseException):
            raise m
        return m

    def close(self):
        self.closed = True

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class FakeConn(Connection):
    def __init__(self, replies=None, messages=()) -> None:
        super().__init__("tcp://127.0.0.1:1", "tcp://127.0.0.1:2", 1.0)
        self.log: list = []
        self.replies = {"status": STATUS, **(replies or {})}
        self.messages = list(messages)
        self.subs: list[FakeSub] = []

    def client(self, timeout=None):
        return FakeClient(self.log, self.replies)

    def subscriber(self, topics=(), **kw):
        s = FakeSub(self.messages)
        self.subs.append(s)
        return s


def parse(*argv):
    return ctl.build_parser().parse_args(list(argv))


def go(conn, *argv):
    out, err = io.StringIO(), io.StringIO()
    rc = ctl.run(parse(*argv), conn, out, err)
    return rc, out.getvalue(), err.getvalue()


def sent(conn):
    return [c for c in conn.log if c[0] != "close"]


# ---- parsing ---------------------------------------------------------------------------------------------------
def test_connection_flags_go_before_or_after_the_subcommand():
    before = parse("--command-endpoint", "tcp://10.0.0.1:7000", "--json", "--timeout", "0.5", "status")
    after = parse("status", "--command-endpoint", "tcp://10.0.0.1:7000", "--json", "--timeout", "0.5")
    for a in (before, after):
        assert (a.command_endpoint, a.json, a.timeout, a.ctl_cmd) == ("tcp://10.0.0.1:7000", True, 0.5, "status")
    d = parse("status")
    assert (d.command_endpoint, d.telemetry_endpoint, d.json, d.timeout) == (None, None, False, 2.0)


def test_ctl_is_a_subcommand_of_mrairc_rt():
    a = cli_parser().parse_args(["ctl", "load", "1000", "--json"])
    assert a.cmd == "ctl" and a.ctl_cmd == "load" and a.load_g == 1000.0 and a.json


@pytest.mark.parametrize("argv,flag", [(["load", "heavy"], "LOAD_G"), (["load", "-1"], "LOAD_G"),
                                       (["setpoint", "x"], "Y_UM"), (["scan", "--freq-hz", "0"], "--freq-hz"),
                                       (["gains", "--kd", "abc"], "--kd"), (["events", "--count", "1.5"], "--count"),
                                       (["adapt", "maybe"], "mode"), (["status", "--timeout", "0"], "--timeout"),
                                       (["--command-endpoint", "localhost:5555", "status"], "--command-endpoint"),
                                       (["status", "--client-key", "/nonexistent/key"], "--client-key"),
                                       ([], "SUBCOMMAND")])
def test_bad_arguments_are_usage_errors_naming_the_flag(capsys, argv, flag):
    with pytest.raises(SystemExit) as e:
        parse(*argv)
    assert e.value.code == ctl.EXIT_USAGE
    assert flag in capsys.readouterr().err


def test_every_subcommand_of_the_brief_is_there():
    names = [s[0] for s in ctl.SUBCOMMANDS]
    for n in ("status", "scan", "setpoint", "load", "gains", "adapt", "controller", "stop", "reset-fault",
              "shutdown", "config", "events"):
        assert n in names


def test_help_documents_the_exit_codes():
    text = ctl.build_parser().format_help()
    for code, word in ((0, "done"), (1, "aborted"), (2, "usage"), (3, "refused"), (4, "unreachable"),
                       (130, "interrupted")):
        assert any(ln.split()[:1] == [str(code)] and word in ln for ln in text.splitlines()), (code, word)


# ---- what is sent ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("argv,expected", [
    (["load", "1000"], ("set_load", {"load_g": 1000.0})),
    (["setpoint", "20", "--ramp-um-s", "100"], ("set_setpoint", {"y_um": 20.0, "ramp_um_s": 100.0})),
    (["setpoint", "20"], ("set_setpoint", {"y_um": 20.0})),
    (["controller", "irc"], ("set_controller", {"controller": "irc"})),
    (["adapt", "freeze"], ("adapt", {"mode": "freeze"})),
    (["gains", "--kd", "1000", "--gamma-t", "-1e9"], ("set_gains", {"kd": 1000.0, "gamma_t": -1e9})),
    (["stop"], ("stop", {})), (["reset-fault"], ("reset_fault", {})), (["reset-stats"], ("reset_stats", {})),
    (["shutdown"], ("shutdown", {})),
    (["scan", "--no-wait", "--freq-hz", "5", "--periods", "2"], ("start_scan", {"freq_hz": 5.0, "periods": 2.0})),
])
def test_each_subcommand_sends_its_command(argv, expected):
    conn = FakeConn({"start_scan": {"ok": True, "cmd": "start_scan", "scan_id": 1, "duration_s": 1.0}})
    rc, out, err = go(conn, *argv)
    assert rc == 0, err
    assert sent(conn) == [expected]
    assert ("close", {}) in conn.log  # the client is closed


def test_gains_without_flags_shows_them_from_status():
    conn = FakeConn()
    rc, out, _ = go(conn, "gains", "--json")
    assert rc == 0 and sent(conn) == [("status", {})]
    assert json.loads(out) == {k: STATUS[k] for k in ("controller", "kd", "kt", "gamma_d", "gamma_t", "adapting",
                                                       "law", "load_est_g")}


def test_status_flags_become_request_parameters():
    conn = FakeConn()
    go(conn, "status", "--fresh", "--stall-log")
    assert sent(conn) == [("status", {"fresh": True, "stall_log": True})]


# ---- output --------------------------------------------------------------------------------------------------------
def test_status_table_shows_the_operators_fields():
    rc, out, _ = go(FakeConn(), "status")
    rows = dict(ln.split(None, 1) if not ln.startswith(("last scan", "last interval")) else
                (ln[:9], ln[9:].strip()) for ln in out.splitlines())
    assert rows["state"] == "run (hold)"
    assert rows["gains"] == "kd 1082.5, kt 296.25, gamma_d -8.4e+09, gamma_t -1.2e+09"
    assert rows["ticks"] == "990, missed 10 (1 %)"
    assert "settable_load" in rows["driver"] and "lockstep" in rows["driver"]
    assert rows["commands"] == "4 handled, 1 refused"


def test_reply_table_is_aligned_and_json_is_the_reply():
    reply = {"ok": True, "cmd": "set_setpoint", "y_um": 20.0, "from_um": 9.996, "duration_s": 0.3143, "samples": 3143}
    rc, out, _ = go(FakeConn({"set_setpoint": reply}), "setpoint", "20")
    lines = out.splitlines()
    assert [ln.split()[0] for ln in lines] == ["y_um", "from_um", "duration_s", "samples"]
    col = len("duration_s") + 2  # the widest key, then two spaces
    assert all(ln[col - 2:col] == "  " and ln[col] != " " for ln in lines)
    assert lines[3][col:] == "3143" and lines[1][col:] == "9.996"
    rc, out, _ = go(FakeConn({"set_setpoint": reply}), "setpoint", "20", "--json")
    assert json.loads(out) == reply


def test_config_key_selects_a_section_or_a_value():
    cfg = {"ok": True, "cmd": "config", "config": {"loop": {"rate_hz": 10000.0, "faults": {"stuck_s": 0.02}},
                                                   "scan": {"freq_hz": 10.0}}}
    conn = FakeConn({"config": cfg})
    rc, out, _ = go(conn, "config", "loop")
    assert rc == 0 and [ln.split() for ln in out.splitlines()] == [["loop.rate_hz", "10000"],
                                                                    ["loop.faults.stuck_s", "0.02"]]
    rc, out, _ = go(conn, "config", "loop.rate_hz", "--json")
    assert rc == 0 and json.loads(out) == 10000.0
    rc, out, err = go(conn, "config", "loop.nope")
    assert rc == ctl.EXIT_USAGE and "'nope'" in err and "rate_hz" in err


# ---- exit codes --------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("exc,code", [(DaemonTimeout("no reply from tcp://x:1 within 1 s", "status"), 4),
                                      (TimeoutError("no telemetry"), 4), (DaemonError("refused", "stop"), 3),
                                      (ValueError("bad"), 2), (FileNotFoundError("cfg"), 2),
                                      (KeyboardInterrupt(), 130)])
def test_exit_code_mapping(exc, code):
    assert ctl.exit_code(exc) == code


def test_exit_code_mapping_lets_programming_errors_through():
    with pytest.raises(AttributeError):
        ctl.exit_code(AttributeError("bug"))


def test_refusal_is_exit_3_with_the_daemons_message_and_reply():
    reply = {"ok": False, "cmd": "set_load", "error": "set_load: load_g=2000.0 out of range: must be <= 1500 g"}
    conn = FakeConn({"set_load": DaemonError(reply["error"], "set_load", reply)})
    rc, out, err = go(conn, "load", "1500")
    assert rc == 3 and reply["error"] in err and "refused" in err and out == ""
    rc, out, err = go(conn, "load", "1500", "--json")
    assert rc == 3 and json.loads(out) == dict(reply, exit=3)


def test_no_reply_is_exit_4_and_says_where():
    conn = FakeConn({"status": DaemonTimeout("no reply from tcp://127.0.0.1:1 within 1 s", "status")})
    rc, out, err = go(conn, "status")
    assert rc == 4 and "tcp://127.0.0.1:1" in err and "unreachable" in err
    rc, out, err = go(conn, "status", "--json")
    assert rc == 4 and json.loads(out)["ok"] is False and json.loads(out)["exit"] == 4


def test_interrupted_wait_is_130():
    conn = FakeConn({"stop": KeyboardInterrupt()})
    assert go(conn, "stop")[0] == 130


def test_main_turns_connection_problems_into_usage_errors(capsys, tmp_path):
    key = tmp_path / "k.key"
    key.write_text("x")
    assert ctl.main(parse("status", "--client-key", str(key))) == 2  # without --server-key
    assert "--server-key" in capsys.readouterr().err
    assert ctl.main(parse("status", "--config", str(tmp_path / "missing.yaml"))) == 2


# ---- scan: waits for its event ------------------------------------------------------------------------------------
START = {"ok": True, "cmd": "start_scan", "scan_id": 7, "duration_s": 0.5, "samples": 5000,
         "params": {"freq_hz": 10.0, "amplitude_um": 2.0, "offset_um": 10.0, "periods": 3.0}}


def finished(sid, rms=0.0123, mx=0.0456):
    return ("evt", {"event": "scan_finished", "scan_id": sid, "metrics": {"max_um": mx, "rms_um": rms},
                    "params": START["params"], "controller_end": "mrairc", "load_g": 0.0})


def test_scan_waits_for_its_own_event_and_shows_max_rms():
    conn = FakeConn({"start_scan": START}, messages=[("tel", {}), finished(6), ("stats", {}), finished(7)])
    rc, out, err = go(conn, "scan", "--periods", "3")
    assert rc == 0, err
    assert "scan_finished #7: MAX 0.0456 um, RMS 0.0123 um" in out
    assert conn.subs[0].unsubscribed == [b"tel"] and conn.subs[0].closed
    assert sent(conn) == [("status", {}), ("start_scan", {"periods": 3.0})]


def test_scan_aborted_is_exit_1_and_json_has_reply_and_event():
    ab = ("evt", {"event": "scan_aborted", "scan_id": 7, "reason": "stop"})
    rc, out, _ = go(FakeConn({"start_scan": START}, messages=[ab]), "scan", "--json")
    d = json.loads(out)
    assert rc == 1 and d["finished"] is False and d["event"]["reason"] == "stop" and d["reply"]["scan_id"] == 7


def test_scan_without_telemetry_is_exit_4_before_starting():
    conn = FakeConn({"start_scan": START}, messages=["no telemetry"])
    rc, out, err = go(conn, "scan")
    assert rc == 4 and "--telemetry-endpoint" in err
    assert [c[0] for c in sent(conn)] == ["status"]  # nothing started


def test_scan_falls_back_on_status_when_the_event_was_lost(monkeypatch):
    t = iter(range(0, 10_000, 20))
    monkeypatch.setattr(ctl.time, "monotonic", lambda: float(next(t)))  # every wait runs out at once
    st = dict(STATUS, last_scan={"scan_id": 7, "state": "finished", "metrics": {"max_um": 0.05, "rms_um": 0.02}})
    conn = FakeConn({"start_scan": START})
    conn.replies["status"] = st
    rc, out, _ = go(conn, "scan")
    assert rc == 0 and "MAX 0.05 um, RMS 0.02 um" in out
    st["last_scan"] = {"scan_id": 6, "state": "finished"}
    rc, out, err = go(conn, "scan")
    assert rc == 4 and "scan #7" in err


# ---- events --------------------------------------------------------------------------------------------------------
def test_events_prints_one_line_per_event_until_count():
    msgs = [("tel", {}), finished(1), ("stats", {}), ("evt", {"event": "scan_aborted", "scan_id": 2, "reason": "stop"}),
            finished(3)]
    conn = FakeConn(messages=msgs)
    rc, out, err = go(conn, "events", "--count", "2")
    lines = out.splitlines()
    assert rc == 0 and len(lines) == 2
    assert lines[0].split("  ", 1)[1].startswith("scan_finished #1: MAX 0.0456 um, RMS 0.0123 um")
    assert lines[1].endswith("scan_aborted #2: stop")
    assert sent(conn) == [("status", {})]  # reachability first


def test_events_json_lines_and_the_daemons_exit_ends_the_tail():
    conn = FakeConn(messages=[("evt", {"event": "stopping", "reason": "shutdown"}),
                              ("evt", {"event": "exit", "reason": "shutdown"}), finished(9)])
    rc, out, _ = go(conn, "events", "--json", "--count", "5", "--seconds", "30")
    recs = [json.loads(ln) for ln in out.splitlines()]
    assert rc == 0 and [r["event"] for r in recs] == ["stopping", "exit"] and all("received_unix_s" in r for r in recs)


def test_events_fewer_than_count_within_seconds_is_exit_1(monkeypatch):
    t = iter(range(0, 10_000))
    monkeypatch.setattr(ctl.time, "monotonic", lambda: float(next(t)))
    rc, out, err = go(FakeConn(messages=[finished(1)]), "events", "--count", "3", "--seconds", "5")
    assert rc == 1 and "1 of 3" in err


def test_events_ctrl_c_ends_the_tail_with_0():
    rc, out, _ = go(FakeConn(messages=[finished(1), KeyboardInterrupt()]), "events")
    assert rc == 0 and len(out.splitlines()) == 1


def test_events_on_an_unreachable_daemon_is_exit_4_without_subscribing():
    conn = FakeConn({"status": DaemonTimeout("no reply from tcp://127.0.0.1:1 within 1 s", "status")})
    rc, _, err = go(conn, "events")
    assert rc == 4 and conn.subs == []


def test_events_end_with_4_when_the_daemon_falls_silent(monkeypatch):
    t = iter(range(0, 10_000))
    monkeypatch.setattr(ctl.time, "monotonic", lambda: float(next(t)))
    rc, out, err = go(FakeConn(messages=[finished(1)]), "events", "--idle-s", "5")
    assert rc == 4 and "for 5 s" in err and len(out.splitlines()) == 1

"""Command specs, validation and state rules. Validation is explicit (no pydantic): it runs inside the loop
thread between ticks, so it must be cheap and bounded. Every failure raises ``ProtocolError`` with a message
meant for the client; nothing here changes state."""

from __future__ import annotations

import math
from dataclasses import dataclass

from hal.inject import KINDS as INJECTION_KINDS
from hal.inject import MAX_DURATION_S as MAX_INJECTION_S
from mrairc_rt.control.trajectory import MAX_TRAJECTORY_S, hold_samples, scan_samples
from mrairc_rt.protocol.codec import ProtocolError, _tname

#: Default smooth-ramp rate for setpoint moves and the approach to a scan's start, um/s (peak velocity of a
#: raised-cosine profile). Overridable per command with ``ramp_um_s``.
DEFAULT_RAMP_UM_S = 50.0
MAX_RAMP_UM_S = 10000.0
#: Longest trajectory (approach ramp + hold + raster) a single command may ask for, seconds of loop time.
MAX_SCAN_S = MAX_TRAJECTORY_S
MAX_GAMMA_ABS = 1e15


# ---- parameter specs ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class P:
    """One parameter: kind is 'number', 'int', 'bool', 'choice' or 'str'."""

    kind: str
    required: bool = False
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False  # lo excluded
    choices: tuple = ()
    unit: str = ""


SPEC: dict[str, dict[str, P]] = {
    "status": {"histograms": P("bool"), "fresh": P("bool"), "stall_log": P("bool")},
    "set_controller": {"controller": P("choice", True, choices=("irc", "mrairc"))},
    "set_gains": {"kd": P("number", lo=0.0, lo_open=True), "kt": P("number", lo=0.0, lo_open=True),
                  "gamma_d": P("number", lo=-MAX_GAMMA_ABS, hi=MAX_GAMMA_ABS),
                  "gamma_t": P("number", lo=-MAX_GAMMA_ABS, hi=MAX_GAMMA_ABS)},
    "adapt": {"mode": P("choice", True, choices=("run", "freeze", "reset"))},
    "set_setpoint": {"y_um": P("number", True, unit="um"),
                     "ramp_um_s": P("number", lo=0.0, lo_open=True, hi=MAX_RAMP_UM_S, unit="um/s")},
    "start_scan": {"freq_hz": P("number", lo=0.0, lo_open=True, unit="Hz"),
                   "amplitude_um": P("number", lo=0.0, hi=100.0, unit="um"),
                   "offset_um": P("number", unit="um"),
                   "periods": P("number", lo=0.0, lo_open=True, hi=1e6),
                   "hold_s": P("number", lo=0.0, hi=60.0, unit="s"),
                   "ramp_um_s": P("number", lo=0.0, lo_open=True, hi=MAX_RAMP_UM_S, unit="um/s")},
    "stop": {},
    "set_load": {"load_g": P("number", True, lo=0.0, hi=1500.0, unit="g")},
    "reset_fault": {},
    "inject_fault": {"kind": P("choice", True, choices=INJECTION_KINDS),
                     "duration_s": P("number", True, lo=0.0, lo_open=True, hi=MAX_INJECTION_S, unit="s"),
                     "value": P("number")},
    "reset_stats": {},
    "config": {},
    "identify": {"load_g": P("number", lo=0.0, hi=1500.0, unit="g")},
    "lease": {},
    "release": {},
    "shutdown": {},
}

COMMANDS = tuple(SPEC)

# ---- roles (docs/protocol.md, "Authentication") ---------------------------------------------------------------
#: what an observer may send; an operator may send everything
OBSERVER_COMMANDS = frozenset({"status", "config"})
#: commands that change nothing in the loop: they neither need nor renew the control lease (``lease`` takes it
#: by itself); every other command needs it when authentication is on
LEASE_FREE = frozenset({"status", "config", "lease", "release"})


def check_role(cmd: str, role: str | None) -> None:
    """Raise ProtocolError when ``role`` ("observer", "operator"; None: authentication off) may not send ``cmd``."""
    if role == "observer" and cmd not in OBSERVER_COMMANDS:
        raise ProtocolError(f"{cmd}: not allowed for an observer key (observers may send "
                            f"{', '.join(sorted(OBSERVER_COMMANDS))}; {cmd} needs an operator key)")


@dataclass(frozen=True)
class Bounds:
    """Configuration-dependent limits for command validation (built once at start-up)."""

    ts_s: float = 1e-4
    y_min_um: float = 0.0  # reference range: sensor range intersected with the fault window
    y_max_um: float = 100.0
    freq_max_hz: float = 1000.0
    load_max_g: float = 1500.0
    driver: str = "sil"
    settable_load: bool = True  # the driver declares CAP_SETTABLE_LOAD
    scan_freq_hz: float = 10.0  # defaults (cfg.scan)
    scan_amplitude_um: float = 2.0
    scan_offset_um: float = 10.0
    scan_periods: float = 5.0
    scan_hold_s: float = 0.2
    ramp_um_s: float = DEFAULT_RAMP_UM_S
    max_scan_s: float = MAX_SCAN_S
    #: the static reach of the drive: the positions the stage can hold with the drive inside its range, for every
    #: load of the envelope (DC gain x drive range); a reference outside saturates the drive (a warning)
    reach_min_um: float = -math.inf
    reach_max_um: float = math.inf

    @classmethod
    def from_config(cls, cfg, settable_load: bool = True) -> "Bounds":
        """The limits of ``cfg``; ``settable_load``: whether the driver can change its load (its capability)."""
        from mrairc_rt.plant.family import MAX_LOAD_G  # noqa: PLC0415

        ch = cfg.hal.chain.spec()
        s = cfg.scan
        dc = [cfg.stage.model_for(g).dc_gain for g in cfg.controller.limits.safe_set.loads_g]
        return cls(ts_s=cfg.ts_s, y_min_um=max(ch.y_min_um, cfg.loop.y_fault_min_um),
                   y_max_um=min(ch.y_max_um, cfg.loop.y_fault_max_um),
                   freq_max_hz=min(1000.0, cfg.loop.rate_hz / 10.0), load_max_g=MAX_LOAD_G,
                   driver=cfg.hal.driver, settable_load=settable_load, scan_freq_hz=s.freq_hz,
                   scan_amplitude_um=s.amplitude_um, scan_offset_um=s.offset_um, scan_periods=s.periods,
                   scan_hold_s=s.hold_s, reach_min_um=max(g * ch.u_min_v for g in dc),
                   reach_max_um=min(g * ch.u_max_v for g in dc))

    def reach_warning(self, cmd: str, lo_um: float, hi_um: float) -> str | None:
        """A warning when [lo, hi] leaves the drive's static reach (the drive will saturate), else None."""
        if lo_um >= self.reach_min_um and hi_um <= self.reach_max_um:
            return None
        return (f"{cmd}: the reference spans [{lo_um:g}, {hi_um:g}] um but the drive holds the stage only within "
                f"[{self.reach_min_um:.4g}, {self.reach_max_um:.4g}] um (DC gain x drive range, every load of the "
                f"envelope): the drive will saturate there and the stage will not follow")


def _check_param(cmd: str, name: str, spec: P, v):
    k = spec.kind
    if k in ("number", "int"):
        t = type(v)
        if t is not int and t is not float:
            raise ProtocolError(f"{cmd}: '{name}' must be a number, got {_tname(v)} {v!r:.40}")
        if k == "int" and t is not int:
            raise ProtocolError(f"{cmd}: '{name}' must be an integer, got {v!r}")
        try:
            x = float(v)
        except OverflowError:
            raise ProtocolError(f"{cmd}: '{name}' is too large") from None
        if not math.isfinite(x):
            raise ProtocolError(f"{cmd}: '{name}' must be finite, got {v!r}")
        lo, hi = spec.lo, spec.hi
        if (lo is not None and (x <= lo if spec.lo_open else x < lo)) or (hi is not None and x > hi):
            raise ProtocolError(f"{cmd}: {name}={v!r} out of range: must be {_range(spec)}")
        return x if k == "number" else int(v)
    if k == "bool":
        if type(v) is not bool:
            raise ProtocolError(f"{cmd}: '{name}' must be true or false, got {_tname(v)}")
        return v
    if k == "choice":
        if not isinstance(v, str):
            raise ProtocolError(f"{cmd}: '{name}' must be a string, one of {list(spec.choices)}, "
                                f"got {_tname(v)}")
        if v not in spec.choices:
            raise ProtocolError(f"{cmd}: {name}={v!r:.40} is not one of {list(spec.choices)}")
        return v
    if k == "str":
        if not isinstance(v, str):
            raise ProtocolError(f"{cmd}: '{name}' must be a string, got {_tname(v)}")
        return v
    raise AssertionError(k)  # pragma: no cover


def _range(spec: P) -> str:
    u = f" {spec.unit}" if spec.unit else ""
    parts = []
    if spec.lo is not None:
        parts.append(f"{'>' if spec.lo_open else '>='} {spec.lo:g}{u}")
    if spec.hi is not None:
        parts.append(f"<= {spec.hi:g}{u}")
    return " and ".join(parts) or "finite"


def validate(cmd: str, params: dict, bounds: Bounds = Bounds()) -> dict:
    """Check a command's parameters; return them normalised (floats, defaults filled in).

    Raises ProtocolError for an unknown command, an unknown/missing parameter, a wrong type, an
    out-of-range value, or an inconsistent combination (e.g. a scan leaving the measurement range)."""
    spec = SPEC.get(cmd)
    if spec is None:
        raise ProtocolError(f"unknown command {cmd!r:.40}; known commands: {', '.join(COMMANDS)}")
    for name in params:
        if name not in spec:
            allowed = ", ".join(spec) if spec else "none"
            raise ProtocolError(f"{cmd}: unknown parameter {name!r:.40} (allowed: {allowed})")
    out = {}
    for name, p in spec.items():
        if name in params:
            out[name] = _check_param(cmd, name, p, params[name])
        elif p.required:
            raise ProtocolError(f"{cmd}: missing required parameter '{name}'")
    fn = _EXTRA.get(cmd)
    if fn is not None:
        fn(out, bounds)
    return out


def _v_set_gains(p: dict, b: Bounds) -> None:
    if not p:
        raise ProtocolError("set_gains: give at least one of kd, kt, gamma_d, gamma_t")


def _v_set_setpoint(p: dict, b: Bounds) -> None:
    y = p["y_um"]
    if not b.y_min_um <= y <= b.y_max_um:
        raise ProtocolError(f"set_setpoint: y_um={y:g} outside the allowed range "
                            f"[{b.y_min_um:g}, {b.y_max_um:g}] um")
    p.setdefault("ramp_um_s", b.ramp_um_s)


def _v_start_scan(p: dict, b: Bounds) -> None:
    p.setdefault("freq_hz", b.scan_freq_hz)
    p.setdefault("amplitude_um", b.scan_amplitude_um)
    p.setdefault("offset_um", b.scan_offset_um)
    p.setdefault("periods", b.scan_periods)
    p.setdefault("hold_s", b.scan_hold_s)
    p.setdefault("ramp_um_s", b.ramp_um_s)
    f = p["freq_hz"]
    if f > b.freq_max_hz:
        raise ProtocolError(f"start_scan: freq_hz={f:g} too high: must be <= {b.freq_max_hz:g} Hz "
                            f"(at least 10 samples per period)")
    lo = p["offset_um"] - 0.5 * p["amplitude_um"]
    hi = p["offset_um"] + 0.5 * p["amplitude_um"]
    if lo < b.y_min_um or hi > b.y_max_um:
        raise ProtocolError(f"start_scan: the scan spans [{lo:g}, {hi:g}] um, outside the allowed range "
                            f"[{b.y_min_um:g}, {b.y_max_um:g}] um")
    n_scan = scan_samples(p["periods"], f, b.ts_s)
    if n_scan < 1:
        raise ProtocolError(f"start_scan: periods={p['periods']:g} at {f:g} Hz is shorter than one sample")
    dur = (hold_samples(p["hold_s"], b.ts_s) + n_scan) * b.ts_s
    if dur > b.max_scan_s:
        raise ProtocolError(f"start_scan: hold + raster lasts {dur:g} s, more than the limit of "
                            f"{b.max_scan_s:g} s")


def _v_set_load(p: dict, b: Bounds) -> None:
    if not b.settable_load:
        raise ProtocolError(f"set_load: driver {b.driver!r} has no settable load (it does not declare the "
                            f"'settable_load' capability)")
    if p["load_g"] > b.load_max_g:
        raise ProtocolError(f"set_load: load_g={p['load_g']:g} out of range: must be in "
                            f"[0, {b.load_max_g:g}] g")


_EXTRA = {"set_gains": _v_set_gains, "set_setpoint": _v_set_setpoint, "start_scan": _v_start_scan,
          "set_load": _v_set_load}


# ---- state rules ----------------------------------------------------------------------------------------------
#: Commands accepted in each loop state ("run", "fault", "stopping").
ALLOWED = {
    "run": frozenset(COMMANDS) - {"reset_fault"},
    "fault": frozenset({"status", "reset_fault", "reset_stats", "stop", "shutdown", "set_controller",
                        "set_gains", "adapt", "set_load", "config", "lease", "release", "inject_fault"}),
    "stopping": frozenset({"status", "config", "lease", "release"}),
}


#: commands accepted while a live identification drives the loop (stop aborts it)
DURING_IDENTIFY = frozenset({"status", "config", "stop", "reset_stats", "shutdown", "lease", "release"})


def check_state(cmd: str, state: str, scan_active: bool = False, fault_reason: str | None = None,
                identifying: bool = False) -> None:
    """Raise ProtocolError when ``cmd`` is not allowed in the loop's current state."""
    allowed = ALLOWED.get(state, frozenset({"status"}))
    if cmd not in allowed:
        if state == "fault":
            raise ProtocolError(f"{cmd}: not allowed while the loop is in fault ({fault_reason}); "
                                f"the output is held at the safe value; send reset_fault first")
        if state == "stopping":
            raise ProtocolError(f"{cmd}: the daemon is shutting down")
        if cmd == "reset_fault":
            raise ProtocolError("reset_fault: the loop is not in fault")
        raise ProtocolError(f"{cmd}: not allowed in state {state}")
    if scan_active and cmd in ("start_scan", "set_setpoint", "identify"):
        raise ProtocolError(f"{cmd}: a scan is running; send stop first")
    if identifying and state == "run" and cmd not in DURING_IDENTIFY:
        raise ProtocolError(f"{cmd}: an identification is running; wait for it or send stop")



"""Command-line helpers shared by every subcommand: flag converters that name the flag in their error, and JSON
output that survives non-finite floats."""

from __future__ import annotations

import argparse
import json
import math


def _json(obj, indent: int | None = 2) -> str:
    def fix(x):
        if isinstance(x, float) and not math.isfinite(x):
            return None if math.isnan(x) else ("inf" if x > 0 else "-inf")
        if isinstance(x, dict):
            return {k: fix(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [fix(v) for v in x]
        return x
    return json.dumps(fix(obj), indent=indent)


class DefaultsHelpFormatter(argparse.HelpFormatter):
    """``argparse.ArgumentDefaultsHelpFormatter`` without the noise: "(default: X)" is added to an option's help
    unless its default is None/False/SUPPRESS (nothing to show) or the help already says "default"."""

    def _get_help_string(self, action):
        help_ = action.help or ""
        d = action.default
        if (d is None or d is False or d is argparse.SUPPRESS or d == [] or "default" in help_
                or not action.option_strings or isinstance(action, argparse._VersionAction)):
            return help_
        return (help_ + " " if help_ else "") + "(default: %(default)s)"


class RawDefaultsHelpFormatter(argparse.RawDescriptionHelpFormatter, DefaultsHelpFormatter):
    """DefaultsHelpFormatter that keeps the description's and epilog's own line breaks (a module docstring)."""


def _float(name, s) -> float:
    try:
        return float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{name} must be a number, got {s!r}") from None


def _number(name):
    """Any finite number; the error names the flag (``--gamma-d must be a number, got 'abc'``)."""
    def conv(s):
        v = _float(name, s)
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"{name} must be a finite number, got {s!r}")
        return v
    return conv


def _integer(name):
    def conv(s):
        try:
            return int(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {s!r}") from None
    return conv


def _positive(name):
    def conv(s):
        v = _float(name, s)
        if not (math.isfinite(v) and v > 0):
            raise argparse.ArgumentTypeError(f"{name} must be a finite number > 0, got {s!r}")
        return v
    return conv


def _nonneg(name):
    def conv(s):
        v = _float(name, s)
        if not (math.isfinite(v) and v >= 0):
            raise argparse.ArgumentTypeError(f"{name} must be a finite number >= 0, got {s!r}")
        return v
    return conv


def _endpoint(name):
    """A ZeroMQ endpoint a client can connect to (``mrairc_rt.clients.client.check_endpoint``), checked when the
    flag is parsed, so a malformed one is a usage error naming the flag, never a socket that hangs."""
    def conv(s):
        from mrairc_rt.clients.client import EndpointError, check_endpoint  # noqa: PLC0415

        try:
            return check_endpoint(s, name)
        except EndpointError as e:
            raise argparse.ArgumentTypeError(str(e)) from None
    return conv


def _load_step(s: str) -> tuple[float, float]:
    try:
        t, g = s.split(":")
        t, g = float(t), float(g)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--load-step takes T_S:LOAD_G, e.g. 0.6:1000; got {s!r}") from None
    from mrairc_rt.plant.family import MAX_LOAD_G  # noqa: PLC0415

    if not (math.isfinite(t) and math.isfinite(g) and t >= 0 and 0 <= g <= MAX_LOAD_G):
        raise argparse.ArgumentTypeError(f"--load-step takes T_S:LOAD_G with T_S >= 0 s and LOAD_G in "
                                         f"[0, {MAX_LOAD_G:g}] g; got {s!r}")
    return t, g


def _set_overrides(items: list[str]) -> dict:
    """``--set a.b.c=VALUE`` items as a nested override dict (VALUE parsed as YAML: numbers, booleans, lists)."""
    import yaml  # noqa: PLC0415

    out: dict = {}
    for it in items:
        key, sep, val = it.partition("=")
        if not sep or not key:
            raise ValueError(f"--set expects KEY=VALUE (e.g. hal.sil.noise_nm_rms=3), got {it!r}")
        d = out
        parts = key.split(".")
        for k in parts[:-1]:
            d = d.setdefault(k, {})
        d[parts[-1]] = yaml.safe_load(val)
    return out


def _floats(name):
    def conv(s):
        try:
            return [float(x) for x in s.split(",") if x.strip()]
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} takes comma-separated numbers, got {s!r}") from None
    return conv


def _band(s: str) -> tuple[float, float]:
    try:
        lo, hi = (float(x) for x in s.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--band takes LO:HI in Hz, e.g. 5:400; got {s!r}") from None
    if not 0 <= lo < hi:
        raise argparse.ArgumentTypeError(f"--band needs 0 <= LO < HI, got {s!r}")
    return lo, hi

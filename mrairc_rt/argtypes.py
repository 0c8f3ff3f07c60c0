"""Command-line helpers shared by every subcommand: flag converters that name the flag in their error, and JSON
output that survives non-finite floats."""

from __future__ import annotations

import argparse
import json
import math


def _json(obj) -> str:
    def fix(x):
        if isinstance(x, float) and not math.isfinite(x):
            return None if math.isnan(x) else ("inf" if x > 0 else "-inf")
        if isinstance(x, dict):
            return {k: fix(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [fix(v) for v in x]
        return x
    return json.dumps(fix(obj), indent=2)


def _positive(name):
    def conv(s):
        v = float(s)
        if not (math.isfinite(v) and v > 0):
            raise argparse.ArgumentTypeError(f"{name} must be a finite number > 0, got {s!r}")
        return v
    return conv


def _nonneg(name):
    def conv(s):
        v = float(s)
        if not (math.isfinite(v) and v >= 0):
            raise argparse.ArgumentTypeError(f"{name} must be a finite number >= 0, got {s!r}")
        return v
    return conv


def _load_step(s: str) -> tuple[float, float]:
    try:
        t, g = s.split(":")
        return float(t), float(g)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--load-step takes T_S:LOAD_G, e.g. 0.6:1000; got {s!r}") from None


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

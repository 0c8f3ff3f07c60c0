"""Adaptive laws found by name. Each law is a controller class (an ``AdaptiveIrc``: the ``Irc`` interface plus
run/freeze/reset) and a builder; a law with settings of its own names a ``controller.<section>`` and the
pydantic model that validates it (``mrairc_rt.config`` validates every registered section). Core code looks
a law up here and never branches on its name. Adding a law: its module, one line in ``LAWS``, a test.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mrairc_rt.control.discrete import DiscreteDesign
from mrairc_rt.control.irc import Limits
from mrairc_rt.control.laws import mit, mmst
from mrairc_rt.control.laws.base import AdaptiveIrc, MraircParams


@dataclass(frozen=True)
class LawContext:
    """What a law builder gets: the discrete design, the adaptation parameters, the limits (box + all-load
    stable set), the identified load family (load g -> second-order model) and the configs directory."""

    dd: DiscreteDesign
    params: MraircParams
    limits: Limits
    family: Callable[[float], Any]
    config_dir: Path | None = None


@dataclass(frozen=True)
class LawSpec:
    name: str
    build: Callable[..., AdaptiveIrc]  # build(ctx, settings, kd=None, kt=None)
    description: str = ""
    section: str | None = None  # controller.<section>: the law's own settings
    settings: type | None = None  # pydantic model of that section
    extra: Mapping[str, Any] = field(default_factory=dict)


LAWS: dict[str, LawSpec] = {s.name: s for s in (
    LawSpec("mmst", mmst.build, "multiple models, switching and tuning: load bank + gain schedule (default)",
            section="mmst", settings=mmst.MmstConfig),
    LawSpec("normalized", mit.build_normalized, "MIT rule, exact sensitivity, normalised steps, projection"),
    LawSpec("paper", mit.build_paper, "Eqs. 15-16 as printed"),
)}


def get(name: str) -> LawSpec:
    spec = LAWS.get(name)
    if spec is None:
        raise ValueError(f"unknown adaptive law {name!r}; known laws: {', '.join(LAWS)}")
    return spec


def build(name: str, ctx: LawContext, sections: Mapping[str, Any], kd: float | None = None,
          kt: float | None = None) -> AdaptiveIrc:
    """The controller of law ``name``; ``sections`` holds the validated law sections (``controller.<section>``)."""
    spec = get(name)
    return spec.build(ctx, sections.get(spec.section) if spec.section else None, kd=kd, kt=kt)

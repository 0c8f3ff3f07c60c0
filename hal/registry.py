"""Drivers found by name: each driver module registers a ``DriverSpec`` (its name, its configuration model
for the ``hal.<name>`` section, and a factory). Core code asks ``get(name)`` and never branches on a driver's
name; what a driver can do it declares itself (``HardwareInterface.capabilities``).

Built-in drivers are the modules in ``BUILTIN``; a driver shipped in another package registers through the
``mrairc_rt.hal_drivers`` entry-point group (the entry point names a module that calls ``register``).
Configure-time code (not RT path).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from pydantic import BaseModel

from hal.converters import ChainSpec

BUILTIN = ("hal.drivers.sil", "hal.drivers.dspace")
ENTRY_POINT_GROUP = "mrairc_rt.hal_drivers"


@dataclass(frozen=True)
class DriverContext:
    """What the loop and the wiring give a driver factory besides its own settings."""

    ts_s: float
    chain: ChainSpec = ChainSpec()
    safe_u_v: float = 0.0
    compute_delay_samples: int = 1
    #: every registered driver's validated settings, by driver name (a board may reuse another's section)
    sections: Mapping[str, BaseModel] = field(default_factory=dict)
    #: builds the emulated stage, for drivers that emulate one (SIL, emulated boards); None on real hardware
    make_plant: Callable[[], Any] | None = None


@dataclass(frozen=True)
class DriverSpec:
    name: str
    settings: type[BaseModel]
    factory: Callable[[BaseModel, DriverContext], Any]
    description: str = ""


_DRIVERS: dict[str, DriverSpec] = {}
_loaded = False


def register(spec: DriverSpec) -> DriverSpec:
    if spec.name in _DRIVERS and _DRIVERS[spec.name] is not spec:
        raise ValueError(f"driver {spec.name!r} registered twice")
    _DRIVERS[spec.name] = spec
    return spec


def _load() -> None:
    global _loaded
    if _loaded:
        return
    _loaded = True
    for mod in BUILTIN:
        importlib.import_module(mod)
    try:
        from importlib.metadata import entry_points  # noqa: PLC0415

        for ep in entry_points(group=ENTRY_POINT_GROUP):
            importlib.import_module(ep.value)
    except Exception:  # noqa: BLE001, S110 - a broken third-party driver must not hide the built-in ones
        pass


def drivers() -> dict[str, DriverSpec]:
    _load()
    return dict(_DRIVERS)


def get(name: str) -> DriverSpec:
    _load()
    spec = _DRIVERS.get(name)
    if spec is None:
        raise ValueError(f"unknown driver {name!r}; known drivers: {', '.join(sorted(_DRIVERS))}")
    return spec


def make(name: str, settings: BaseModel, ctx: DriverContext):
    """The driver instance (UNCONFIGURED) for ``name`` with its validated ``settings``."""
    return get(name).factory(settings, ctx)

"""The hardware interface every driver implements, with an explicit lifecycle (after ros2_control).

    UNCONFIGURED --configure()--> INACTIVE --activate()--> ACTIVE --deactivate()--> INACTIVE --close()--> CLOSED

``safe_state()`` is legal in INACTIVE and ACTIVE: it drives the output to the configured safe value at once.
Any other transition raises ``LifecycleError``. ``read()`` / ``write()`` are the per-tick cycle
(RT path) and are legal only while ACTIVE.

Capabilities: a driver declares what it can do beyond read/write in ``capabilities`` (a frozenset of the
``CAP_*`` names below), and the service asks for a capability by name, never by probing attributes or
branching on the driver's name. The optional methods (``set_load``, ``applied_drive_v``, ``true_load_g``,
``inject_fault``, ``arm_watchdog``/``disarm_watchdog``) raise ``CapabilityError`` unless the capability is
declared.

Axes: ``axes`` names the SISO channels a driver serves (``("y",)``: one axis). ``read``/``write`` act on the
first; a multi-axis driver adds ``read_axes(out)`` / ``write_axes(us)`` over all of them in one call, and
the cycle runs one controller per axis (see DEVELOPERS.md).

Units: ``read()`` returns the measured displacement in micrometres; ``write(u_v)`` takes the drive voltage at
the piezo (amplifier output) in volts. Drivers saturate ``u_v`` to their range and count saturations;
a non-finite ``u_v`` raises ``ValueError`` and nothing is sent.
"""

from __future__ import annotations

import enum


class LifecycleError(RuntimeError):
    pass


class CapabilityError(RuntimeError):
    """A driver was asked for something it does not declare in ``capabilities``."""


class WatchdogExpired(RuntimeError):
    """``read()`` after the output watchdog expired: no write came for longer than its timeout, so the output
    went to the safe value (and stays there until this has been raised: the report is the acknowledgement)."""

    #: how the loop names the fault (service/cycle.py reads it from any exception that has it)
    fault_cause = "watchdog"


#: the load of the (emulated) stage can be changed live: ``set_load(load_g)``
CAP_SETTABLE_LOAD = "settable_load"
#: the drive being applied over the present sample can be read back: ``applied_drive_v()``
CAP_APPLIED_DRIVE = "applied_drive"
#: the stage's actual load is known (an emulator): ``true_load_g()``
CAP_TRUE_LOAD = "true_load"
#: sensor/actuator faults can be injected (an emulator): ``inject_fault(kind, duration_s, value)``, the kinds in
#: ``injection_kinds`` (hal/inject.py)
CAP_FAULT_INJECTION = "fault_injection"
#: an output watchdog: ``arm_watchdog(timeout_ms)``; no write for that long and the output goes to the safe value,
#: reported by the next ``read()`` raising ``WatchdogExpired``
CAP_WATCHDOG = "watchdog"
CAPABILITIES = (CAP_SETTABLE_LOAD, CAP_APPLIED_DRIVE, CAP_TRUE_LOAD, CAP_FAULT_INJECTION, CAP_WATCHDOG)


class State(enum.Enum):
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    CLOSED = "closed"


_ALLOWED = {
    ("configure", State.UNCONFIGURED): State.INACTIVE,
    ("activate", State.INACTIVE): State.ACTIVE,
    ("deactivate", State.ACTIVE): State.INACTIVE,
    ("close", State.INACTIVE): State.CLOSED,
    ("close", State.UNCONFIGURED): State.CLOSED,
}


class HardwareInterface:
    """Base class: subclasses implement the ``_on_*`` hooks and ``read``/``write``."""

    #: True when ``write()`` advances the (emulated) plant by exactly one sample per call.
    lockstep: bool = False
    #: what the driver can do beyond read/write (``CAP_*``); set per instance when it depends on the board
    capabilities: frozenset[str] = frozenset()
    #: the SISO channels the driver serves; read()/write() are the first
    axes: tuple[str, ...] = ("y",)

    def __init__(self) -> None:
        self.state = State.UNCONFIGURED
        self.active = False  # mirrors state == ACTIVE; one attribute test on the RT path

    def _transition(self, what: str) -> None:
        nxt = _ALLOWED.get((what, self.state))
        if nxt is None:
            raise LifecycleError(f"{type(self).__name__}: cannot {what}() in state {self.state.value}")
        self.state = nxt
        self.active = nxt is State.ACTIVE

    def configure(self) -> None:
        if (("configure", self.state)) not in _ALLOWED:
            self._transition("configure")
        self._on_configure()
        self._transition("configure")

    def activate(self) -> None:
        if ("activate", self.state) not in _ALLOWED:
            self._transition("activate")
        self._on_activate()
        self._transition("activate")

    def deactivate(self) -> None:
        if ("deactivate", self.state) not in _ALLOWED:
            self._transition("deactivate")
        self._transition("deactivate")
        self._on_deactivate()

    def close(self) -> None:
        if self.state is State.CLOSED:
            return  # idempotent: closing twice is harmless
        if self.state is State.ACTIVE:
            raise LifecycleError(f"{type(self).__name__}: deactivate() before close()")
        self._transition("close")
        self._on_close()

    def safe_state(self) -> None:
        if self.state not in (State.INACTIVE, State.ACTIVE):
            raise LifecycleError(f"{type(self).__name__}: safe_state() needs a configured device, "
                                 f"state is {self.state.value}")
        self._on_safe_state()

    # hooks ------------------------------------------------------------------------------------------
    def _on_configure(self) -> None:  # pragma: no cover - trivial default
        pass

    def _on_activate(self) -> None:  # pragma: no cover
        pass

    def _on_deactivate(self) -> None:  # pragma: no cover
        pass

    def _on_close(self) -> None:  # pragma: no cover
        pass

    def _on_safe_state(self) -> None:  # pragma: no cover
        raise NotImplementedError

    # per tick (RT path) ------------------------------------------------------------------------------
    def read(self) -> float:
        raise NotImplementedError

    def write(self, u_v: float) -> None:
        raise NotImplementedError

    # optional, by capability --------------------------------------------------------------------------
    def _refuse(self, cap: str, what: str) -> CapabilityError:
        return CapabilityError(f"{what}: driver {type(self).__name__} does not have the '{cap}' capability "
                               f"(it has: {', '.join(sorted(self.capabilities)) or 'none'})")

    def set_load(self, load_g: float) -> None:
        """CAP_SETTABLE_LOAD: change the emulated stage's load live (between ticks)."""
        raise self._refuse(CAP_SETTABLE_LOAD, "set_load")

    def applied_drive_v(self) -> float:
        """CAP_APPLIED_DRIVE: the drive the actuator sees over the present sample, V."""
        raise self._refuse(CAP_APPLIED_DRIVE, "applied_drive_v")

    def true_load_g(self) -> float:
        """CAP_TRUE_LOAD: the stage's actual load, g."""
        raise self._refuse(CAP_TRUE_LOAD, "true_load_g")

    #: CAP_FAULT_INJECTION: the kinds this driver can inject (a subset of ``hal.inject.KINDS``)
    injection_kinds: tuple[str, ...] = ()

    def inject_fault(self, kind: str, duration_s: float, value: float | None = None) -> dict:
        """CAP_FAULT_INJECTION: inject a fault of ``kind`` from the next read/write on, for ``duration_s`` of plant
        time (between ticks; replaces an injection in progress). Returns what was injected (``hal.inject``)."""
        raise self._refuse(CAP_FAULT_INJECTION, "inject_fault")

    def arm_watchdog(self, timeout_ms: float) -> None:
        """CAP_WATCHDOG: arm the output watchdog (from now: no write for ``timeout_ms`` -> safe output)."""
        raise self._refuse(CAP_WATCHDOG, "arm_watchdog")

    def disarm_watchdog(self) -> None:
        """CAP_WATCHDOG: disarm it (a clean stop, after the safe state)."""
        raise self._refuse(CAP_WATCHDOG, "disarm_watchdog")

    # introspection --------------------------------------------------------------------------------------
    def info(self) -> dict:
        return {"driver": type(self).__name__, "state": self.state.value,
                "capabilities": sorted(self.capabilities)}

"""The hardware interface every driver implements, with an explicit lifecycle (after ros2_control).

    UNCONFIGURED --configure()--> INACTIVE --activate()--> ACTIVE --deactivate()--> INACTIVE --close()--> CLOSED

``safe_state()`` is legal in INACTIVE and ACTIVE: it drives the output to the configured safe value at once.
Any other transition raises ``LifecycleError``. ``read()`` / ``write()`` are the per-tick cycle
(RT path) and are legal only while ACTIVE.

Units: ``read()`` returns the measured displacement in micrometres; ``write(u_v)`` takes the drive voltage at
the piezo (amplifier output) in volts. Drivers saturate ``u_v`` to their range and count saturations;
a non-finite ``u_v`` raises ``ValueError`` and nothing is sent.
"""

from __future__ import annotations

import enum


class LifecycleError(RuntimeError):
    pass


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

    # introspection --------------------------------------------------------------------------------------
    def info(self) -> dict:
        return {"driver": type(self).__name__, "state": self.state.value}

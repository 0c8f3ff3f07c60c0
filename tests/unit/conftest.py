"""A loop without sockets: the daemon's cycle, player, faults, timing and command service on the SIL stage
(lockstep), ticked by hand."""

from __future__ import annotations

import pytest

from hal.base import CAP_SETTABLE_LOAD
from mrairc_rt import protocol as proto
from mrairc_rt.config import load_config
from mrairc_rt.service.commands import CommandService
from mrairc_rt.service.cycle import ControllerSlot, Cycle, Rows
from mrairc_rt.service.player import Player
from mrairc_rt.service.timing import TimingStats, run_steps
from mrairc_rt.wiring import build, build_controllers, build_hal, fault_monitor


class Loop:
    """The parts the daemon wires, minus the sockets; events land in ``events``."""

    def __init__(self, cfg) -> None:
        self.cfg = cfg
        self.events: list[dict] = []
        self.hal = build_hal(cfg)
        self.hal.configure()
        self.hal.activate()
        self.rows = Rows(cfg.zmq.telemetry_block)
        self.player = Player(self.events.append)
        self.cycle = Cycle(self.hal, ControllerSlot(build_controllers(cfg, build(cfg)), cfg.controller.initial),
                           self.player, fault_monitor(cfg), self.rows, safe_u_v=cfg.hal.safe_u_v,
                           ramp_to_safe_samples=round(cfg.loop.ramp_to_safe_s / cfg.ts_s), ts_s=cfg.ts_s,
                           emit=self.events.append)
        self.timing = TimingStats()
        self.bounds = proto.Bounds.from_config(cfg, CAP_SETTABLE_LOAD in self.hal.capabilities)
        self.commands = CommandService(self.cycle, self.timing, self.bounds, max_request_bytes=4096, cfg=cfg,
                                       static={"version": proto.PROTOCOL_VERSION, "driver": cfg.hal.driver})
        y = self.hal.read()
        self.cycle.start(y, self.hal.applied_drive_v())
        self.k = 0

    def ticks(self, n: int) -> None:
        for _ in range(n):
            self.cycle.tick(self.k * self.cfg.ts_s)
            self.k += 1
            if self.rows.full():
                self.rows.n = 0

    def call(self, cmd: str, **params) -> dict:
        """A command as the socket would pass it; a multi-step reply is run to its end; decoded."""
        r = self.commands.handle([proto.encode_request(cmd, **params)])
        if not isinstance(r, (dict, bytes)):
            r = run_steps(r)
        return proto.decode_message(r if isinstance(r, bytes) else proto.encode_reply(r))


def _make(**over) -> Loop:
    return Loop(load_config(overrides=over or None))


@pytest.fixture
def make_loop():
    return _make


@pytest.fixture(scope="module")
def make_loop_module():
    return _make

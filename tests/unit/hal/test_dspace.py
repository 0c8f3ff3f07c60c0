"""hal.drivers.dspace: the MicroLabBox-style driver stub on the emulated board (and a scripted board).

Expected codes and values are computed here from the chain's definition (16 bit, 0-10 V DAC, amplifier
gain 10, 10 um/V sensor), not taken from the code. Fast, socket-free.
"""

from __future__ import annotations

import math
import random

import pytest

from hal.base import CAP_SETTABLE_LOAD, CapabilityError, LifecycleError, State
from hal.converters import ChainSpec
from hal.drivers import dspace
from hal.drivers.sil import SilSettings
from hal.drivers.dspace import DSPACE_ENV, BoardTransport, BoardUnavailableError, DspaceDriver, EmulatedBoard
from hal.registry import DriverContext
from mrairc_rt.plant.family import LoadRule
from mrairc_rt.plant.models import EQ1
from mrairc_rt.wiring import sil_stage

TS = 1e-4
FULL = 65535
K_EQ1 = 1.198e6 / 1.673e6


def dac_code(u_v: float) -> int:
    """Independent: piezo volts -> amplifier input (/10) -> fraction of the 10 V range -> 16-bit code."""
    return round(u_v / 10.0 / 10.0 * FULL)


def _plant(models=None, rule=None):
    return sil_stage(TS, models={0.0: EQ1} if models is None else models, rule=rule).plant


def from_settings(settings: dict, chain=ChainSpec(), safe_u_v=0.0, models=None, rule=None, initial_u_v=0.0,
                  compute_delay_samples=1):
    """The registry's factory, as the wiring calls it (the emulated board's stage from ``make_plant``)."""
    sections = {"sil": SilSettings(initial_u_v=initial_u_v)}
    ctx = DriverContext(ts_s=TS, chain=chain, safe_u_v=safe_u_v, compute_delay_samples=compute_delay_samples,
                        sections=sections, make_plant=lambda: _plant(models, rule))
    return dspace.build(dspace.DspaceSettings.model_validate(settings), ctx)


def make(board="emulated", chain=ChainSpec(), safe_u_v=0.0, activate=True, **sil):
    d = from_settings({"board": board, "dac_channel": 3, "adc_channel": 5}, chain=chain, safe_u_v=safe_u_v, **sil)
    if activate:
        d.configure()
        d.activate()
    return d


class ScriptedBoard(BoardTransport):
    """A board returning ADC codes from a list, recording DAC codes."""

    name = "scripted"

    def __init__(self, adc_codes):
        self.adc_codes = list(adc_codes)
        self.dac = []
        self.opened = self.closed = False

    def open(self):
        self.opened = True

    def close(self):
        self.closed = True

    def write_dac_code(self, channel, code):
        self.dac.append((channel, code))

    def read_adc_code(self, channel):
        return self.adc_codes.pop(0)


# ---- DAC side --------------------------------------------------------------------------------------------------

def test_codes_written_match_the_chain():
    d = make()
    rng = random.Random(1)
    us = [0.0, 100.0, 50.0, 33.3333, 1e-3, 99.9991] + [rng.uniform(0, 100) for _ in range(200)]
    for u in us:
        d.write(u)
        assert d.board.last_dac_code == dac_code(u), u
        assert d.last_dac_code == dac_code(u)
    assert d.board.dac_writes == len(us)
    assert d.chain.dac_saturations == 0


def test_out_of_range_drive_is_clamped_and_counted():
    d = make()
    d.write(150.0)
    assert d.board.last_dac_code == FULL and d.chain.dac_saturations == 1
    d.write(-3.0)
    assert d.board.last_dac_code == 0 and d.chain.dac_saturations == 2
    d.write(100.0)  # the rail itself is not a saturation
    assert d.board.last_dac_code == FULL and d.chain.dac_saturations == 2
    assert d.info()["dac_saturations"] == 2


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_nonfinite_drive_raises_and_sends_nothing(bad):
    d = make()
    d.write(20.0)
    n, last, periods = d.board.dac_writes, d.board.last_dac_code, d.board.sil.periods_advanced
    with pytest.raises(ValueError):
        d.write(bad)
    assert (d.board.dac_writes, d.board.last_dac_code, d.board.sil.periods_advanced) == (n, last, periods)
    b = ScriptedBoard([])
    drv = DspaceDriver(b)
    drv.configure()
    drv.activate()
    with pytest.raises(ValueError):
        drv.write(bad)
    assert b.dac == []


# ---- ADC side ------------------------------------------------------------------------------------------------

def test_adc_codes_to_um_and_rail_saturations():
    b = ScriptedBoard([12345, FULL, 0, 1, FULL - 1, 70000, -1, 3.5])
    d = DspaceDriver(b, adc_channel=2)
    d.configure()
    d.activate()
    assert d.read() == pytest.approx(12345 * 100.0 / FULL, abs=1e-12)
    assert d.chain.adc_saturations == 0
    assert d.read() == pytest.approx(100.0) and d.chain.adc_saturations == 1  # full scale: clipping
    assert d.read() == 0.0 and d.chain.adc_saturations == 2
    d.read(), d.read()
    assert d.chain.adc_saturations == 2  # one LSB off either rail is not
    with pytest.raises(ValueError):
        d.read()  # 70000: no 16-bit ADC produces that
    with pytest.raises(ValueError):
        d.read()  # -1
    with pytest.raises(TypeError):
        d.read()  # 3.5 is not a code
    assert d.chain.adc_saturations == 2


def test_adc_full_scale_on_emulated_board():
    # a 0-50 um sensor range: 100 V drives the stage to ~71.6 um, beyond it
    d = make(chain=ChainSpec(sensor_um_per_v=5.0), initial_u_v=100.0)
    assert d.read() == pytest.approx(50.0)
    assert d.chain.adc_saturations == 1


def test_closed_loop_constant_drive_reaches_dc_gain():
    d = make()
    u = 40.0
    for _ in range(4000):  # 0.4 s: the 205 Hz mode (tau ~ 18 ms) has died out
        y = d.read()
        d.write(u)
    u_q = dac_code(u) * 100.0 / FULL  # what the DAC really puts out
    lsb_y = 100.0 / FULL
    assert abs(y - K_EQ1 * u_q) <= lsb_y / 2 + 1e-9
    assert d.board.sil.periods_advanced == 4000  # lockstep: one sample per write


def test_closed_loop_integral_control_tracks_within_quantisation():
    d = make()
    r, ki, u = 30.0, 0.005, 0.0  # crossover ~6 Hz, well below the 205 Hz mode
    err = []
    for k in range(6000):
        y = d.read()
        u += ki * (r - y)
        d.write(u)
        if k >= 5000:
            err.append(r - y)
    lsb_y = 100.0 / FULL
    dac_lsb_y = K_EQ1 * 100.0 / FULL  # one DAC code, at DC
    # the loop ends in a limit cycle between neighbouring DAC codes; each code step rings the lightly damped
    # mode (overshoot < 100 %), and the ADC adds half an LSB
    assert max(abs(e) for e in err) < 2 * 2 * dac_lsb_y + 2 * lsb_y
    assert abs(sum(err) / len(err)) < lsb_y  # integral action: no mean error
    assert d.chain.dac_saturations == 0


def test_compute_delay_seen_through_the_driver():
    d = make(compute_delay_samples=1)
    ys = []
    for _ in range(4):
        ys.append(d.read())
        d.write(10.0)
    assert ys[:2] == [0.0, 0.0] and ys[2] > 0.0


# ---- safe state, load, lifecycle -------------------------------------------------------------------------------

def test_safe_state_writes_safe_code_at_once():
    d = make(safe_u_v=20.0, activate=False)
    d.configure()
    d.safe_state()  # inactive: legal
    assert d.board.last_dac_code == dac_code(20.0)
    assert d.board.sil.u_applied_v == pytest.approx(dac_code(20.0) * 100.0 / FULL, abs=1e-12)
    d.activate()
    d.write(70.0)
    d.write(70.0)
    p = d.board.sil.periods_advanced
    d.safe_state()
    assert d.board.last_dac_code == dac_code(20.0)
    assert d.board.sil.u_applied_v == pytest.approx(dac_code(20.0) * 100.0 / FULL, abs=1e-12)
    assert d.board.sil.periods_advanced == p  # out of cycle: no plant sample


def test_safe_value_outside_range_rejected():
    with pytest.raises(ValueError):
        make(safe_u_v=120.0, activate=False)


def test_set_load_passthrough_on_emulated_board():
    d = make(rule=LoadRule())
    for _ in range(20):
        d.write(30.0)
    x = (d.board.sil.plant.x1, d.board.sil.plant.x2)
    d.set_load(400.0)
    assert d.board.sil.load_g == 400.0
    assert d.board.sil.plant.model == LoadRule().model(400.0)
    assert (d.board.sil.plant.x1, d.board.sil.plant.x2) == x


def test_set_load_absent_on_real_board():
    d = make(board="microlabbox", activate=False)
    assert CAP_SETTABLE_LOAD not in d.capabilities
    assert CAP_SETTABLE_LOAD in make(activate=False).capabilities
    with pytest.raises(CapabilityError, match="settable_load"):
        d.set_load(100.0)


def test_lifecycle_on_emulated_board():
    d = make(activate=False)
    for bad in (d.read, lambda: d.write(1.0), d.activate, d.safe_state, d.deactivate):
        with pytest.raises(LifecycleError):
            bad()
    d.configure()
    with pytest.raises(LifecycleError):
        d.read()
    with pytest.raises(LifecycleError):
        d.configure()
    d.activate()
    with pytest.raises(LifecycleError):
        d.activate()
    with pytest.raises(LifecycleError):
        d.close()
    d.read()
    d.write(5.0)
    d.deactivate()
    assert not d.board.sil.active  # the board's I/O stopped with the driver
    with pytest.raises(LifecycleError):
        d.write(5.0)
    d.close()
    d.close()  # idempotent
    assert d.state is State.CLOSED and d.board.sil.state is State.CLOSED
    with pytest.raises(LifecycleError):
        d.safe_state()


def test_info_reports_channels_and_counts():
    d = make()
    d.write(200.0)
    i = d.info()
    assert i["driver"] == "DspaceDriver" and i["state"] == "active" and i["board"] == "emulated"
    assert i["channels"] == {"dac": 3, "adc": 5}
    assert i["dac_saturations"] == 1 and i["adc_saturations"] == 0
    assert i["lockstep"] is True


def test_emulated_board_rejects_unwired_channels():
    b = EmulatedBoard(ChainSpec(), dac_channel=1, adc_channel=1, ts_s=TS, plant=_plant())
    b.open()
    b.start()
    with pytest.raises(ValueError):
        b.write_dac_code(2, 0)
    with pytest.raises(ValueError):
        b.read_adc_code(2)
    with pytest.raises(ValueError):
        b.write_dac_code(1, FULL + 1)
    assert b.dac_writes == 0
    b.stop()
    b.close()


@pytest.mark.parametrize("settings", [{"board": "emulated", "dac_channel": 0}, {"board": "emulated",
                                      "adc_channel": 25}, {"board": "nope"}, {"board": "emulated", "x": 1}])
def test_bad_settings_rejected(settings):
    with pytest.raises(ValueError):
        from_settings(settings)


# ---- the real board -------------------------------------------------------------------------------------------

def test_microlabbox_fails_at_configure_with_instructions(monkeypatch):
    monkeypatch.delenv(DSPACE_ENV, raising=False)
    d = make(board="microlabbox", activate=False)
    with pytest.raises(BoardUnavailableError) as ei:
        d.configure()
    msg = str(ei.value)
    # the first error already says it is a stub that no installation fixes (not "install the API", then "a stub")
    assert "only a stub" in msg and "installing dSPACE's Python API will not make it work" in msg
    assert "emulated" in msg and "no dspace installation was found" in msg.lower()
    assert msg.index("stub") < msg.index("installation was found")
    assert d.state is State.UNCONFIGURED
    d.close()
    assert d.state is State.CLOSED


def test_microlabbox_never_succeeds_silently(monkeypatch):
    monkeypatch.setenv(DSPACE_ENV, "MicroLabBox_lab1")
    d = make(board="microlabbox", activate=False)
    with pytest.raises(BoardUnavailableError, match="emulated") as ei:
        d.configure()
    assert "only a stub" in str(ei.value) and "MicroLabBox_lab1" in str(ei.value)
    assert d.state is State.UNCONFIGURED


# ---- through the project's builder -----------------------------------------------------------------------------

def test_build_hal_dspace_emulated():
    from mrairc_rt.wiring import build_hal
    from mrairc_rt.config import load_config

    cfg = load_config(overrides={"hal": {"driver": "dspace", "sil": {"load_g": 1000.0}}})
    d = build_hal(cfg)
    assert isinstance(d, DspaceDriver) and d.ts_s == pytest.approx(cfg.ts_s)
    d.configure()
    d.activate()
    for _ in range(3000):
        y = d.read()
        d.write(40.0)
    k = cfg.stage.model_for(1000.0).dc_gain
    assert abs(y - k * dac_code(40.0) * 100.0 / FULL) <= 100.0 / FULL
    d.deactivate()
    d.close()


def test_emulated_board_watchdog_reports_through_the_driver_read():
    from hal.base import CAP_WATCHDOG, WatchdogExpired

    d = from_settings({"board": "emulated"}, initial_u_v=20.0)
    assert CAP_WATCHDOG in d.capabilities
    d.configure()
    d.activate()
    t = [10**12]
    d.board.sil._now_ns = lambda: t[0]
    d.arm_watchdog(1.0)
    t[0] += 500_000
    d.read()
    d.write(20.0)
    t[0] += 1_000_001
    with pytest.raises(WatchdogExpired, match="timeout 1 ms"):
        d.read()
    assert d.board.sil.u_applied_v == 0.0 and d.info()["board_info"]["watchdog"]["trips"] == 1
    d.deactivate()  # disarmed
    assert d.info()["board_info"]["watchdog"]["armed"] is False


def test_shm_board_settings_and_capabilities_before_open(tmp_path):
    from hal.base import CAP_WATCHDOG

    d = from_settings({"board": "shm", "shm_name": str(tmp_path / "b")})
    assert d.capabilities == {CAP_WATCHDOG, "applied_drive"} and d.lockstep is False
    with pytest.raises(BoardUnavailableError, match="no board emulator at"):
        d.configure()
    assert d.state is State.UNCONFIGURED

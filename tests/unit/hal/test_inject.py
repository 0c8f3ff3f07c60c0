"""hal/inject.py: fault injection on the SIL stage and the emulated dSPACE board. Each kind against what the plant
alone gives (a second plant stepped by hand, the chain's rails), the schedule, the refusals, and that an injection
leaves nothing behind on the per-tick path when it is off."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hal.base import CAP_FAULT_INJECTION, CapabilityError
from hal.converters import ChainSpec, ConverterChain
from hal.drivers.dspace import DspaceDriver, EmulatedBoard, MicroLabBoxBoard
from hal.inject import KINDS, InjectionSettings
from mrairc_rt.plant.emulator import PiezoStage
from mrairc_rt.plant.models import EQ1
from mrairc_rt.wiring import sil_stage

TS = 1e-4
U0 = 14.0  # V: about 10 um on Eq. 1's stage


def make(**kw):
    kw.setdefault("models", {0.0: EQ1})
    kw.setdefault("initial_u_v", U0)
    s = sil_stage(**kw)
    s.configure()
    s.activate()
    return s


def run(s, n, u=U0):
    """n ticks of read-then-write at a constant drive; the readings (exceptions as their type)."""
    out = []
    for _ in range(n):
        try:
            out.append(s.read())
        except Exception as e:  # noqa: BLE001
            out.append(type(e))
        s.write(u)
    return out


def plain(s) -> bool:
    """The hooks are the plant's own bound methods (nothing of the injection on the per-tick path)."""
    return s._measure == s.plant.measure and s._step == s.plant.step


def test_hooks_are_the_plants_methods_when_off_and_again_after_an_injection():
    s = make()
    assert plain(s) and CAP_FAULT_INJECTION in s.capabilities and s.injection_kinds == KINDS
    s.inject_fault("stuck", 5 * TS)
    assert not plain(s)
    run(s, 6)
    assert plain(s) and s.info()["injection"]["kind"] is None and s.info()["injection"]["injected"] == 1


@pytest.mark.parametrize("kind", ["nan", "stuck", "clip", "dropout", "noise"])
def test_read_kinds_last_exactly_duration_samples(kind):
    s = make()
    run(s, 50)
    y0 = s.read()
    s.write(U0)
    s.inject_fault(kind, 20 * TS)
    ys = run(s, 25)
    hit = [y is OSError or (isinstance(y, float) and (math.isnan(y) or abs(y - y0) > 1e-9)) for y in ys]
    if kind == "stuck":  # the held value is the reading at the start: compare with the plant instead
        assert ys[:20] == [ys[0]] * 20
    else:
        assert all(hit[:20]), ys[:20]
    assert not any(hit[20:]) and ys[20] == pytest.approx(y0, abs=1e-9)  # at rest: the plant's own reading again


def test_nan_and_dropout():
    s = make()
    s.inject_fault("nan", 3 * TS)
    assert all(math.isnan(y) for y in run(s, 3))
    s.inject_fault("dropout", 2 * TS)
    with pytest.raises(OSError, match="injected dropout"):
        s.read()


def test_stuck_holds_the_reading_or_a_value_while_the_stage_moves():
    s = make()
    run(s, 10)
    y_start = s.read()
    s.write(U0)
    s.inject_fault("stuck", 300 * TS)
    ys = run(s, 300, u=40.0)  # the stage moves, the reading does not
    assert set(ys) == {y_start} and s.y_true_um > y_start + 10
    s.inject_fault("stuck", 2 * TS, 33.0)
    assert run(s, 2) == [33.0, 33.0]


def test_clip_reads_the_rail_and_counts_adc_saturations():
    s = make()
    spec = ChainSpec()
    n0 = s.chain.adc_saturations
    s.inject_fault("clip", 40 * TS)  # default: beyond the top of the range
    assert run(s, 40) == [spec.y_max_um] * 40 and s.chain.adc_saturations == n0 + 40
    s.inject_fault("clip", 3 * TS, -20.0)
    assert run(s, 3) == [spec.y_min_um] * 3
    with pytest.raises(ValueError, match="inside the sensor range"):
        s.inject_fault("clip", 1.0, 50.0)


def test_noise_burst_has_the_asked_rms_on_top_of_the_plant():
    s = make()
    run(s, 20)
    y0 = s.read()  # at rest: the plant's reading is constant
    s.write(U0)
    s.inject_fault("noise", 20000 * TS, 2.0)
    e = np.array(run(s, 20000)) - y0
    assert abs(e.mean()) < 4 * 2.0 / math.sqrt(len(e)) and e.std() == pytest.approx(2.0, rel=0.03)


def test_disconnect_the_plant_sees_the_value_not_the_drive():
    s = make()
    ref = PiezoStage(EQ1, TS)
    ref.settle_at(U0)
    run(s, 5)
    for _ in range(5):
        ref.step(U0)
    s.inject_fault("disconnect", 200 * TS)  # default: 0 V (the amplifier's input open)
    assert s.injector.value == 0.0
    expect = []
    for _ in range(200):  # the stage falls to 0 V whatever the loop writes (and rings below the sensor's 0 um)
        expect.append(min(100.0, max(0.0, ref.measure())))
        ref.step(0.0)
    assert run(s, 200, u=80.0) == pytest.approx(expect, abs=1e-12)
    # a piezo disconnected at the drive being applied keeps its charge: the stage holds where it was
    s2 = make()
    run(s2, 10)
    y = s2.read()
    s2.write(U0)
    s2.inject_fault("disconnect", 500 * TS, U0)
    assert run(s2, 500, u=90.0) == pytest.approx([y] * 500, abs=1e-9)


def test_a_new_injection_replaces_the_one_in_progress():
    s = make()
    s.inject_fault("nan", 100 * TS)
    run(s, 3)
    s.inject_fault("clip", 2 * TS)
    assert run(s, 3)[:2] == [100.0, 100.0] and s._step == s.plant.step


def test_values_and_durations_are_checked():
    s = make()
    for kind, value, msg in (("nan", 1.0, "takes no value"), ("noise", 0.0, "out of range"),
                             ("noise", 1e3, "out of range"), ("disconnect", 120.0, "outside the drive range"),
                             ("stuck", math.inf, "finite"), ("bogus", None, "cannot be injected")):
        with pytest.raises(ValueError, match=msg):
            s.inject_fault(kind, 1.0, value)
    for d in (0.0, -1.0, 601.0):
        with pytest.raises(ValueError, match="duration_s"):
            s.inject_fault("nan", d)
    assert s.info()["injection"]["injected"] == 0


def test_schedule_starts_at_its_times_after_activation():
    sched = (InjectionSettings(kind="stuck", at_s=0.003, duration_s=0.002, value=7.0),
             InjectionSettings(kind="dropout", at_s=0.001, duration_s=0.001))
    s = make(inject=sched)
    run(s, 7)  # periods before activation do not count: the plant settled, nothing was written
    ys = run(s, 60)
    # dropout over samples 10..19, stuck at 7 um over 30..49 (times from activation)
    assert ys[:3] != [OSError] * 3 and ys[3:13] == [OSError] * 10 and ys[13] is not OSError
    assert ys[23:43] == [7.0] * 20 and ys[43] != 7.0
    assert plain(s) and s.info()["injection"] == {"kind": None, "injected": 2, "scheduled_left": 0}


def test_schedule_is_validated():
    with pytest.raises(ValueError, match="overlap"):
        make(inject=(InjectionSettings(kind="nan", at_s=0.0, duration_s=1.0),
                     InjectionSettings(kind="stuck", at_s=0.5, duration_s=1.0)))
    with pytest.raises(ValueError, match="inside the sensor range"):
        make(inject=({"kind": "clip", "at_s": 0.0, "duration_s": 1.0, "value": 50.0},))


def test_a_scheduled_entry_due_during_a_commanded_one_gets_what_is_left_of_its_window():
    s = make(inject=(InjectionSettings(kind="stuck", at_s=0.002, duration_s=0.002, value=5.0),))
    s.inject_fault("nan", 30 * TS)
    ys = run(s, 50)
    assert all(math.isnan(y) for y in ys[:30]) and ys[30:40] == [5.0] * 10 and ys[40] != 5.0


# ---- the emulated dSPACE board ---------------------------------------------------------------------------------

def board_driver(**kw):
    chain = ChainSpec()
    plant = PiezoStage(EQ1, TS)
    b = EmulatedBoard(chain, 1, 1, TS, plant, {"initial_u_v": U0, **kw})
    d = DspaceDriver(b, chain, ts_s=TS)
    d.configure()
    d.activate()
    return d


def test_emulated_board_injects_through_its_adc_codes():
    d = board_driver()
    assert CAP_FAULT_INJECTION in d.capabilities and "nan" not in d.injection_kinds
    run(d, 5)
    d.inject_fault("clip", 4 * TS)
    n0 = d.chain.adc_saturations
    assert run(d, 4) == [100.0] * 4 and d.chain.adc_saturations == n0 + 4  # the full-scale code, seen as a rail
    d.inject_fault("stuck", 3 * TS, 42.0)
    c = ConverterChain(ChainSpec())
    assert run(d, 3) == [c.adc_code_to_y_um(c.y_um_to_adc_code(42.0))] * 3  # quantised by the board's ADC
    d.inject_fault("dropout", 1 * TS)
    assert run(d, 1) == [OSError]
    with pytest.raises(ValueError, match="cannot be injected on this driver"):
        d.inject_fault("nan", 1.0)
    assert d.info()["board_info"]["injection"]["injected"] == 3


def test_real_board_has_no_injection():
    d = DspaceDriver(MicroLabBoxBoard(1, 1), ChainSpec(), ts_s=TS)
    assert CAP_FAULT_INJECTION not in d.capabilities and d.injection_kinds == ()
    with pytest.raises(CapabilityError, match="fault_injection"):
        d.inject_fault("stuck", 1.0)

"""hal: lifecycle, DAC/ADC chain, SIL stage physics and timing, load presets.

Every expected value is computed here independently (closed forms, scipy, dense numpy grids), never
copied from the code's output. Fast, socket-free.
"""

from __future__ import annotations

import ast
import math
import time
from pathlib import Path

import numpy as np
import pytest
from scipy import signal

from hal.base import LifecycleError, State
from hal.converters import ChainSpec, ConverterChain
from mrairc_rt.plant.models import EQ1, SecondOrderModel, measure_peak
from mrairc_rt.plant.family import LoadRule
from hal.drivers.sil import SilStage
from mrairc_rt.wiring import sil_stage
from mrairc_rt.plant.emulator import BoucWen, ExtraMode, PiezoStage

TS = 1e-4
K_EQ1 = 1.198e6 / 1.673e6  # Eq. 1's DC gain, um/V


def make_sil(**kw) -> SilStage:
    kw.setdefault("models", {0.0: EQ1})
    s = sil_stage(**kw)
    s.configure()
    s.activate()
    return s


def analytic(model: SecondOrderModel, y0: float, v0: float, u: float, t: np.ndarray) -> np.ndarray:
    """Closed-form y(t) of y'' + 2 xi wn y' + wn^2 y = sigma2 u from (y0, v0), u constant, xi < 1."""
    wn, xi = model.wn_rad_s, model.xi
    sig = xi * wn
    wd = wn * math.sqrt(1.0 - xi * xi)
    yss = model.sigma2 / wn**2 * u
    e0 = y0 - yss
    return yss + np.exp(-sig * t) * (e0 * np.cos(wd * t) + (v0 + sig * e0) / wd * np.sin(wd * t))


# ---- hal never imports mrairc_rt ----------------------------------------------------------------------------

def test_hal_does_not_import_mrairc_rt():
    for p in (Path(__file__).resolve().parents[2] / "hal").glob("*.py"):
        for node in ast.walk(ast.parse(p.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            assert not any(n.split(".")[0] == "mrairc_rt" for n in names), p


# ---- lifecycle ----------------------------------------------------------------------------------------------

def test_lifecycle_legal_sequence():
    s = sil_stage(models={0.0: EQ1}, safe_u_v=12.0)
    assert s.state is State.UNCONFIGURED
    s.configure()
    assert s.state is State.INACTIVE and not s.active
    s.safe_state()  # legal while inactive
    s.activate()
    assert s.state is State.ACTIVE and s.active
    s.read()
    s.write(1.0)
    s.safe_state()  # legal while active, applies at once
    assert s.u_applied_v == 12.0
    s.deactivate()
    s.activate()  # re-activation is legal
    s.deactivate()
    s.close()
    assert s.state is State.CLOSED
    s.close()  # idempotent
    assert s.state is State.CLOSED


def test_close_unconfigured_is_legal_and_idempotent():
    s = sil_stage()
    s.close()
    s.close()
    assert s.state is State.CLOSED


@pytest.mark.parametrize("steps, bad", [
    ((), lambda s: s.read()),
    ((), lambda s: s.write(0.0)),
    ((), lambda s: s.activate()),
    ((), lambda s: s.deactivate()),
    ((), lambda s: s.safe_state()),
    (("configure",), lambda s: s.read()),
    (("configure",), lambda s: s.write(0.0)),
    (("configure",), lambda s: s.configure()),
    (("configure",), lambda s: s.deactivate()),
    (("configure", "activate"), lambda s: s.activate()),
    (("configure", "activate"), lambda s: s.configure()),
    (("configure", "activate"), lambda s: s.close()),
    (("configure", "activate", "deactivate"), lambda s: s.read()),
    (("close",), lambda s: s.configure()),
    (("close",), lambda s: s.activate()),
    (("close",), lambda s: s.safe_state()),
    (("configure", "close"), lambda s: s.read()),
    (("configure", "close"), lambda s: s.activate()),
])
def test_lifecycle_illegal_transitions_raise(steps, bad):
    s = sil_stage(models={0.0: EQ1})
    for st in steps:
        getattr(s, st)()
    before = s.state
    with pytest.raises(LifecycleError):
        bad(s)
    assert s.state is before


# ---- converter chain ----------------------------------------------------------------------------------------

def test_chain_round_trips_and_lsb():
    c = ConverterChain(ChainSpec())
    full = 2**16 - 1
    codes = np.arange(full + 1)
    u = np.array([c.dac_code_to_u_v(int(k)) for k in codes])
    assert all(c.u_v_to_dac_code(float(v)) == k for k, v in zip(codes, u))
    np.testing.assert_allclose(np.diff(u), (100.0 - 0.0) / full, rtol=1e-9)  # piezo volts per LSB
    assert u[0] == 0.0 and u[-1] == pytest.approx(100.0, abs=1e-12)
    y = np.array([c.adc_code_to_y_um(int(k)) for k in codes])
    np.testing.assert_allclose(np.diff(y), (100.0 - 0.0) / full, rtol=1e-9)  # um per LSB
    assert all(c.y_um_to_adc_code(float(v)) == k for k, v in zip(codes[::97], y[::97]))
    assert c.dac_saturations == 0 and c.adc_saturations == 0


def test_chain_other_resolution():
    c = ConverterChain(ChainSpec(dac_bits=12, adc_bits=10, amp_gain=5.0, sensor_um_per_v=4.0))
    assert c.dac_code_to_u_v(1) - c.dac_code_to_u_v(0) == pytest.approx(10.0 / 4095 * 5.0)
    assert c.adc_code_to_y_um(1) - c.adc_code_to_y_um(0) == pytest.approx(10.0 / 1023 * 4.0)
    assert c.u_v_to_dac_code(50.0) == 4095 and c.adc_code_to_y_um(1023) == pytest.approx(40.0)


@pytest.mark.parametrize("fn, arg", [
    ("u_v_to_dac_code", -1e-9), ("u_v_to_dac_code", 100.0 + 1e-9), ("u_v_to_dac_code", math.nan),
    ("u_v_to_dac_code", math.inf), ("dac_code_to_u_v", -1), ("dac_code_to_u_v", 65536),
    ("adc_code_to_y_um", -1), ("adc_code_to_y_um", 65536), ("y_um_to_adc_code", math.nan),
    ("clamp_u_v", math.nan), ("clamp_u_v", math.inf), ("clamp_u_v", -math.inf),
])
def test_chain_strict_conversions_raise(fn, arg):
    c = ConverterChain()
    with pytest.raises(ValueError):
        getattr(c, fn)(arg)
    assert c.dac_saturations == 0 and c.adc_saturations == 0


def test_chain_clamps_count_saturations():
    c = ConverterChain()
    assert c.clamp_u_v(50.0) == 50.0 and c.dac_saturations == 0
    assert c.clamp_u_v(100.0) == 100.0 and c.dac_saturations == 0  # the rail itself is in range
    assert c.clamp_u_v(150.0) == 100.0 and c.dac_saturations == 1
    assert c.clamp_u_v(-5.0) == 0.0 and c.dac_saturations == 2
    assert c.y_um_to_adc_code(120.0) == 65535 and c.adc_saturations == 1
    assert c.y_um_to_adc_code(-0.1) == 0 and c.adc_saturations == 2
    assert c.clamp_y_um(101.0) == 100.0 and c.clamp_y_um(-1.0) == 0.0 and c.adc_saturations == 4
    assert math.isnan(c.clamp_y_um(math.nan)) and c.adc_saturations == 4


@pytest.mark.parametrize("kw", [dict(dac_bits=1), dict(adc_bits=33), dict(dac_bits=16.0),
                                dict(dac_max_v=0.0), dict(adc_min_v=10.0), dict(amp_gain=0.0),
                                dict(sensor_um_per_v=-1.0)])
def test_chainspec_validation(kw):
    with pytest.raises(ValueError):
        ChainSpec(**kw)


# ---- SIL stage ------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("delay, first_nonzero", [(1, 2), (0, 1)])
def test_compute_delay(delay, first_nonzero):
    s = make_sil(compute_delay_samples=delay)
    ys = []
    for _ in range(4):
        ys.append(s.read())
        s.write(10.0)
    assert ys[0] == 0.0
    assert all(y == 0.0 for y in ys[:first_nonzero])
    assert ys[first_nonzero] > 0.0


def test_lockstep_step_response_matches_continuous():
    s = make_sil(compute_delay_samples=0)
    n, u = 400, 10.0
    y = np.empty(n + 1)
    for k in range(n + 1):
        y[k] = s.read()
        s.write(u)
    t = np.arange(n + 1) * TS
    ref = analytic(EQ1, 0.0, 0.0, u, t)  # closed form
    np.testing.assert_allclose(y, ref, rtol=0, atol=1e-9 * u)
    _, ref2 = signal.step((EQ1.num, EQ1.den), T=t)  # and scipy's
    np.testing.assert_allclose(y, u * ref2, rtol=0, atol=1e-6 * u)
    assert y.max() > 1.8 * K_EQ1 * u  # lightly damped: overshoot close to 100 %


def test_set_load_continuous_and_changes_dynamics():
    rule = LoadRule()
    s = make_sil(compute_delay_samples=0, rule=rule)
    u = 20.0
    for _ in range(37):  # stop mid-transient
        s.read()
        s.write(u)
    x1, x2 = s.plant.x1, s.plant.x2
    assert abs(x2) > 100.0  # really moving
    s.set_load(200.0)
    assert (s.plant.x1, s.plant.x2) == (x1, x2)
    assert s.load_g == 200.0
    n = 300
    y = np.empty(n + 1)
    for k in range(n + 1):
        y[k] = s.read()
        s.write(u)
    t = np.arange(n + 1) * TS
    new = rule.model(200.0)
    np.testing.assert_allclose(y, analytic(new, x1, x2, u, t), rtol=0, atol=1e-8)
    old = analytic(EQ1, x1, x2, u, t)
    assert np.max(np.abs(y - old)) > 1.0  # the dynamics really changed
    # the new load's resonance: zero crossings of the free oscillation about y_ss give its damped period
    e = y - new.dc_gain * u
    zc = np.flatnonzero(np.sign(e[1:]) != np.sign(e[:-1]))
    half_period_s = np.mean(np.diff(zc)) * TS
    fd = new.wn_rad_s * math.sqrt(1 - new.xi**2) / (2 * math.pi)
    f0 = rule.f0_hz * math.sqrt(rule.m0_g / (rule.m0_g + 200.0))
    assert 1 / (2 * half_period_s) == pytest.approx(fd, rel=0.03)
    assert fd == pytest.approx(f0, rel=0.02)  # xi small: damped ~ peak frequency
    with pytest.raises(ValueError):
        s.set_load(2000.0)
    assert s.load_g == 200.0


def test_settle_at():
    s = make_sil(initial_u_v=30.0)
    assert s.read() == pytest.approx(K_EQ1 * 30.0, rel=1e-12)
    for _ in range(50):
        s.write(30.0)
    assert s.read() == pytest.approx(K_EQ1 * 30.0, rel=1e-9)  # an equilibrium stays put
    em = ExtraMode(freq_hz=1500.0, xi=0.05, dc_gain=0.03)
    st = PiezoStage(EQ1, TS, extra_modes=(em,))
    st.settle_at(40.0)
    assert st.measure() == pytest.approx((K_EQ1 + 0.03) * 40.0, rel=1e-9)
    for _ in range(50):
        st.step(40.0)
    assert st.measure() == pytest.approx((K_EQ1 + 0.03) * 40.0, rel=1e-9)


def test_wallclock_advances_elapsed_periods():
    ts = 1e-3
    s = make_sil(ts_s=ts, timing="wallclock")
    assert not s.lockstep
    s.write(0.0)
    p0 = s.periods_advanced
    time.sleep(5 * ts)
    s.write(0.0)
    assert s.periods_advanced - p0 >= 2  # more than one period; no upper bound (noisy machine)
    assert s.skipped_periods >= 1


def test_lockstep_advances_one_period_per_write():
    s = make_sil()
    assert s.lockstep
    for _ in range(7):
        s.write(1.0)
    time.sleep(0.003)
    s.write(1.0)
    assert s.periods_advanced == 8 and s.skipped_periods == 0


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_nonfinite_write_raises_and_leaves_state(bad):
    s = make_sil(initial_u_v=10.0)
    for _ in range(5):
        s.write(20.0)
    snap = (s.plant.x1, s.plant.x2, s.u_applied_v, s._u_pending_v, s.periods_advanced)
    with pytest.raises(ValueError):
        s.write(bad)
    assert (s.plant.x1, s.plant.x2, s.u_applied_v, s._u_pending_v, s.periods_advanced) == snap


def test_quantized_write_and_read():
    s = make_sil(quantize=True, compute_delay_samples=0, initial_u_v=33.3333)
    y = s.read()
    lsb_y = 100.0 / 65535
    assert y / lsb_y == pytest.approx(round(y / lsb_y), abs=1e-6)  # on the ADC grid
    assert abs(y - K_EQ1 * 33.3333) <= lsb_y / 2 + 1e-12
    s.write(33.3333)
    code = round(33.3333 / 10 / 10 * 65535)
    assert s.u_applied_v == pytest.approx(code * 100.0 / 65535, abs=1e-12)


def test_noise_reproducible_and_rms():
    def run(seed):
        s = make_sil(noise_nm_rms=5.0, seed=seed, initial_u_v=50.0)  # away from the sensor rails
        out = np.empty(20000)
        for k in range(out.size):
            out[k] = s.read()
            s.write(50.0)
        return out
    a, b, c = run(3), run(3), run(4)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.mean(a) == pytest.approx(K_EQ1 * 50.0, abs=5 * 5e-3 / math.sqrt(a.size))  # 5 sigma of the mean
    # std of the sample std ~ sigma/sqrt(2N) = 0.5 %: 3 % is > 5 sigma
    assert np.std(a) == pytest.approx(5e-3, rel=0.03)


def _ramp_up_down(hyst):
    s = make_sil(compute_delay_samples=0, hysteresis=hyst)
    n = 4000
    ramp = np.concatenate([np.linspace(0.0, 80.0, n), np.linspace(80.0, 0.0, n)])
    y = np.empty(ramp.size)
    for k, u in enumerate(ramp):
        s.write(float(u))
        y[k] = s.read()  # response to u[k] (held over the sample just advanced)
    i_up = int(np.argmin(np.abs(ramp[:n] - 40.0)))
    i_dn = n + int(np.argmin(np.abs(ramp[n:] - 40.0)))
    return ramp, y, y[i_dn] - y[i_up]


def test_hysteresis_loop():
    _, _, width_off = _ramp_up_down(None)
    assert abs(width_off) < 0.05  # only the (tiny) dynamic lag of a slow ramp
    bw = BoucWen()
    ramp, y, width_on = _ramp_up_down(bw)
    assert width_on > 1.0  # a real loop: y differs at the same u going up vs down
    # and quasi-statically y ~ K (u - h), h integrated here from the Bouc-Wen law (n = 1)
    h, u_last, h_ref = 0.0, 0.0, np.empty(ramp.size)
    for k, u in enumerate(ramp):
        du = u - u_last
        u_last = u
        h += bw.alpha * du - bw.beta * abs(du) * h - bw.gamma * du * abs(h)
        h_ref[k] = h
    # away from the start and the turn (where the kink in u - h rings the resonance briefly)
    keep = np.r_[np.arange(300, 4000), np.arange(4400, ramp.size)]
    np.testing.assert_allclose(y[keep], K_EQ1 * (ramp - h_ref)[keep], atol=0.05)


def _identified_frf(extra_modes, freqs_hz, n=2000, settle=3000):
    """Sine-by-sine FRF y/u of the SIL stage (delay 0), over whole periods after the transient."""
    out = []
    for f in freqs_hz:
        s = make_sil(compute_delay_samples=0, extra_modes=extra_modes, initial_u_v=50.0)
        k = np.arange(settle + n)
        u = 50.0 + 5.0 * np.sin(2 * np.pi * f * k * TS)
        y = np.empty(k.size)
        for i in range(k.size):
            y[i] = s.read()
            s.write(float(u[i]))
        uu, yy = u[settle:], y[settle:]
        ph = np.exp(-2j * np.pi * f * np.arange(n) * TS)
        out.append(np.sum(yy * ph) / np.sum(uu * ph))
    return np.array(out)


def test_extra_mode_shows_resonance_in_identified_frf():
    em = ExtraMode(freq_hz=1500.0, xi=0.02, dc_gain=0.02)
    freqs = np.array([1000.0, 1250.0, 1500.0, 1750.0, 2000.0])  # whole periods in 2000 samples
    frf = _identified_frf((em,), freqs)
    plain = _identified_frf((), freqs)
    assert int(np.argmax(np.abs(frf))) == 2
    assert abs(frf[2]) > 10 * abs(plain[2])
    # against the exact ZOH discretisation of main + extra mode, evaluated on the unit circle
    we = 2 * np.pi * em.freq_hz
    num = np.polyadd(np.polymul(EQ1.num, [1.0, 2 * em.xi * we, we * we]),
                     np.polymul([em.dc_gain * we * we], EQ1.den))
    den = np.polymul(EQ1.den, [1.0, 2 * em.xi * we, we * we])
    numd, dend, _ = signal.cont2discrete((num, den), TS, method="zoh")
    _, gd = signal.freqz(np.ravel(numd), dend, worN=2 * np.pi * freqs * TS)
    np.testing.assert_allclose(frf, gd, rtol=1e-3)
    _, gd0 = signal.freqz(*[np.ravel(a) for a in signal.cont2discrete((EQ1.num, EQ1.den), TS, "zoh")[:2]],
                          worN=2 * np.pi * freqs * TS)
    np.testing.assert_allclose(plain, gd0, rtol=1e-3)


# ---- presets / load rule ----------------------------------------------------------------------------------------

def _dense_peak(model: SecondOrderModel) -> tuple[float, float]:
    f = np.linspace(1.0, 1000.0, 400001)
    s = 2j * np.pi * f
    mag = np.abs(np.polyval(model.num, s) / np.polyval(model.den, s))
    i = int(np.argmax(mag))
    return float(f[i]), float(20 * np.log10(mag[i]))


@pytest.mark.parametrize("load, f_hz, db", [(0.0, 205.0, 18.5), (1000.0, 98.4, -1.73)])
def test_preset_peaks(load, f_hz, db):
    m = LoadRule().model(load)
    for fp, mp in (measure_peak(m), _dense_peak(m)):
        assert fp == pytest.approx(f_hz, rel=0.01)
        assert mp == pytest.approx(db, abs=0.2)


def test_eq1_matches_the_0g_preset_peak():
    for fp, mp in (measure_peak(EQ1), _dense_peak(EQ1)):
        assert fp == pytest.approx(205.0, rel=0.01) and mp == pytest.approx(18.5, abs=0.2)


@pytest.mark.parametrize("load", [0.0, 100.0, 400.0, 1000.0, 1058.0, 1200.0, 1500.0])
def test_dc_gain_every_load(load):
    m = LoadRule().model(load)
    assert m.dc_gain == pytest.approx(0.7161, abs=1e-4)
    g0 = abs(np.polyval(m.num, 1e-6j) / np.polyval(m.den, 1e-6j))
    assert g0 == pytest.approx(0.7161, abs=1e-4)
    assert m.xi < 1 / math.sqrt(2)  # a peak exists everywhere


def test_peak_frequency_falls_with_load():
    r = LoadRule()
    f = [_dense_peak(r.model(m))[0] for m in (0.0, 200.0, 400.0, 800.0, 1000.0, 1500.0)]
    assert all(a > b for a, b in zip(f, f[1:]))


@pytest.mark.parametrize("load", [-0.1, 1500.1, math.nan, math.inf, "100", None])
def test_load_outside_range_raises(load):
    with pytest.raises(ValueError):
        LoadRule().model(load)
    with pytest.raises(ValueError):
        sil_stage(load_g=load)


# ---- output watchdog ----------------------------------------------------------------------------------------

class FakeNs:
    """A CLOCK_MONOTONIC stand-in: the test sets ``t``."""

    def __init__(self, t: int = 1_000_000_000) -> None:
        self.t = t

    def __call__(self) -> int:
        return self.t


def _armed(timing="lockstep", timeout_ms=5.0, **kw):
    from hal.base import CAP_WATCHDOG

    s = sil_stage(models={0.0: EQ1}, initial_u_v=20.0, timing=timing, **kw)
    clk = FakeNs()
    s._now_ns = clk
    s.configure()
    s.activate()
    assert CAP_WATCHDOG in s.capabilities
    s.arm_watchdog(timeout_ms)
    return s, clk


def test_watchdog_quiet_while_fed_then_a_gap_sends_the_output_safe_reported_by_the_next_read():
    from hal.base import WatchdogExpired

    s, clk = _armed()
    for _ in range(100):  # fed every 0.1 ms: nothing happens
        clk.t += 100_000
        s.read()
        s.write(20.0)
    assert s.watchdog_trips == 0 and s.u_applied_v == 20.0
    clk.t += 5_000_001  # just over 5 ms without a write (the loop stalled)
    with pytest.raises(WatchdogExpired, match=r"no write for 5 ms .*safe value 0 V"):
        s.read()
    assert s.watchdog_trips == 1 and s.u_applied_v == 0.0 and s._u_pending_v == 0.0
    assert s.info()["watchdog"]["last"]["gap_ms"] == pytest.approx(5.000001)
    s.read()  # reported once; the writes reach the output again
    s.write(30.0)
    s.write(30.0)
    assert s.u_applied_v == 30.0


def test_watchdog_exactly_at_the_timeout_does_not_trip():
    s, clk = _armed()
    clk.t += 5_000_000
    s.read()
    s.write(20.0)
    assert s.watchdog_trips == 0


def test_watchdog_trip_seen_by_a_write_latches_safe_until_a_read_reports_it():
    from hal.base import WatchdogExpired

    s, clk = _armed()
    clk.t += 6_000_000
    s.write(50.0)  # the first call after the gap is a write: it trips, and is not applied
    s.write(50.0)
    assert s.watchdog_trips == 1 and s.u_applied_v == 0.0
    with pytest.raises(WatchdogExpired):
        s.read()
    assert s.watchdog_trips == 1  # the same expiry, reported once


def test_watchdog_wallclock_plant_gets_the_old_drive_until_expiry_then_safe():
    s, clk = _armed(timing="wallclock", timeout_ms=2.0, compute_delay_samples=0)
    ref = PiezoStage(EQ1, TS)
    ref.settle_at(20.0)
    clk.t += 100_000
    s.write(20.0)
    ref.step(20.0)
    clk.t += 10_000_000  # a 10 ms stall: 20 periods at 20 V until the 2 ms expiry, then the safe value
    s.write(20.0)
    for _ in range(20):
        ref.step(20.0)
    for _ in range(80):
        ref.step(0.0)
    assert s.periods_advanced == 101 and s.plant.y_true_um == pytest.approx(ref.y_true_um, abs=1e-12)


def test_watchdog_disarmed_at_deactivate_and_arming_checks_the_timeout():
    s, clk = _armed()
    s.deactivate()
    s.activate()
    clk.t += 10**9
    s.read()
    s.write(1.0)
    assert s.watchdog_trips == 0 and s.info()["watchdog"]["armed"] is False
    for bad in (0, -1.0, 1e9, "5"):
        with pytest.raises(ValueError, match="timeout_ms"):
            s.arm_watchdog(bad)

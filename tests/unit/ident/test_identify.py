"""Identification through the HAL on the SIL (the issue's targets), and the chain to a stage file and a design.

Targets: on the SIL presets (0, 200, 400, 800, 1000 g) and three loads between them, with 3 nm sensor noise and
16-bit quantisation: first resonance frequency within 0.5 %, peak within 0.5 dB, DC gain within 2 %, damping
ratio within 10 %, at most 10 s of stage time per load; the same for the first mode of a stage with two extra
modes (1.2 and 3 kHz). The truth is the model the SIL emulates at that load; peaks are measured here on a dense
grid of each model's own response."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mrairc_rt.cli import main as cli_main
from mrairc_rt.config import load_config
from mrairc_rt.ident.identify import identify_sweeps, stage_file
from mrairc_rt.plant.stagefile import load_stage_file, write_stage_file
from mrairc_rt.wiring import build

NOISY = {"hal": {"sil": {"noise_nm_rms": 3.0, "quantize": True, "seed": 11}}}
PRESETS = [0.0, 200.0, 400.0, 800.0, 1000.0]
BETWEEN = [100.0, 600.0, 900.0]


def _peak(m):
    f = np.linspace(5.0, 1500.0, 600001)
    s = 2j * np.pi * f
    mag = np.abs(m.sigma2 / (s * s + 2 * m.xi * m.wn_rad_s * s + m.wn_rad_s**2))
    i = int(np.argmax(mag))
    return f[i], 20 * np.log10(mag[i])


def _assert_targets(results, truth_for):
    for r in results:
        m, t = r.fit.model, truth_for(r.load_g)
        (fp, pdb), (tp, tdb) = _peak(m), _peak(t)
        assert abs(fp / tp - 1) < 0.005, (r.load_g, fp, tp)
        assert abs(pdb - tdb) < 0.5, (r.load_g, pdb, tdb)
        assert abs(m.dc_gain / t.dc_gain - 1) < 0.02, (r.load_g, m.dc_gain, t.dc_gain)
        assert abs(m.xi / t.xi - 1) < 0.10, (r.load_g, m.xi, t.xi)
        assert r.stage_time_s <= 10.0


@pytest.mark.parametrize("kind", ["multisine", "sweep"])
def test_sil_presets_and_loads_between_within_the_targets(kind):
    cfg = load_config(overrides={**NOISY, "ident": {"excitation": {"kind": kind}}})
    res = identify_sweeps(cfg, PRESETS + BETWEEN)
    _assert_targets(res, cfg.stage.model_for)


def test_first_mode_of_a_stage_with_two_extra_modes():
    over = {"hal": {"sil": {**NOISY["hal"]["sil"], "extra_modes": [{"freq_hz": 1200.0}, {"freq_hz": 3000.0}]}}}
    cfg = load_config(overrides=over)
    res = identify_sweeps(cfg, [0.0, 400.0, 1000.0])
    _assert_targets(res, cfg.stage.model_for)
    for r in res:  # and the modal fit finds the two extra modes
        assert r.modal is not None
        fs = sorted(a for a, _, _ in r.modal.modes)
        assert fs[0] == pytest.approx(1200.0, rel=0.01) and fs[-1] == pytest.approx(3000.0, rel=0.01)


def test_closed_loop_identification_with_a_low_gain_irc():
    cfg = load_config(overrides={**NOISY, "ident": {"closed_loop": True}})
    _assert_targets(identify_sweeps(cfg, [0.0, 1000.0]), cfg.stage.model_for)


def test_stage_file_from_sweeps_designs_the_identified_stage(tmp_path):
    cfg = load_config(overrides=NOISY)
    res = identify_sweeps(cfg, [0.0, 400.0, 1000.0])
    sf = stage_file(res, "ident-test", cfg.ident)
    p = write_stage_file(tmp_path / "s.yaml", sf)
    back = load_stage_file(p)
    assert back.loads_g() == [0.0, 400.0, 1000.0] and back.nominal_load_g == 0.0
    assert all(e.fit.fit_percent > 99.0 and e.fit.stage_time_s <= 10 for e in back.loads)
    b = build(load_config(stage_file=p))
    g = res[0].fit.model
    assert b.design.d == pytest.approx(-2 * g.sigma2 / g.wn_rad_s**2, rel=1e-6)
    assert b.design.kd == pytest.approx(1074.0, rel=0.01)  # Eq. 6 of the identified nominal model ~ Eq. 1's


def test_identify_command_json_and_append(tmp_path, capsys):
    out = tmp_path / "st.yaml"
    rc = cli_main(["identify", "--loads-g", "0,1000", "--set", "hal.sil.noise_nm_rms=3", "--out", str(out),
                   "--json"])
    d = json.loads(capsys.readouterr().out)
    assert rc == 0 and [r["load_g"] for r in d["loads"]] == [0.0, 1000.0]
    for r in d["loads"]:
        assert set(r["errors"]) == {"peak_hz_pct", "peak_db", "dc_gain_pct", "xi_pct", "wn_pct"}
        assert abs(r["errors"]["peak_hz_pct"]) < 0.5 and r["ci95"]["xi"][0] < r["xi"] < r["ci95"]["xi"][1]
    rc = cli_main(["identify", "--load-g", "400", "--set", "hal.sil.load_g=400", "--out", str(out), "--append",
                   "--json"])
    capsys.readouterr()
    assert rc == 0 and load_stage_file(out).loads_g() == [0.0, 400.0, 1000.0]


def test_bode_figure_is_written(tmp_path):
    pytest.importorskip("matplotlib")
    from mrairc_rt.ident.identify import bode_figure

    cfg = load_config(overrides={"ident": {"excitation": {"duration_s": 2.0}}})
    res = identify_sweeps(cfg, [0.0, 1000.0])
    p = bode_figure(res, tmp_path / "b.png")
    assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 20_000


def test_a_driver_that_cannot_set_the_load_identifies_one_load():
    from mrairc_rt.wiring import sil_stage

    class Fixed:  # the SIL without the settable-load capability (as a real board)
        def __init__(self):
            self._s = sil_stage(1e-4, 400.0)
            self.capabilities = frozenset()
            self.read, self.write = self._s.read, self._s.write
            self._s.configure()
            self._s.activate()

    cfg = load_config(overrides={"ident": {"excitation": {"duration_s": 2.0}}})
    with pytest.raises(ValueError, match="cannot set the load"):
        identify_sweeps(cfg, [0.0, 400.0], hal=Fixed())
    (r,) = identify_sweeps(cfg, [400.0], hal=Fixed())
    assert r.fit.model.wn_rad_s == pytest.approx(cfg.stage.model_for(400.0).wn_rad_s, rel=1e-3)


def test_the_daemon_way_prepare_step_finish_gives_the_offline_fit():
    """What the daemon's live `identify` does: prepare_session at command time, session.step(y) in the loop in
    place of the controller, finish() off the RT path. Same SIL, same seed: the very same fit as identify_sweeps."""
    from mrairc_rt.ident.identify import finish, prepare_session
    from mrairc_rt.wiring import build_hal

    # the session path is under test, not the modal fit (the slow part of the fit): first mode only
    cfg = load_config(overrides={**NOISY, "ident": {"excitation": {"duration_s": 3.0}, "fit": {"max_modes": 1}}})
    (offline,) = identify_sweeps(cfg, [400.0])
    hal = build_hal(cfg, load_g=400.0)
    hal.configure()
    hal.activate()
    s, notes = prepare_session(cfg, 400.0)
    y = hal.read()
    s.start(y, hal.applied_drive_v())
    ticks = 0
    while not s.done:  # the loop: read -> step -> write
        hal.write(s.step(y))
        ticks += 1
        y = hal.read()
    live = finish(cfg, s, 400.0, notes)
    assert ticks == s.n_total and live.stage_time_s == offline.stage_time_s
    assert live.fit.model == offline.fit.model and live.fit.ci95 == offline.fit.ci95

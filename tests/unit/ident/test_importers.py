"""Importers (mrairc_rt/ident/importers.py): a measured response with several modes and noise, made here from a
multi-mode model and written with numpy / scipy.io directly in the layouts labs use (CSV complex, re/im, dB/deg,
with and without header; npz; mat top-level and frd-like struct, rad/s, integer-typed, from 0 Hz, 20 000 points),
imported and fitted: the first mode within the identification targets. Ambiguous files are errors naming the flag."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from scipy.io import savemat

from mrairc_rt.ident.fit import fit_modal, fit_second_order
from mrairc_rt.ident.importers import load_frf, write_frf

# the multi-mode stage of scripts/synthetic_frf.py (docs/method.md 6.7): first mode 500 Hz, 32 dB peak; modes at
# 1.4 and 3.1 kHz; 1 % complex noise. One definition for the script and these tests.
_spec = importlib.util.spec_from_file_location("synthetic_frf", Path(__file__).resolve().parents[3] / "scripts"
                                               / "synthetic_frf.py")
_syn = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_syn)
S2, XI, WN, MODES = _syn.S2, _syn.XI, _syn.WN, _syn.MODES


def _response(w_rad_s, noise=0.01, seed=0):
    return _syn.response(np.asarray(w_rad_s, float) / (2 * np.pi), noise, seed)


F_HZ = np.arange(0.0, 4000.0, 0.5)
H = _response(2 * np.pi * F_HZ)


def _dense_peak(sigma2, xi, wn):
    f = np.linspace(100, 1000, 900001)
    s = 2j * np.pi * f
    m = np.abs(sigma2 / (s * s + 2 * xi * wn * s + wn * wn))
    i = int(np.argmax(m))
    return f[i], 20 * np.log10(m[i])


def _check_first_mode(frf):
    fit = fit_second_order(frf)
    m = fit.model
    fp, pdb = _dense_peak(m.sigma2, m.xi, m.wn_rad_s)
    tp, tdb = _dense_peak(S2, XI, WN)
    assert abs(fp / tp - 1) < 0.005, (fp, tp)
    assert abs(pdb - tdb) < 0.5, (pdb, tdb)
    assert abs(m.dc_gain / (S2 / WN**2) - 1) < 0.02
    assert abs(m.xi / XI - 1) < 0.10
    return fit


def _csv(tmp_path, name, header, rows, sep=","):
    p = tmp_path / name
    lines = ([header] if header else []) + [sep.join(r) for r in rows]
    p.write_text("# a network analyser export\n" + "\n".join(lines) + "\n")
    return p


@pytest.mark.parametrize("layout", ["complex", "reim", "dbdeg", "noheader", "semicolon_i"])
def test_csv_layouts(tmp_path, layout):
    f, h = F_HZ, H
    if layout == "complex":
        p = _csv(tmp_path, "a.csv", "Frequency (Hz),H", [[f"{a:.6f}", f"({b.real:.9e}{b.imag:+.9e}j)"] for a, b in zip(f, h)])
        frf = load_frf(p)
    elif layout == "reim":
        p = _csv(tmp_path, "a.csv", "f_hz,re,im", [[f"{a:.6f}", f"{b.real:.9e}", f"{b.imag:.9e}"] for a, b in zip(f, h)])
        frf = load_frf(p)
    elif layout == "dbdeg":
        p = _csv(tmp_path, "a.csv", "freq,Magnitude (dB),Phase (deg)",
                 [[f"{a:.6f}", f"{20 * np.log10(abs(b)):.9f}", f"{np.degrees(np.angle(b)):.9f}"] for a, b in zip(f, h)])
        frf = load_frf(p)
    elif layout == "noheader":
        p = _csv(tmp_path, "a.txt", None, [[f"{a:.6f}", f"{20 * np.log10(abs(b)):.9f}", f"{np.degrees(np.angle(b)):.9f}"]
                                            for a, b in zip(f, h)], sep="\t")
        with pytest.raises(ValueError, match="--columns"):
            load_frf(p)
        frf = load_frf(p, columns="f_hz,mag_db,phase_deg")
    else:
        p = _csv(tmp_path, "a.csv", "f;G", [[f"{a:.6f}", f"{b.real:.9e}{b.imag:+.9e}i"] for a, b in zip(f, h)], sep=";")
        frf = load_frf(p)
    assert len(frf.f_hz) == len(F_HZ) and frf.ts_s is None
    np.testing.assert_allclose(frf.h, H, rtol=1e-6)
    _check_first_mode(frf)


def test_npz_in_hz_and_rad_s(tmp_path):
    np.savez(tmp_path / "a.npz", f_hz=F_HZ, h=H)
    _check_first_mode(load_frf(tmp_path / "a.npz"))
    np.savez(tmp_path / "b.npz", w=2 * np.pi * F_HZ, H=H)
    frf = load_frf(tmp_path / "b.npz")
    np.testing.assert_allclose(frf.f_hz, F_HZ, rtol=1e-12)


def test_mat_top_level_integer_rad_s_from_zero(tmp_path):
    w = np.arange(0, 25000, 1, dtype=np.int32)  # rad/s, integer, from 0, 25 000 points
    h = _response(w, seed=1)
    savemat(tmp_path / "a.mat", {"w": w.reshape(-1, 1), "H": h.reshape(1, -1)})
    frf = load_frf(tmp_path / "a.mat")
    assert frf.f_hz[0] == 0.0 and len(frf.f_hz) == 25000
    np.testing.assert_allclose(frf.f_hz, w / (2 * np.pi), rtol=1e-12)
    fit = _check_first_mode(frf)
    modal = fit_modal(frf, fit)
    got = {round(a, -1) for a, _, _ in modal.modes}
    assert {1400.0, 3100.0} <= got


@pytest.mark.parametrize("unit,scale", [("rad/s", 2 * np.pi), ("Hz", 1.0), (None, 2 * np.pi)])
def test_mat_frd_like_struct(tmp_path, unit, scale):
    f = F_HZ[1:]
    sys_ = {"Frequency": f * scale, "ResponseData": H[1:].reshape(1, 1, -1), "Ts": 0.0}
    if unit is not None:
        sys_["FrequencyUnit"] = unit
    savemat(tmp_path / "frd.mat", {"sys": sys_})
    frf = load_frf(tmp_path / "frd.mat")  # frd's default unit is rad/TimeUnit
    np.testing.assert_allclose(frf.f_hz, f, rtol=1e-12)
    _check_first_mode(frf)


def test_ambiguous_files_name_the_flag(tmp_path):
    savemat(tmp_path / "two.mat", {"f": F_HZ, "H": H, "H2": H * 2})
    with pytest.raises(ValueError, match="--resp-var"):
        load_frf(tmp_path / "two.mat")
    frf = load_frf(tmp_path / "two.mat", resp_var="H2")
    np.testing.assert_allclose(frf.h, 2 * H)
    savemat(tmp_path / "unit.mat", {"x": F_HZ, "H": H})
    with pytest.raises(ValueError, match="--freq-unit"):
        load_frf(tmp_path / "unit.mat")
    assert load_frf(tmp_path / "unit.mat", freq_unit="hz").f_hz[-1] == F_HZ[-1]
    np.savez(tmp_path / "ph.npz", f_hz=F_HZ[:40], mag_db=np.zeros(40), phase=np.linspace(-1, 0, 40))
    with pytest.raises(ValueError, match="--phase-unit"):
        load_frf(tmp_path / "ph.npz")
    frf = load_frf(tmp_path / "ph.npz", phase_unit="rad")
    assert np.angle(frf.h[0]) == pytest.approx(-1.0)
    (tmp_path / "x.xls").write_text("")
    with pytest.raises(ValueError, match="format"):
        load_frf(tmp_path / "x.xls")


def test_non_finite_points_are_dropped_and_duplicates_refused(tmp_path):
    h = H.copy()
    h[10] = np.nan
    np.savez(tmp_path / "a.npz", f_hz=F_HZ, h=h)
    frf = load_frf(tmp_path / "a.npz")
    assert len(frf.f_hz) == len(F_HZ) - 1 and frf.meta["dropped_points"] == 1
    np.savez(tmp_path / "d.npz", f_hz=np.r_[F_HZ, F_HZ[5]], h=np.r_[H, H[5]])
    with pytest.raises(ValueError, match="duplicate"):
        load_frf(tmp_path / "d.npz")


@pytest.mark.parametrize("suffix", ["csv", "npz", "mat"])
def test_writers_round_trip(tmp_path, suffix):
    frf = load_frf(_csv(tmp_path, "a.csv", "f_hz,re,im", [[f"{a:.9g}", f"{b.real:.12e}", f"{b.imag:.12e}"]
                                                           for a, b in zip(F_HZ[:2000], H[:2000])]))
    p = write_frf(tmp_path / f"out.{suffix}", frf)
    back = load_frf(p)
    np.testing.assert_allclose(back.f_hz, frf.f_hz, rtol=1e-8)
    np.testing.assert_allclose(back.h, frf.h, rtol=1e-7)

#!/usr/bin/env python3
"""Measured-response files for trying the importers and the fit: a multi-mode stage (first mode 500 Hz, xi 0.0125,
0.5 um/V; higher modes 1.4 kHz and 3.1 kHz), 1 % complex Gaussian noise, 0-4 kHz in 0.5 Hz steps, written as CSV
(f_hz, re, im), npz (f_hz, h) and a MATLAB frd-like struct (sys.Frequency in rad/s, sys.ResponseData 1x1xN).

    python scripts/synthetic_frf.py DIR
    mrairc-rt identify --file 0:DIR/multimode.csv --json     # likewise .npz, .mat
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
from scipy.io import savemat

S2, XI, WN = 0.5 * (2 * np.pi * 500) ** 2, 0.0125, 2 * np.pi * 500
MODES = ((1400.0, 0.01, 0.03), (3100.0, 0.015, 0.01))


def response(f_hz: np.ndarray, noise: float = 0.01, seed: int = 0) -> np.ndarray:
    s = 2j * np.pi * f_hz
    h = S2 / (s * s + 2 * XI * WN * s + WN * WN)
    for fm, xm, gm in MODES:
        wm = 2 * np.pi * fm
        h = h + gm * wm * wm / (s * s + 2 * xm * wm * s + wm * wm)
    rng = np.random.default_rng(seed)
    return h * (1 + noise * (rng.standard_normal(h.size) + 1j * rng.standard_normal(h.size)) / math.sqrt(2))


def main() -> int:
    d = Path(sys.argv[1] if len(sys.argv) > 1 else ".")
    d.mkdir(parents=True, exist_ok=True)
    f = np.arange(0.0, 4000.0, 0.5)
    h = response(f)
    with (d / "multimode.csv").open("w") as fh:
        fh.write("f_hz,re,im\n")
        for a, b in zip(f, h):
            fh.write(f"{a:.6f},{b.real:.9e},{b.imag:.9e}\n")
    np.savez(d / "multimode.npz", f_hz=f, h=h)
    savemat(d / "multimode.mat", {"sys": {"Frequency": 2 * np.pi * f, "ResponseData": h.reshape(1, 1, -1),
                                          "FrequencyUnit": "rad/s"}})
    print(f"wrote {d}/multimode.csv, .npz, .mat ({f.size} points)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Importers of measured frequency responses (a network analyser, MATLAB ``frd`` data, another tool): CSV,
NumPy ``.npz`` and MATLAB ``.mat`` (``scipy.io.loadmat``), all into a ``frf.Frf``. Offline code.

Forms recognised (by column or variable names; ambiguous cases are errors that name the flag to give):

* a complex response: one complex column/variable (CSV text like ``1.2-0.3j`` or ``(1.2-0.3j)``), or real and
  imaginary parts (``re``/``real``, ``im``/``imag``);
* magnitude and phase: magnitude in dB (``mag_db``, ``db``, ...) or linear (``mag``, ``abs``), phase in degrees
  or radians (``phase_deg``, ``phase_rad``; a bare ``phase`` is degrees when its range exceeds 2 pi, else the
  unit must be given);
* frequency in Hz or rad/s: by name (``f``, ``freq``, ``f_hz``, ``hz`` -> Hz; ``w``, ``omega``, ``w_rad_s``,
  ``rad`` -> rad/s), by a unit variable (MATLAB frd: ``FrequencyUnit`` / ``Units`` = 'rad/s', 'rad/TimeUnit',
  'Hz'), else ``freq_unit``. An frd's ``Frequency`` without a unit is rad/s (MATLAB's default, rad/TimeUnit).
* MATLAB files: top-level variables, or the fields of one struct (e.g. ``sys.Frequency``,
  ``sys.ResponseData`` of an frd converted with ``struct(sys)``, 1 x 1 x N response arrays squeezed).
  Integer frequency vectors are converted; non-finite points are dropped; a 0 Hz point is kept (a DC gain);
  frequencies are sorted, duplicates refused.

Explicit names (``freq_var``, ``resp_var``, ``mag_var``, ``phase_var``, ``re_var``, ``im_var``) override the
detection. ``load_frf(path, ...)`` dispatches on the suffix (or ``fmt``).
"""

from __future__ import annotations

import csv
import io
import math
import re
from pathlib import Path

import numpy as np

from mrairc_rt.ident.frf import Frf

FREQ_HZ_NAMES = ("f_hz", "freq_hz", "frequency_hz", "hz", "f", "freq", "frequency", "frequencies")
FREQ_RAD_NAMES = ("w_rad_s", "omega_rad_s", "w", "omega", "rad_s", "w_rad", "rad")
FREQ_FRD_NAMES = ("frequency",)  # MATLAB frd: rad/TimeUnit unless a unit says otherwise
RESP_NAMES = ("h", "g", "resp", "response", "responsedata", "frf", "tf", "h_um_per_v", "g_um_per_v", "data")
MAG_DB_NAMES = ("mag_db", "magnitude_db", "db", "gain_db", "amplitude_db")
MAG_LIN_NAMES = ("mag", "magnitude", "abs", "amplitude", "gain")
PHASE_DEG_NAMES = ("phase_deg", "phase_degrees", "deg", "angle_deg")
PHASE_RAD_NAMES = ("phase_rad", "phase_radians", "angle_rad")
PHASE_NAMES = ("phase", "angle", "arg")
RE_NAMES = ("re", "real", "h_re", "real_part")
IM_NAMES = ("im", "imag", "h_im", "imag_part", "imaginary")
UNIT_NAMES = ("frequencyunit", "units", "unit", "freq_unit", "frequency_unit")


def _norm(name: str) -> str:
    n = name.strip().lower()
    n = re.sub(r"[\s\-\[\]()/\.]+", "_", n).strip("_")
    return n


def _unit_from(text: str) -> str | None:
    t = str(text).strip().lower().replace(" ", "")
    if t in ("hz", "1/s"):
        return "hz"
    if t.startswith("rad"):
        return "rad/s"
    return None


def _pick(names: dict[str, str], wanted: tuple[str, ...]) -> list[str]:
    return [orig for norm, orig in names.items() if norm in wanted]


class _Detect:
    """Find frequency and response among named 1-D arrays (shared by CSV, npz and mat)."""

    def __init__(self, arrays: dict[str, np.ndarray], where: str, unit_hint: str | None = None) -> None:
        self.arrays = arrays
        self.where = where
        self.unit_hint = unit_hint
        self.names = {_norm(k): k for k in arrays}

    def err(self, msg: str) -> ValueError:
        return ValueError(f"{self.where}: {msg} (variables: {', '.join(self.arrays) or 'none'})")

    def one(self, wanted: tuple[str, ...], what: str, flag: str, required: bool = True) -> str | None:
        c = _pick(self.names, wanted)
        if len(c) > 1:
            raise self.err(f"several candidates for the {what} ({', '.join(c)}): name it with {flag}")
        if not c and required:
            raise self.err(f"no {what} found: name it with {flag}")
        return c[0] if c else None

    def frequency(self, freq_var: str | None, freq_unit: str | None) -> tuple[np.ndarray, str]:
        if freq_var is None:
            hz = _pick(self.names, FREQ_HZ_NAMES)
            rad = _pick(self.names, FREQ_RAD_NAMES)
            frd = [k for k in hz if _norm(k) in FREQ_FRD_NAMES]
            c = hz + rad
            if len(c) != 1:
                # the one real vector beside a complex one
                reals = [k for k, v in self.arrays.items() if not np.iscomplexobj(v) and v.ndim == 1 and v.size > 1]
                if len(c) == 0 and len(reals) == 1:
                    c = reals
                else:
                    raise self.err(f"{'several' if c else 'no'} frequency vector{'s' if c else ''} "
                                   f"{'(' + ', '.join(c) + ')' if c else ''}: name it with --freq-var")
            freq_var = c[0]
            named_unit = ("rad/s" if freq_var in rad else
                          (None if freq_var in frd else ("hz" if freq_var in hz else None)))
        else:
            if freq_var not in self.arrays:
                raise self.err(f"--freq-var {freq_var!r} not found")
            named_unit = None
        unit = freq_unit or self.unit_hint or named_unit
        if unit is None and _norm(freq_var) in FREQ_FRD_NAMES:
            unit = "rad/s"  # MATLAB frd's default rad/TimeUnit
        if unit is None:
            raise self.err(f"the unit of {freq_var!r} is not known: give --freq-unit hz or rad/s")
        unit = {"hz": "hz", "rad/s": "rad/s", "rad_s": "rad/s"}.get(unit.lower(), None) or _unit_from(unit)
        if unit is None:
            raise self.err(f"frequency unit {freq_unit!r}: use hz or rad/s")
        f = np.asarray(self.arrays[freq_var]).astype(float).ravel()
        return (f if unit == "hz" else f / (2 * math.pi)), f"{freq_var} [{unit}]"

    def response(self, resp_var, mag_var, phase_var, re_var, im_var, mag_unit, phase_unit) -> tuple[np.ndarray, str]:
        A = self.arrays
        if resp_var is not None:
            if resp_var not in A:
                raise self.err(f"--resp-var {resp_var!r} not found")
            return np.asarray(A[resp_var]).astype(complex).ravel(), resp_var
        if mag_var is None and re_var is None:
            named = [k for k, v in A.items() if np.iscomplexobj(v) and v.size > 1]
            if len(named) == 1:
                return np.asarray(A[named[0]]).astype(complex).ravel(), named[0]
            if len(named) > 1:
                raise self.err(f"several complex responses ({', '.join(named)}): name one with --resp-var")
            re_var = self.one(RE_NAMES, "real part", "--re-var", required=False)
            im_var = self.one(IM_NAMES, "imaginary part", "--im-var", required=False)
            if re_var is None or im_var is None:
                re_var = im_var = None
                mag_db = _pick(self.names, MAG_DB_NAMES)
                mag_lin = _pick(self.names, MAG_LIN_NAMES)
                if len(mag_db) + len(mag_lin) != 1:
                    raise self.err("no complex response, real/imaginary pair or single magnitude found: name "
                                   "them with --resp-var, --re-var/--im-var or --mag-var/--phase-var")
                mag_var = (mag_db + mag_lin)[0]
                mag_unit = mag_unit or ("db" if mag_db else "linear")
        if re_var is not None:
            if im_var is None or re_var not in A or im_var not in A:
                raise self.err("--re-var and --im-var must both name variables")
            return (np.asarray(A[re_var], float).ravel() + 1j * np.asarray(A[im_var], float).ravel(),
                    f"{re_var} + j {im_var}")
        if mag_var not in A:
            raise self.err(f"--mag-var {mag_var!r} not found")
        if mag_unit is None:
            mag_unit = "db" if _norm(mag_var) in MAG_DB_NAMES or "db" in _norm(mag_var) else None
        if mag_unit is None:
            raise self.err(f"is {mag_var!r} in dB or linear? give --mag-unit db or linear")
        if phase_var is None:
            c = _pick(self.names, PHASE_DEG_NAMES + PHASE_RAD_NAMES + PHASE_NAMES)
            if len(c) != 1:
                raise self.err(f"{'several' if c else 'no'} phase columns: name it with --phase-var")
            phase_var = c[0]
        if phase_var not in A:
            raise self.err(f"--phase-var {phase_var!r} not found")
        ph = np.asarray(A[phase_var], float).ravel()
        if phase_unit is None:
            n = _norm(phase_var)
            phase_unit = ("deg" if n in PHASE_DEG_NAMES or "deg" in n else
                          "rad" if n in PHASE_RAD_NAMES or "rad" in n else None)
        if phase_unit is None:
            finite = ph[np.isfinite(ph)]
            if finite.size and np.max(np.abs(finite)) > 2 * math.pi + 1e-9:
                phase_unit = "deg"
            else:
                raise self.err(f"is {phase_var!r} in degrees or radians (every value within 2 pi)? give "
                               f"--phase-unit deg or rad")
        mag = np.asarray(A[mag_var], float).ravel()
        mag = 10 ** (mag / 20) if mag_unit.lower() == "db" else mag
        rad = np.deg2rad(ph) if phase_unit.lower().startswith("deg") else ph
        return mag * np.exp(1j * rad), f"{mag_var} [{mag_unit}], {phase_var} [{phase_unit}]"


def _finish(f: np.ndarray, h: np.ndarray, where: str, source: str) -> Frf:
    if f.shape != h.shape:
        raise ValueError(f"{where}: frequency ({f.size}) and response ({h.size}) differ in length")
    ok = np.isfinite(f) & np.isfinite(h)
    dropped = int(f.size - np.count_nonzero(ok))
    f, h = f[ok], h[ok]
    if np.any(f < 0):
        raise ValueError(f"{where}: negative frequencies")
    order = np.argsort(f, kind="stable")
    f, h = f[order], h[order]
    if np.any(np.diff(f) == 0):
        raise ValueError(f"{where}: duplicate frequencies")
    if f.size < 8:
        raise ValueError(f"{where}: only {f.size} finite points")
    return Frf(f, h, None, None, 1, None, 0, source=source, meta={"file": where, "dropped_points": dropped})


def _opts(kw: dict) -> dict:
    keys = ("freq_var", "resp_var", "mag_var", "phase_var", "re_var", "im_var", "freq_unit", "mag_unit", "phase_unit")
    bad = set(kw) - set(keys)
    if bad:
        raise TypeError(f"unknown importer options {sorted(bad)}")
    return {k: kw.get(k) for k in keys}


def _from_arrays(arrays: dict, where: str, kind: str, unit_hint: str | None = None, **kw) -> Frf:
    o = _opts(kw)
    d = _Detect(arrays, where, unit_hint)
    f, fdesc = d.frequency(o["freq_var"], o["freq_unit"])
    h, hdesc = d.response(o["resp_var"], o["mag_var"], o["phase_var"], o["re_var"], o["im_var"], o["mag_unit"],
                          o["phase_unit"])
    return _finish(f, h, where, f"{kind}: {fdesc}; {hdesc}")


# ---- CSV ------------------------------------------------------------------------------------------------------
_CPLX = re.compile(r"[0-9.][ij]$")


def _parse_complex(s: str) -> complex:
    t = s.strip().replace(" ", "")
    if t.startswith("(") and t.endswith(")"):
        t = t[1:-1]
    if t.endswith("i") and _CPLX.search(t):
        t = t[:-1] + "j"  # MATLAB's 1.2-0.3i
    return complex(t)


def read_csv(path: str | Path, columns: str | None = None, **kw) -> Frf:
    """A CSV (comma, semicolon, tab or whitespace separated; ``#`` comments) with a header row naming the columns,
    or ``columns`` ("f_hz,re,im", "w,h", "f,mag_db,phase_deg", ...) naming them when there is no header."""
    p = Path(path)
    lines = [ln for ln in p.read_text().splitlines() if ln.strip() and not ln.lstrip().startswith(("#", "%"))]
    if not lines:
        raise ValueError(f"{p}: no data")
    try:
        dialect = csv.Sniffer().sniff(lines[0], delimiters=",;\t ")
        delim = dialect.delimiter
    except csv.Error:
        delim = ","
    rows = [[c.strip() for c in r if c.strip() != ""] for r in csv.reader(io.StringIO("\n".join(lines)),
                                                                          delimiter=delim)]

    def numeric(cell: str) -> bool:
        try:
            _parse_complex(cell)
            return True
        except ValueError:
            return False

    if columns is not None:
        header = [c.strip() for c in columns.split(",")]
        body = rows[1:] if not all(numeric(c) for c in rows[0]) else rows
    elif not all(numeric(c) for c in rows[0]):
        header, body = rows[0], rows[1:]
    else:
        raise ValueError(f"{p}: no header row: name the columns with --columns (e.g. f_hz,re,im or "
                         f"f_hz,mag_db,phase_deg)")
    if any(len(r) != len(header) for r in body):
        raise ValueError(f"{p}: every row must have {len(header)} columns ({', '.join(header)})")
    arrays = {}
    for j, name in enumerate(header):
        col = [r[j] for r in body]
        vals = [_parse_complex(c) for c in col]
        arr = np.array(vals, complex)
        is_cplx = bool(np.any(arr.imag != 0)) or any(_CPLX.search(c.strip().strip("()").lower()) for c in col)
        arrays[name] = arr if is_cplx else arr.real
    return _from_arrays(arrays, str(p), "csv", **kw)


# ---- npz ------------------------------------------------------------------------------------------------------
def read_npz(path: str | Path, **kw) -> Frf:
    p = Path(path)
    with np.load(p, allow_pickle=False) as z:
        arrays = {k: np.asarray(z[k]) for k in z.files}
    hint = None
    for k in list(arrays):
        if _norm(k) in UNIT_NAMES:
            hint = _unit_from(str(arrays.pop(k)))
    arrays = {k: np.squeeze(v) for k, v in arrays.items() if np.squeeze(v).ndim == 1}
    return _from_arrays(arrays, str(p), "npz", unit_hint=hint, **kw)


# ---- mat ------------------------------------------------------------------------------------------------------
def read_mat(path: str | Path, struct_var: str | None = None, **kw) -> Frf:
    """A MATLAB file (v4 to v7.2; v7.3/HDF5 files need conversion): top-level variables, or the fields of one
    struct (``struct_var``, detected when it is the only struct)."""
    from scipy.io import loadmat  # noqa: PLC0415

    p = Path(path)
    try:
        m = loadmat(p, squeeze_me=True, struct_as_record=False, mat_dtype=False)
    except NotImplementedError as e:
        raise ValueError(f"{p}: MATLAB v7.3 (HDF5) files are not read; save with -v7 or export the vectors") from e
    top = {k: v for k, v in m.items() if not k.startswith("__")}
    structs = {k: v for k, v in top.items() if hasattr(v, "_fieldnames")}
    if struct_var is not None:
        if struct_var not in structs:
            raise ValueError(f"{p}: --struct-var {struct_var!r} is not a struct here (structs: "
                             f"{', '.join(structs) or 'none'})")
        src = {f: getattr(structs[struct_var], f) for f in structs[struct_var]._fieldnames}
        where = f"{p}:{struct_var}"
    else:
        vecs = {k: v for k, v in top.items() if isinstance(v, np.ndarray) and np.squeeze(v).ndim == 1}
        if len(vecs) >= 2 or not structs:
            src, where = top, str(p)
        elif len(structs) == 1:
            (name, st), = structs.items()
            src = {f: getattr(st, f) for f in st._fieldnames}
            where = f"{p}:{name}"
        else:
            raise ValueError(f"{p}: several structs ({', '.join(structs)}): name one with --struct-var")
    hint = None
    arrays = {}
    for k, v in src.items():
        if _norm(k) in UNIT_NAMES and isinstance(v, str):
            hint = _unit_from(v)
            continue
        if isinstance(v, np.ndarray) and v.dtype.kind in "biufc":
            a = np.squeeze(v)
            if a.ndim == 1 and a.size > 1:
                arrays[k] = a
    return _from_arrays(arrays, where, "mat", unit_hint=hint, **kw)


def load_frf(path: str | Path, fmt: str | None = None, **kw) -> Frf:
    """A measured response from ``path``: ``fmt`` csv | npz | mat (default: the suffix). ``kw``: the names and
    units above (``freq_var``, ``resp_var``, ..., ``freq_unit``), plus ``columns`` (CSV) / ``struct_var`` (mat)."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"response file not found: {p}")
    kind = (fmt or p.suffix.lstrip(".")).lower()
    if kind in ("csv", "txt", "tsv", "dat"):
        return read_csv(p, **kw)
    if kind == "npz":
        return read_npz(p, **{k: v for k, v in kw.items() if k not in ("columns", "struct_var")})
    if kind == "mat":
        return read_mat(p, **{k: v for k, v in kw.items() if k != "columns"})
    raise ValueError(f"{p}: unknown format {kind!r} (csv, npz or mat; or give --format)")


# ---- writers (export a measured or identified response) ------------------------------------------------------
def write_frf(path: str | Path, frf: Frf) -> Path:
    """Write ``frf`` (valid bins) as CSV (f_hz, re, im, coherence), npz (f_hz, h, coherence) or mat (f_hz, h)."""
    p = Path(path)
    v = frf.valid
    f, h = frf.f_hz[v], frf.h[v]
    coh = frf.coherence[v] if frf.coherence is not None else np.ones_like(f)
    kind = p.suffix.lstrip(".").lower()
    if kind == "csv":
        with p.open("w") as fh:
            fh.write(f"# {frf.source}\nf_hz,re,im,coherence\n")
            for a, b, c in zip(f, h, coh):
                fh.write(f"{a:.9g},{b.real:.9g},{b.imag:.9g},{c:.6f}\n")
    elif kind == "npz":
        np.savez(p, f_hz=f, h=h, coherence=coh)
    elif kind == "mat":
        from scipy.io import savemat  # noqa: PLC0415

        savemat(p, {"f_hz": f, "h": h, "coherence": coh})
    else:
        raise ValueError(f"{p}: write .csv, .npz or .mat")
    return p

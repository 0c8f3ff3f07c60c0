"""The figures of mrairc_rt.study.plots are written, are PNGs and are not blank (runs the real reproduction, ~3 s,
plus the figures' own re-simulations)."""

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from matplotlib.image import imread  # noqa: E402

from mrairc_rt.config import load_config  # noqa: E402
from mrairc_rt.study.plots import write_plots  # noqa: E402
from mrairc_rt.study.reproduce import reproduce  # noqa: E402

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
NAMES = ("bode_presets.png", "bode_closed_loop.png", "fig6_convergence.png", "fig7_raster_1000g.png", "fig9_grid.png")


@pytest.fixture(scope="module")
def cfg():
    return load_config()


@pytest.fixture(scope="module")
def res(cfg):
    return reproduce(cfg, quiet=True)


@pytest.fixture(scope="module")
def written(cfg, res, tmp_path_factory):
    out = tmp_path_factory.mktemp("figs")
    return out, write_plots(cfg, res, out)


def test_returns_the_four_paths(written):
    out, paths = written
    assert sorted(p.name for p in paths) == sorted(NAMES)
    assert all(p.parent == out for p in paths)


@pytest.mark.parametrize("name", NAMES)
def test_png_is_valid_and_not_blank(written, name):
    out, _ = written
    p = out / name
    assert p.is_file()
    data = p.read_bytes()
    assert data[:8] == PNG_MAGIC
    assert len(data) > 10_000
    img = imread(p)
    assert img.ndim == 3 and img.shape[0] > 300 and img.shape[1] > 300
    assert float(np.std(img[..., :3])) > 0.0


def test_oracle_entries_and_fronts_are_drawn_when_present(cfg, res, tmp_path):
    # an "oracle" list is optional; with one the grid figure still renders, and with fronts a fifth figure of the
    # per-cell MAX/RMS fronts is written (values here are arbitrary: a figure test, not a results test)
    cell = {(r["freq_hz"], r["load_g"]): r for r in res["grid"] if r["controller"] == "irc"}
    ora = [{"freq_hz": f, "load_g": g, "rms_um": r["rms_um"], "max_um": r["max_um"],
            "max_oracle": {"rms_um": 2 * r["rms_um"], "max_um": 0.5 * r["max_um"]},
            "front": [{"max_um": r["max_um"] * (0.5 + 0.1 * k), "rms_um": r["rms_um"] * (2.0 - 0.2 * k)}
                      for k in range(5)],
            "schedules": {"rms": {"stable": True, "rms_um": r["rms_um"], "max_um": r["max_um"]}}}
           for (f, g), r in cell.items()]
    paths = write_plots(cfg, dict(res, oracle=ora), tmp_path / "with_oracle")
    assert sorted(p.name for p in paths) == sorted(NAMES + ("fig9_fronts.png",))
    assert all(p.read_bytes()[:8] == PNG_MAGIC for p in paths)
    img = imread(tmp_path / "with_oracle" / "fig9_fronts.png")
    assert img.shape[0] > 300 and float(np.std(img[..., :3])) > 0.0
    # without fronts (e.g. an older result) the four figures only
    plain = [{k: o[k] for k in ("freq_hz", "load_g", "rms_um", "max_um")} for o in ora]
    assert sorted(p.name for p in write_plots(cfg, dict(res, oracle=plain), tmp_path / "plain")) == sorted(NAMES)


def test_clear_error_without_matplotlib(cfg, res, tmp_path, monkeypatch):
    import sys

    for m in ("matplotlib", "matplotlib.figure", "matplotlib.backends.backend_agg", "matplotlib.patches"):
        monkeypatch.setitem(sys.modules, m, None)
    with pytest.raises(RuntimeError, match=r"matplotlib is not installed: pip install 'mrairc-rt\[plots\]'"):
        write_plots(cfg, res, tmp_path)

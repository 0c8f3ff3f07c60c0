"""scripts/load_step.py against the real daemon (SIL, lockstep): a live load step during a raster scan, for
IRC and MRAIRC, with the figure. No wall-clock timing is asserted (the step is timed from telemetry)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.integration
ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "load_step.py"


def run_script(d, *args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args, "--command-endpoint", d.command_endpoint,
                           "--telemetry-endpoint", d.telemetry_endpoint], capture_output=True, text=True,
                          timeout=timeout, cwd=str(ROOT))


def test_load_step_json_and_figure(daemon, tmp_path):
    png = tmp_path / "x.png"
    out = run_script(daemon, "--freq-hz", "10", "--periods", "12", "--step-at-s", "0.5", "--from-g", "0",
                     "--to-g", "1000", "--controllers", "irc,mrairc", "--json", "--out", str(png))
    assert out.returncode == 0, out.stderr
    d = json.loads(out.stdout)
    assert set(d["controllers"]) == {"irc", "mrairc"}

    # the figure: a real PNG with something drawn on it
    assert png.is_file() and png.stat().st_size > 20_000
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    from matplotlib.image import imread  # noqa: PLC0415

    img = imread(str(png))
    assert img.shape[0] > 400 and img.shape[1] > 400 and float(np.std(img[..., :3])) > 0.05

    for name, r in d["controllers"].items():
        keys = {"rms_before_um", "rms_after_um", "max_after_um", "kd_before", "kd_after", "kt_before", "kt_after",
                "samples", "gaps"}
        assert keys <= set(r), (name, sorted(r))
        assert r["finished"] and r["samples"] > 0 and r["samples"] == r["samples_expected"], r
        assert r["gaps"] == 0 and r["missing"] == 0 and r["contiguous"], r
        assert r["load_g_end"] == 1000.0
        (step,) = r["steps"]
        # sent once a received sample had reached 0.5 s of scan time, and in effect soon after (bounded by the
        # daemon's sequence number right after the reply)
        assert 0.5 <= step["sent_after_s"] < step["applied_by_s"] < 0.5 + 0.5, step
        assert step["load_g_status"] == 1000.0
        for k in ("rms_before_um", "rms_after_um", "max_after_um"):
            assert r[k] is not None and 0.0 < r[k] < 1.0, (name, k, r[k])
        assert r["max_after_um"] >= r["rms_after_um"]
    irc, mr = d["controllers"]["irc"], d["controllers"]["mrairc"]
    # IRC has fixed gains; MRAIRC's adaptive gains move after the step
    assert irc["kd_after"] == irc["kd_before"] and irc["kt_after"] == irc["kt_before"]
    assert mr["kd_after"] != mr["kd_before"]
    assert abs(mr["kd_after"] - mr["kd_before"]) / mr["kd_before"] > 1e-3, mr
    # the script puts the daemon's load back
    assert daemon.client().status()["load_g"] == 0.0


def test_load_step_refused_set_load_exits_2(make_daemon, tmp_path):
    # the daemon refuses a load outside the envelope mid-scan: the script stops the scan, says why, exits 2
    d = make_daemon(config=ROOT / "configs" / "dspace-emulated.yaml")
    d.client().wait_ready()
    png = tmp_path / "x.png"
    out = run_script(d, "--periods", "12", "--step-at-s", "0.5", "--to-g", "1600", "--out", str(png))
    assert out.returncode == 2, (out.stdout, out.stderr)
    assert "refused set_load" in out.stderr and "1600" in out.stderr, out.stderr
    assert "Traceback" not in out.stderr
    assert not png.exists()
    assert d.client().status()["scan"] is None

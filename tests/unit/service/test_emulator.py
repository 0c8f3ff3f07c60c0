"""``mrairc-rt emulator`` in-process (its registers in a tmp file, no child process, no socket): the JSON lines, the
registers while it runs, the file removed at exit, the refusals."""

from __future__ import annotations

import json
import threading
import time

from hal import shm
from mrairc_rt.cli import main


def test_emulator_serves_the_registers_and_removes_them_at_exit(tmp_path, capsys):
    path = tmp_path / "board"
    seen = {}

    def watch():  # the registers while it runs, as a driver would see them
        t_end = time.monotonic() + 20
        while time.monotonic() < t_end and "snap" not in seen:
            try:
                r = shm.Registers.attach(path)
            except shm.BoardError:
                time.sleep(0.005)
                continue
            time.sleep(0.05)
            seen["snap"] = r.snapshot()
            r.close()

    t = threading.Thread(target=watch)
    t.start()
    rc = main(["emulator", "--shm-name", str(path), "--seconds", "0.3", "--set", "hal.sil.initial_u_v=14.0",
               "--period-us", "500"])
    t.join()
    out = [json.loads(ln) for ln in capsys.readouterr().out.splitlines()]
    assert rc == 0 and [d["event"] for d in out] == ["ready", "exit"]
    assert out[0]["path"] == str(path) and out[0]["period_ns"] == 500_000
    s = seen["snap"]
    assert s["emu_state"] == shm.RUNNING and s["emu_ticks"] > 0 and s["emu_period_ns"] == 500_000
    assert abs(s["y_true_um"] - 14.0 * 1.198e6 / 1.673e6) < 0.01  # settled at the initial drive (Eq. 1's DC gain)
    assert out[1]["emu_ticks"] >= s["emu_ticks"] and out[1]["wd_trips"] == 0
    assert not path.exists()


def test_emulator_refuses_a_name_that_is_served_and_bad_flags(tmp_path, capsys):
    path = tmp_path / "board"
    from mrairc_rt.plant.emulator import PiezoStage
    from mrairc_rt.plant.models import EQ1

    live = shm.BoardEmulator(path, PiezoStage(EQ1, 1e-4), 1e-4)  # this process: alive
    live.regs.q[shm.EMU_PID] = 1  # as if another live process served it
    try:
        assert main(["emulator", "--shm-name", str(path), "--seconds", "0.1"]) == 2
        assert "running there already" in capsys.readouterr().err
    finally:
        live.close()
    assert main(["emulator", "--shm-name", str(path), "--seconds", "0"]) == 2
    assert main(["emulator", "--shm-name", str(path), "--period-us", "0.1"]) == 2
    assert main(["emulator", "--set", "hal.sil.load_g=5000"]) == 2
    assert "bad configuration" in capsys.readouterr().err

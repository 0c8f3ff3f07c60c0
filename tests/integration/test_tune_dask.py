"""The tuner on a local Dask distributed cluster (loopback): the same code path as local processes, the same
result for the same seed."""

import socket

import pytest

from mrairc_rt.config import load_config
from mrairc_rt.study.tune import tune

distributed = pytest.importorskip("dask.distributed")

TINY = dict(n_random=1, seed=3, quiet=True, oracle_grid=3, oracle_evals=3,
            candidates={"tau_s": (0.1, 0.4), "gain_slew_s": (0.02,), "hysteresis": (0.1,)},
            grid=((10.0, 1000.0),))


def test_tune_on_a_local_dask_cluster_matches_local_processes(tmp_path):
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        res_dask = tune(load_config(), tmp_path / "dask.yaml", scheduler=cluster.scheduler_address, **TINY)
    res_local = tune(load_config(), tmp_path / "local.yaml", workers=2, **TINY)
    assert res_dask["scheduler"].startswith("tcp://127.0.0.1")
    assert res_dask["best"] == res_local["best"]
    assert [t["worst_ratio"] for t in res_dask["table"]] == [t["worst_ratio"] for t in res_local["table"]]


def test_an_unreachable_scheduler_is_a_clear_error_not_a_traceback(monkeypatch):
    """issue 12 rough edge 4: --scheduler at a dead port ended in a traceback after 30 s."""
    from mrairc_rt.study import tune

    monkeypatch.setattr(tune, "SCHEDULER_TIMEOUT_S", 1.0)
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(tune.SchedulerUnreachable, match=f"--scheduler tcp://127.0.0.1:{port}: no Dask scheduler"):
        tune.make_executor(f"tcp://127.0.0.1:{port}", 1)

"""The tuner on a local Dask distributed cluster (loopback): the same code path as local processes, the same
result for the same seed."""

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

"""The sweep's engines give the same rows: in process, local process pool, Dask LocalCluster and
an existing Dask scheduler; every worker runs BLAS single-threaded and loads no ROS."""
import os
from pathlib import Path

import pytest

from backlash_tools.sweep import plan_from_dict
from backlash_tools.sweeprun import StopRequest, dask_engine, execute, pool_engine, serial_engine

from test_sweep import read_csv, spec


def facts(results):
    return {r["worker"]["pid"]: r["worker"] for r in results}


def test_pool_workers_are_single_threaded_and_rosless(monkeypatch):
    # the workers limit BLAS themselves, also where the environment asks for more threads
    for v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        monkeypatch.setenv(v, "2")
    plan = plan_from_dict(spec())
    res = list(pool_engine((plan.task(r) for r in plan.run_ids()), 2))
    assert sorted(r["run"] for r in res) == list(range(8))
    f = facts(res)
    assert os.getpid() not in f and 1 <= len(f) <= 2
    assert all(v["blas_threads"] == 1 and v["ros"] == [] for v in f.values()), f


def test_serial_engine_runs_here():
    plan = plan_from_dict(spec(grid={"plant.J_l": [4e-3]}, samples=1))
    res = list(serial_engine(plan.task(r) for r in plan.run_ids()))
    assert [r["run"] for r in res] == [0, 1] and set(facts(res)) == {os.getpid()}


def test_a_stop_request_raises_at_once_or_at_the_engines_next_poll():
    import multiprocessing as mp
    import signal
    with pytest.raises(KeyboardInterrupt):
        StopRequest()(signal.SIGTERM, None)            # the serial engine: raised inside the run
    plan = plan_from_dict(spec())
    stop = StopRequest(defer=True)
    engine = pool_engine((plan.task(r) for r in plan.run_ids()), 2, stop=stop)
    first = next(engine)
    stop(signal.SIGTERM, None)                          # deferred: noted, nothing raised here
    assert stop.requested
    with pytest.raises(KeyboardInterrupt):
        for _ in engine:                                # the runs already done may still come
            pass
    assert first["run"] in range(8) and mp.active_children() == []   # the pool was shut down


@pytest.mark.slow
def test_same_rows_in_process_on_the_pool_and_on_dask(tmp_path):
    from distributed import LocalCluster
    plan = plan_from_dict(spec())
    outs = {}
    for name, kw in (("serial", dict(workers=1)), ("pool", dict(workers=2)),
                     ("dask-local", dict(workers=2, dask="local"))):
        res = execute(plan, tmp_path / name, progress=False, **kw)
        assert res["ran"] == 8, name
        outs[name] = tmp_path / name / "results.csv"
    # an existing scheduler, as on a cluster (here one started by the test)
    with LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None) as cluster:
        res = execute(plan, tmp_path / "dask-address", dask=cluster.scheduler_address, progress=False)
        assert res["ran"] == 8
        outs["dask-address"] = tmp_path / "dask-address" / "results.csv"
    ref = read_csv(outs["serial"])
    assert len(ref) == 8
    for name, path in outs.items():
        rows = read_csv(path)
        for a, b in zip(ref, rows):
            assert a == b, (name, a["run"])
        assert path.read_bytes() == outs["serial"].read_bytes(), name


@pytest.mark.slow
def test_dask_workers_are_single_threaded_and_rosless():
    plan = plan_from_dict(spec(grid={"plant.J_l": [4e-3]}))
    res = list(dask_engine((plan.task(r) for r in plan.run_ids()), "local", 2))
    assert sorted(r["run"] for r in res) == [0, 1, 2, 3]
    f = facts(res)
    assert os.getpid() not in f
    assert all(v["blas_threads"] == 1 and v["ros"] == [] for v in f.values()), f


def test_dask_batches_only_many_runs_per_worker():
    from backlash_tools.sweeprun import dask_chunk
    assert dask_chunk(8, 2) == 1 and dask_chunk(200, 2) == 3 and dask_chunk(10_000, 2) == 16
    assert dask_chunk(10_000, 64) == 4 and dask_chunk(0, 2) == 1


@pytest.mark.slow
def test_dask_batched_runs_give_the_same_rows(tmp_path):
    plan = plan_from_dict(spec())
    res = list(dask_engine((plan.task(r) for r in plan.run_ids()), "local", 1, n_todo=8 * 32 * 4))
    assert sorted(r["run"] for r in res) == list(range(8))
    serial = {r["run"]: r["metrics"] for r in serial_engine(plan.task(r) for r in plan.run_ids())}
    assert {r["run"]: r["metrics"] for r in res} == serial

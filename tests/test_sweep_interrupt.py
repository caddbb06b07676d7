"""Ctrl-C in the middle of a sweep (SIGINT to the whole process group, as a terminal sends it):
exit 130, a journal of the finished runs, no process left behind; the same command finishes the
rest without redoing them, and the result is the uninterrupted sweep's."""
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from backlash_tools.sweep import load_spec
from backlash_tools.sweeprun import execute

from test_sweep import spec, write

pytestmark = pytest.mark.slow


def live_in_session(sid: int) -> list:
    """(pid, state, cmdline) of the live (not zombie) processes of session ``sid``."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            st = (d / "stat").read_text().rsplit(")", 1)[1].split()
            if int(st[3]) == sid and st[0] != "Z":
                out.append((int(d.name), st[0], (d / "cmdline").read_bytes()[:120]))
        except (OSError, IndexError, ValueError):
            pass
    return out


@pytest.mark.parametrize("engine,how", [([], "ctrl-c"), (["--dask", "local"], "ctrl-c"), ([], "sigterm")],
                         ids=["pool", "dask-local", "pool-sigterm"])
def test_ctrl_c_leaves_a_resumable_sweep_and_no_process(tmp_path, engine, how):
    """Ctrl-C: SIGINT to the whole process group; sigterm: SIGTERM to the sweep process alone."""
    # 40 points x 2 set-ups of 0.2 s (reversal and load step): a few seconds on two workers
    data = spec(set={"controller_model": {}, "duration": 0.2}, grid={"plant.J_l": [3.2e-3, 3.6e-3, 4.0e-3, 4.4e-3, 4.8e-3]},
                samples=8, random={"plant.c": {"uniform": [1.415e4, 2.628e4]}})
    f = write(tmp_path, data)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "backlash_tools.cli", "sweep", str(f), "--out", str(out), "--workers", "2"]
    p = subprocess.Popen(cmd + engine, start_new_session=True, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    journal = out / "runs.jsonl"
    t0 = time.monotonic()
    try:
        while not (journal.exists() and len(journal.read_text().splitlines()) >= 4):
            assert p.poll() is None, p.communicate()
            assert time.monotonic() - t0 < 120
            time.sleep(0.02)
        if how == "ctrl-c":
            os.killpg(p.pid, signal.SIGINT)
        else:
            os.kill(p.pid, signal.SIGTERM)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    assert p.returncode == 130, err
    assert "Traceback" not in err, err
    m = re.search(r"interrupted: (\d+) of 80 runs done", err)
    assert m, err
    done = int(m.group(1))
    assert 4 <= done < 80 and len(journal.read_text().splitlines()) == done
    deadline = time.monotonic() + 10
    while live_in_session(p.pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert live_in_session(p.pid) == []
    assert len((out / "results.csv").read_text().splitlines()) == done + 1     # the partial table
    # the same command finishes the rest and redoes nothing
    q = subprocess.run(cmd + engine + ["--no-progress"], capture_output=True, text=True, timeout=300)
    assert q.returncode == 0, q.stderr
    assert f"({80 - done} run now, {done} already done)" in q.stdout
    ref = tmp_path / "ref"
    execute(load_spec(f), ref, workers=1, progress=False)
    assert (out / "results.csv").read_bytes() == (ref / "results.csv").read_bytes()


def test_a_local_worker_drops_only_the_heartbeat_that_finds_the_scheduler_closed(caplog):
    """(What a LocalCluster worker printed, with a traceback, when Ctrl-C closed the scheduler
    during its heartbeat: seen once in the full suite.)"""
    import logging

    from backlash_tools.sweeprun import quiet_local_worker
    log = logging.getLogger("distributed.worker")
    before = list(log.filters)
    try:
        quiet_local_worker()
        with caplog.at_level(logging.ERROR, logger="distributed.worker"):
            try:
                raise OSError("Stream is closed")
            except OSError:
                log.exception("Failed to communicate with scheduler during heartbeat.")
                log.exception("Unexpected exception during heartbeat. Closing worker.")
        assert [r.getMessage() for r in caplog.records] == ["Unexpected exception during heartbeat. Closing worker."]
    finally:
        log.filters[:] = before

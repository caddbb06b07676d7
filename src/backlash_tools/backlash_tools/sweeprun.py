"""Running a sweep plan: engines (in-process, local process pool, Dask), the resumable journal,
``results.csv`` and the progress bar.

Output folder::

    DIR/sweep.json     what sweep this folder holds (SPEC, fingerprint of the plan, run count)
    DIR/runs.jsonl     the journal: one line per finished run, appended and flushed as it finishes
    DIR/results.csv    one row per run, sorted by run id (rewritten from the journal)
    DIR/bags/          with --bags: run-<id>/ per run

A second invocation with the same SPEC and DIR skips every run already in the journal (a line cut
short by a kill is dropped and that run redone); a different SPEC is refused. The rows depend on
the plan only, never on the engine or the number of workers: every run builds its scenario and
controller afresh, BLAS runs single-threaded in every worker, and the file is sorted by run id.
"""
from __future__ import annotations

import csv
import json
import os
import signal
import sys
import time
from pathlib import Path

from backlash_common.validation import ConfigError

from .sweep import Plan, run_batch, run_one, single_thread_blas

JOURNAL, HEADER, RESULTS = "runs.jsonl", "sweep.json", "results.csv"


# ---------------------------------------------------------------------- output folder and journal
def prepare_output(plan: Plan, out: Path) -> dict:
    """Create ``out`` or check that it holds this plan's sweep; return the finished runs' metrics."""
    out = Path(out)
    head = out / HEADER
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not head.is_file():
        raise ConfigError(f"--out {out}: not empty and holds no sweep ({HEADER}); choose a new path")
    if head.is_file():
        try:
            old = json.loads(head.read_text())
        except (OSError, ValueError) as exc:
            raise ConfigError(f"--out {out}: unreadable {HEADER} ({exc}); choose a new path") from None
        if old.get("fingerprint") != plan.fingerprint:
            raise ConfigError(f"--out {out}: holds a different sweep ({old.get('spec')}, "
                              f"{old.get('runs')} runs); the SPEC or its scenario changed; choose a new path")
    try:
        out.mkdir(parents=True, exist_ok=True)
        if not head.is_file():
            _atomic_write(head, json.dumps({"spec": plan.source, "name": plan.name,
                                            "fingerprint": plan.fingerprint, "runs": plan.n_runs,
                                            "fields": plan.fields,
                                            "setups": [s.label for s in plan.setups]}, indent=1) + "\n")
    except OSError as exc:
        raise ConfigError(f"--out {out}: cannot write ({exc.strerror or exc})") from None
    return read_journal(out, plan.n_runs)


def read_journal(out: Path, n_runs: int) -> dict:
    """{run id: metrics} of the journal's complete lines; a cut-short or foreign line is dropped
    (and the journal rewritten without it)."""
    path = Path(out) / JOURNAL
    if not path.exists():
        return {}
    done, clean = {}, True
    with open(path) as f:
        for line in f:
            try:
                rec = json.loads(line)
                rid = rec["run"]
                if not (isinstance(rid, int) and 0 <= rid < n_runs and isinstance(rec["metrics"], dict)
                        and line.endswith("\n")):
                    raise ValueError(line)
            except (ValueError, KeyError, TypeError):
                clean = False
                continue
            done[rid] = rec
    if not clean:
        _atomic_write(path, "".join(json.dumps(r) + "\n" for r in done.values()))
    return {rid: rec["metrics"] for rid, rec in done.items()}


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _cell(v):
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, (dict, list)):
        return json.dumps(v, sort_keys=True)
    return v


def rows(plan: Plan, done: dict) -> list[dict]:
    """One row per finished run, by run id: head columns, then the metrics."""
    return [dict(plan.head(rid), **done[rid]) for rid in sorted(done)]


def write_results(plan: Plan, done: dict, out: Path) -> Path:
    """``results.csv`` from the finished runs (columns: run, point, controller, config, solver, the
    varied fields, then every metric key in order of first appearance)."""
    rs = rows(plan, done)
    cols = list(plan.head(0))
    seen = set(cols)
    for r in rs:
        for k in r:
            if k not in seen:
                seen.add(k)
                cols.append(k)
    path = Path(out) / RESULTS
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(cols)
        for r in rs:
            w.writerow([_cell(r.get(c)) for c in cols])
    os.replace(tmp, path)
    return path


# ---------------------------------------------------------------------- progress
class Progress:
    """A progress bar with rate and ETA on stderr (redrawn in place on a terminal, else a line
    every ``every`` seconds)."""

    def __init__(self, total: int, done: int = 0, stream=None, enabled: bool = True, every: float = 10.0):
        self.total, self.done, self.start_done = total, done, done
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.every = 0.2 if self.tty else every
        self.t0 = time.monotonic()
        self.last = -1e9
        self.drawn = None
        self._draw(force=True)

    def text(self) -> str:
        el = time.monotonic() - self.t0
        n = self.done - self.start_done
        rate = n / el if el > 0 and n else 0.0
        left = self.total - self.done
        eta = "--:--:--" if rate == 0 else _hms(left / rate)
        frac = self.done / self.total if self.total else 1.0
        bar = "#" * int(30 * frac) + "-" * (30 - int(30 * frac))
        return (f"sweep [{bar}] {self.done}/{self.total} {100 * frac:3.0f}%  {rate:.1f} runs/s  "
                f"elapsed {_hms(el)}  ETA {eta}")

    def update(self, n: int = 1) -> None:
        self.done += n
        self._draw()

    def _draw(self, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if not force and now - self.last < self.every and self.done < self.total:
            return
        self.last = now
        self.drawn = self.done
        self.stream.write(("\r" + self.text() + "\033[K") if self.tty else self.text() + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            if self.drawn != self.done:
                self._draw(force=True)
            if self.tty:
                self.stream.write("\n")
                self.stream.flush()


def _hms(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


# ---------------------------------------------------------------------- engines
def _worker_init() -> None:
    """In every pool worker: Ctrl-C is the parent's to handle, die with the parent, one BLAS thread."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        import ctypes
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)   # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    single_thread_blas()


def serial_engine(tasks):
    single_thread_blas()
    for t in tasks:
        yield run_one(t)


def pool_engine(tasks, workers: int, stop: "StopRequest | None" = None):
    """A local pool of ``workers`` spawned processes; at most 4 runs per worker in flight.
    ``stop`` (deferred) is polled every 0.1 s while waiting for a result."""
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    ex = ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_worker_init)
    it = iter(tasks)
    pending = set()
    poll = None if stop is None else STOP_POLL
    try:
        for t in it:
            pending.add(ex.submit(run_one, t))
            if len(pending) >= 4 * workers:
                break
        while pending:
            done, pending = wait(pending, timeout=poll, return_when=FIRST_COMPLETED)
            if stop is not None:
                stop.check()
            for f in sorted(done, key=id):
                for t in it:
                    pending.add(ex.submit(run_one, t))
                    break
                yield f.result()
    finally:
        for f in pending:
            f.cancel()
        ex.shutdown(wait=True, cancel_futures=True)


def dask_connect(address: str, workers: int):
    """(client, cluster): a client of the Dask scheduler at ``address``, or of a LocalCluster of
    ``workers`` single-threaded worker processes started here (``address == "local"``, cluster
    not None). An unreachable scheduler is a ConfigError."""
    import logging

    import dask
    from distributed import Client, LocalCluster
    if address != "local":
        try:
            return Client(address, timeout=10), None
        except (OSError, TimeoutError, ValueError) as exc:
            raise ConfigError(f"--dask {address}: cannot reach the scheduler ({exc})") from None
    # the worker processes inherit an ignored SIGINT (kept across exec): a Ctrl-C at the terminal
    # is this process's to handle, which closes the cluster, instead of every worker dying on its
    # own with a traceback (a Ctrl-C during these start-up seconds is ignored). The workers'
    # statistical profiler (a thread sampling every 10 ms) is off: it competes with the runs for the GIL.
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with dask.config.set({"distributed.worker.profile.enabled": False}):
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   dashboard_address=None, silence_logs=logging.ERROR)
    finally:
        signal.signal(signal.SIGINT, old)
    try:
        return Client(cluster), cluster
    except BaseException:
        cluster.close()
        raise


#: what a LocalCluster worker logs, with a traceback, when its heartbeat finds the scheduler gone:
#: the scheduler lives in the sweep's process, which closes it at the end or on Ctrl-C while a
#: worker may be heartbeating (a lost scheduler shows in the sweep itself)
HEARTBEAT_LOST = "Failed to communicate with scheduler during heartbeat"


def quiet_local_worker() -> None:
    """On a LocalCluster worker: drop the HEARTBEAT_LOST records of the worker's log."""
    import logging
    logging.getLogger("distributed.worker").addFilter(lambda r: not r.getMessage().startswith(HEARTBEAT_LOST))


def dask_engine(tasks, address: str, workers: int, n_todo: int | None = None, conn=None,
                stop: "StopRequest | None" = None):
    """Runs on Dask (``dask_connect(address, workers)``, or ``conn`` from it, closed at the end).
    Several runs go in one Dask task when there are many per worker thread (``dask_chunk``: fewer
    scheduler round trips); at most 4 tasks per worker thread are in flight. ``stop`` (deferred)
    is polled every 5 ms while no result is ready."""
    import itertools

    from distributed import as_completed
    client, cluster = conn if conn is not None else dask_connect(address, workers)
    futures = []
    it = iter(tasks)
    try:
        slots = max(1, sum(client.nthreads().values()))
        chunk = 1 if n_todo is None else dask_chunk(n_todo, slots)
        batches = iter(lambda: list(itertools.islice(it, chunk)), [])
        client.run(single_thread_blas)
        if cluster is not None:
            client.run(quiet_local_worker)
        ac = as_completed()

        def submit(batch):
            fut = client.submit(run_batch, batch, key=f"backlash-sweep-runs-{batch[0]['run']}-{id(ac):x}",
                                pure=False)
            futures.append(fut)
            ac.add(fut)

        for batch in batches:
            submit(batch)
            if ac.count() >= 4 * slots:
                break
        while not ac.is_empty():
            if stop is not None:
                stop.check()
                if not ac.has_ready():
                    # a short sleep, not an Event (the signal handler takes no lock): a result
                    # is taken within 5 ms (4 tasks per worker thread keep the workers busy meanwhile)
                    time.sleep(0.005)
                    continue
            fut = next(ac)
            for batch in batches:
                submit(batch)
                break
            res = fut.result()
            fut.release()
            yield from res
    finally:
        try:
            client.cancel([f for f in futures if not f.done()])
        finally:
            client.close()
            if cluster is not None:
                cluster.close()


def dask_chunk(n_todo: int, slots: int) -> int:
    """Runs per Dask task: 1 for small sweeps, up to 16 when there are many runs per worker."""
    return max(1, min(16, n_todo // (32 * max(1, slots))))


# ---------------------------------------------------------------------- a whole sweep
class Interrupted(Exception):
    """Ctrl-C or SIGTERM: the journal holds every run finished so far."""


#: Seconds between two looks at a deferred stop request while the pool engine waits for results
#: (its wait returns at once when one is done).
STOP_POLL = 0.1


class StopRequest:
    """The SIGINT / SIGTERM handler of a sweep.

    By default it raises KeyboardInterrupt where the main thread is (the serial engine: inside a
    run, which holds no lock). With ``defer`` it only notes the request, and the engine raises it
    at its next poll (``check``): an exception raised inside concurrent.futures' or Dask's own
    code can leave a future's lock held, and the executor's shut-down then waits forever (seen:
    SIGTERM during ``wait()``, the manager thread blocked in ``Future.cancel``). The handler sets a
    plain attribute, no Event: it may run while the main thread holds that Event's lock.
    """

    def __init__(self, defer: bool = False):
        self.defer = defer
        self.requested = False

    def __call__(self, signum, frame) -> None:
        self.requested = True
        if not self.defer:
            raise KeyboardInterrupt

    def check(self) -> None:
        """Raise KeyboardInterrupt if a stop was requested."""
        if self.requested:
            raise KeyboardInterrupt


class SweepError(RuntimeError):
    """A run failed or a worker died; the journal holds every run finished before."""


def execute(plan: Plan, out, workers: int | None = None, dask: str | None = None, bags: bool = False,
            progress: bool = True, stream=None, warm: bool = True) -> dict:
    """Run every run of ``plan`` not yet in ``out``'s journal; write results.csv.

    Returns ``{"done": {run: metrics}, "ran": n, "skipped": n, "wall": s, "per_run": [s, ...],
    "first"/"last": s to the first/last result}`` (times from the engine's start, after the output
    is prepared).
    Raises Interrupted after writing a (partial) results.csv on Ctrl-C / SIGTERM.
    """
    out = Path(out)
    workers = workers or default_workers()
    # a scheduler that cannot be reached is refused before the output folder is touched
    conn = dask_connect(dask, workers) if dask and dask != "local" else None
    try:
        done = prepare_output(plan, out)
    except BaseException:
        if conn is not None:
            conn[0].close()
        raise
    todo = [r for r in plan.run_ids() if r not in done]
    bag_dir = str((out / "bags").resolve()) if bags else None
    if bags:
        (out / "bags").mkdir(exist_ok=True)
    if todo and warm and dask in (None, "local"):
        _warm_explicit(plan, todo)
    tasks = (plan.task(r, bag_dir) for r in todo)
    stop = StopRequest(defer=True)
    if dask:
        engine = dask_engine(tasks, dask, workers, n_todo=len(todo), conn=conn, stop=stop)
    elif workers > 1 and len(todo) > 1:
        engine = pool_engine(tasks, min(workers, len(todo)), stop=stop)
    else:
        stop.defer = False
        engine = serial_engine(tasks)
    bar = Progress(plan.n_runs, len(done), stream=stream, enabled=progress)
    per_run, t0, first_at, last_at = [], time.perf_counter(), None, None
    old = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    interrupted, failure = False, None
    try:
        with open(out / JOURNAL, "a") as journal:
            try:
                for res in engine:
                    journal.write(json.dumps({"run": res["run"], "metrics": res["metrics"],
                                              "wall": res["wall"]}) + "\n")
                    journal.flush()
                    done[res["run"]] = res["metrics"]
                    if not per_run:
                        first_at = time.perf_counter() - t0
                    per_run.append(res["wall"])
                    last_at = time.perf_counter() - t0
                    bar.update()
            except KeyboardInterrupt:
                interrupted = True
            except Exception as exc:        # a run raised, a worker died, the scheduler went away
                failure = exc
            finally:
                stop.defer = True           # a second Ctrl-C must not abort the clean-up
                engine.close()              # stop and reap the workers (also on an error)
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
        if conn is not None:            # the engine closes it; not if it never started
            conn[0].close()
        bar.close()
        write_results(plan, done, out)
    summary = {"done": done, "ran": len(per_run), "skipped": plan.n_runs - len(todo),
               "wall": time.perf_counter() - t0, "per_run": per_run, "first": first_at,
               "last": last_at}
    if interrupted:
        raise Interrupted(summary)
    if failure is not None:
        raise SweepError(f"{type(failure).__name__}: {failure}; {len(done)} of {plan.n_runs} runs done "
                         f"and kept in {out}")
    return summary


def default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


def _warm_explicit(plan: Plan, todo: list) -> None:
    """Build each explicit-MPC set-up once here, so the workers find its regions in the disk
    cache instead of each computing them (only for the first point to run: with the design model
    pinned by ``controller_model`` that is every point)."""
    from backlash_common.scenario import Scenario

    from .sim import make_controller
    point = todo[0] // len(plan.setups)
    sc = None
    for s in plan.setups:
        if s.controller == "mpc" and s.solver == "explicit":
            sc = sc or Scenario.from_dict(plan.point_mapping(point))
            make_controller(sc, "mpc", s.config, s.solver)

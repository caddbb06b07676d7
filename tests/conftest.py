"""Test-session set-up: one DDS domain per xdist worker, logs in a temporary folder."""
import atexit
import os
import shutil
import tempfile


def _scratch(var: str, prefix: str) -> None:
    """``var`` names a folder of this process's own, removed at its exit, unless the caller set it."""
    if var not in os.environ:
        os.environ[var] = path = tempfile.mkdtemp(prefix=prefix)
        atexit.register(shutil.rmtree, path, True)


# Before anything imports numpy or rclpy.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
_scratch("ROS_LOG_DIR", "backlash-roslog-")
# Explicit-MPC regions are computed afresh per run, as on a new machine (never ~/.cache).
_scratch("BACKLASH_CACHE_DIR", "backlash-regions-")
# The temporary folder of the processes the tests start (xdist's workers, the runs): a run that
# fails or is interrupted on purpose keeps its node logs in a folder of its own there (the path
# is in its output); they go with the session instead of piling up in /tmp. This process's own
# stays as it was (tempfile fixed it at the first mkdtemp, which comes before the variable is set),
# and so does pytest's tmp_path.
_scratch("TMPDIR", "backlash-tests-")

_worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
_index = int(_worker[2:]) if _worker.startswith("gw") and _worker[2:].isdigit() else 0
# One domain per run and worker; a caller may pin the base (BACKLASH_TEST_DOMAIN_BASE).
_run = os.environ.get("PYTEST_XDIST_TESTRUNUID", str(os.getpid()))
_base = int(os.environ.get("BACKLASH_TEST_DOMAIN_BASE", str(100 + (sum(map(ord, _run)) % 24) * 4)))
os.environ["ROS_DOMAIN_ID"] = str(_base + _index)

"""Test-session set-up: one DDS domain per xdist worker, logs in a temporary folder."""
import os
import tempfile

# Before anything imports numpy or rclpy.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_LOG_DIR", tempfile.mkdtemp(prefix="backlash-roslog-"))
# Explicit-MPC regions are computed afresh per run, as on a new machine (never ~/.cache).
os.environ.setdefault("BACKLASH_CACHE_DIR", tempfile.mkdtemp(prefix="backlash-regions-"))

_worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
_index = int(_worker[2:]) if _worker.startswith("gw") and _worker[2:].isdigit() else 0
# One domain per run and worker; a caller may pin the base (BACKLASH_TEST_DOMAIN_BASE).
_run = os.environ.get("PYTEST_XDIST_TESTRUNUID", str(os.getpid()))
_base = int(os.environ.get("BACKLASH_TEST_DOMAIN_BASE", str(100 + (sum(map(ord, _run)) % 24) * 4)))
os.environ["ROS_DOMAIN_ID"] = str(_base + _index)

"""Test-session set-up: one DDS domain per xdist worker, logs in a temporary folder."""
import os
import tempfile

# Before anything imports numpy or rclpy.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_LOG_DIR", tempfile.mkdtemp(prefix="backlash-roslog-"))

_worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
_index = int(_worker[2:]) if _worker.startswith("gw") and _worker[2:].isdigit() else 0
# Distinct per run (pid) and per worker, inside the valid range 1..101 (excl. 0).
os.environ["BACKLASH_TEST_DOMAIN_BASE"] = str(10 + (os.getppid() % 40) * 2 + _index)
os.environ["ROS_DOMAIN_ID"] = os.environ["BACKLASH_TEST_DOMAIN_BASE"]

"""Scratch folders of the benchmarks: under the system's temporary folder, removed at exit (also
after Ctrl-C; not after SIGKILL)."""
from __future__ import annotations

import atexit
import os
import shutil
import tempfile


def scratch(prefix: str) -> str:
    """A new folder, removed when the benchmark exits."""
    path = tempfile.mkdtemp(prefix=prefix)
    atexit.register(shutil.rmtree, path, True)
    return path


def ros_log_dir() -> None:
    """ROS_LOG_DIR for the nodes the benchmark starts: the caller's if set, else a scratch folder."""
    if "ROS_LOG_DIR" not in os.environ:
        os.environ["ROS_LOG_DIR"] = scratch("bench-roslog-")

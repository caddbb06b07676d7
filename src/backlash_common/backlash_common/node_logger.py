"""The nodes' logger: rclpy's, without its per-call cost in the real-time loop.

rclpy's ``RcutilsLogger.log`` finds its caller with ``inspect.getframeinfo`` (which reads the
caller's source file) and ``os.path.realpath`` on every call: 200-550 us a message on this
machine, 14-20 ms for the first from a module, where a period is 250 us. So one throttled
warning in the wall-clock loop (a late command at start) stalled the plant for 1 ms and cost
the next samples their deadlines. :class:`NodeLogger` makes the same C call (``rcutils_log``:
console, log file and /rosout alike) with the caller's function, file and line read off its
frame: 6-8 us (bench/bench_logging.py).
"""
from __future__ import annotations

import os
import sys

from rclpy.impl import rcutils_logger
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.logging import LoggingSeverity

# a call with filters goes through rclpy's log(), which keys each filter's state by its caller:
# this file is skipped as rclpy's own are (the list is there for such wrappers), so the caller is
# the node's line, not this module's
rcutils_logger._internal_callers.append(os.path.realpath(__file__))

_DEBUG, _INFO, _WARN, _ERROR, _FATAL = (LoggingSeverity.DEBUG, LoggingSeverity.INFO, LoggingSeverity.WARN,
                                        LoggingSeverity.ERROR, LoggingSeverity.FATAL)


class NodeLogger:
    """``NodeLogger(rclpy_logger)``: ``debug``, ``info``, ``warning`` (``warn``), ``error``,
    ``fatal`` as rclpy's, each one C call; a call with rclpy's filter keywords
    (``throttle_duration_sec``, ``once``, ``skip_first``) and every other attribute
    (``get_child``, ``set_level``, ``log``, ...) are the wrapped logger's."""

    __slots__ = ("logger", "name")

    def __init__(self, logger):
        self.logger = logger
        self.name = logger.name

    def _log(self, severity, message, kwargs) -> bool:
        if kwargs:
            return self.logger.log(message, severity, **kwargs)
        if not _rclpy.rclpy_logging_logger_is_enabled_for(self.name, severity):
            return False
        f = sys._getframe(2)           # the caller of debug/info/...
        _rclpy.rclpy_logging_rcutils_log(severity, self.name, str(message), f.f_code.co_name,
                                         f.f_code.co_filename, f.f_lineno)
        return True

    def debug(self, message, **kwargs) -> bool:
        return self._log(_DEBUG, message, kwargs)

    def info(self, message, **kwargs) -> bool:
        return self._log(_INFO, message, kwargs)

    def warning(self, message, **kwargs) -> bool:
        return self._log(_WARN, message, kwargs)

    warn = warning

    def error(self, message, **kwargs) -> bool:
        return self._log(_ERROR, message, kwargs)

    def fatal(self, message, **kwargs) -> bool:
        return self._log(_FATAL, message, kwargs)

    def __getattr__(self, name):
        return getattr(self.logger, name)

"""The nodes' logger (``backlash_common.node_logger.NodeLogger``, what ``ManagedNode.get_logger``
gives): the same line on /rosout as rclpy's own logger (name, level, message, caller's function
and file), its caller's line, the logger's level honoured, rclpy's filters kept."""
import inspect

import pytest
from rcl_interfaces.msg import Log
from rclpy.logging import LoggingSeverity
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from backlash_common.node_logger import NodeLogger
from backlash_pi.pi_node import PINode

from support import Harness

pytestmark = pytest.mark.ros


def test_the_nodes_logger_writes_what_rclpys_writes_from_its_caller():
    with Harness() as h:
        c = h.client("log_client")
        got = []
        c.create_subscription(Log, "/rosout", got.append,
                              QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                                         durability=DurabilityPolicy.TRANSIENT_LOCAL))
        node = h.add(PINode(context=h.ctx))
        lg = node.get_logger()
        assert isinstance(lg, NodeLogger) and lg is node.get_logger() and lg.name == node._logger.name
        name = node.get_name()
        line = inspect.currentframe().f_lineno + 1
        lg.warning("fast: a warning")
        lg.logger.warning("rclpy: a warning")         # rclpy's own logger, the reference
        assert not lg.debug("fast: below the level")  # INFO by default
        lg.set_level(LoggingSeverity.DEBUG)           # (rclpy's: forwarded)
        assert lg.debug("fast: now at the level")
        for _ in range(3):
            lg.error("fast: once", once=True)         # rclpy's filter, keyed by the caller's line:
        lg.info("fast: once here too", once=True)     # another line, another severity
        lg.set_level(LoggingSeverity.INFO)

        def mine():
            return [m for m in got if m.msg.startswith(("fast:", "rclpy:"))]
        assert h.spin_until(lambda: len(mine()) == 5, 10), [m.msg for m in got]
    fast, ref, debug, once, here = mine()
    assert [m.msg for m in (fast, ref, debug, once, here)] == [
        "fast: a warning", "rclpy: a warning", "fast: now at the level", "fast: once", "fast: once here too"]
    assert fast.name == ref.name == name and fast.level == ref.level == Log.WARN
    assert fast.function == ref.function == "test_the_nodes_logger_writes_what_rclpys_writes_from_its_caller"
    assert fast.file == ref.file == __file__
    assert (fast.line, ref.line) == (line, line + 1)
    assert debug.level == Log.DEBUG and once.level == Log.ERROR and here.level == Log.INFO
    assert once.file == here.file == __file__ and here.line == once.line + 1

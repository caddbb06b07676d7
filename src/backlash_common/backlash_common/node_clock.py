"""A node's own ROS clock on simulated time, set by the node per sample (node layer; imports rclpy).

On the sim clock the plant and the controllers keep their node clock at the sample they handle
(the stamps of /joint_states are the /clock values), without a /clock subscription.
"""
from __future__ import annotations


class SimTime:
    """``node``'s ROS clock, made active, that :meth:`set` moves to a simulated time. Raises
    AttributeError where rclpy has no ``_set_ros_time_is_active`` (other versions)."""

    __slots__ = ("clock", "_set", "_point", "_type")

    def __init__(self, node):
        from rclpy.clock import ClockType
        from rclpy.impl.implementation_singleton import rclpy_implementation
        clock = node.get_clock()
        clock._set_ros_time_is_active(True)
        self.clock = clock
        # the clock's handle directly: ROSClock.set_ros_time_override builds an rclpy Time and
        # guards the handle around this same call, 2.6 against 0.85 us here, once per sample
        self._set = clock.handle.set_ros_time_override
        self._point = rclpy_implementation.rcl_time_point_t
        self._type = ClockType.ROS_TIME

    def set(self, ns: int) -> None:
        """The clock reads ``ns`` [ns] from now on."""
        self._set(self._point(ns, self._type))

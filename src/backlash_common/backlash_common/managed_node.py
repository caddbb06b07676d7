"""Managed (lifecycle) nodes: :class:`ManagedNode`, the base of plant_node, mpc_node, pi_node and
profile_node (docs/NODES.md, "Managed nodes").

The standard ROS 2 node lifecycle (rclpy.lifecycle, the services ``~/change_state``,
``~/get_state``, ``~/get_available_transitions`` ...), as ros2_control's controllers have it:

- ``on_configure`` -> :meth:`ManagedNode.configure`: declare and validate the parameters, build
  everything (design, explicit regions, scenario, serialized message templates, publishers and
  subscriptions). A bad parameter (NodeConfigError) is logged in one line
  ``configure failed: <reason>`` (kept as :attr:`ManagedNode.config_error`), whatever was built is
  released and the transition fails: the node stays unconfigured;
- ``on_activate`` -> :meth:`ManagedNode.activate`: the loop starts (timers; the process's own
  loop, ``runner.run_node``, runs only while the node is active);
- ``on_deactivate`` -> :meth:`ManagedNode.deactivate`: the loop stops, nothing more is published
  (every publisher is a lifecycle publisher, disabled after the deactivate hook has said so on
  /diagnostics);
- ``on_cleanup`` / ``on_shutdown`` -> :meth:`ManagedNode.release`: everything configure built is
  destroyed (the parameters stay declared: they are read-only, a reconfigure reads the same values).

Parameter ``autostart`` (default true) keeps the behaviour of a plain node: configure and activate
in the constructor, a NodeConfigError raised from it (``run_node``: one line, exit 2).
"""
from __future__ import annotations

import math
import traceback

from rclpy.exceptions import ParameterUninitializedException
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn

from . import node_parameters as N
from .node_logger import NodeLogger
from .parameters import NodeConfigError, declare_parameters
from .validation import ConfigError

#: the prefix of the log line that gives a failed configuration's reason (backlash run reads it)
CONFIGURE_FAILED = "configure failed: "


def declare_once(node, specs) -> dict:
    """:func:`~backlash_common.parameters.declare_parameters` for the specifications not declared
    yet; those declared by an earlier configuration are read back and checked again (a failed or
    cleaned-up configuration leaves them declared; reconfiguring gives the same values and the
    same refusal)."""
    new = [s for s in specs if not node.has_parameter(s.name)]
    got = declare_parameters(node, new)
    out = {}
    for s in specs:
        if s.name in got:
            out[s.name] = got[s.name]
            continue
        try:
            value = node.get_parameter(s.name).value
        except ParameterUninitializedException:      # an unset array (x0, cpu_affinity)
            value = None
        if s.type_name.endswith("[]"):
            value = None if value is None else [float(v) if s.type_name == "double[]" else v for v in value]
            if s.type_name == "double[]" and value is not None and not all(math.isfinite(v) for v in value):
                raise NodeConfigError(f"parameter {s.name!r} = {value!r}: every entry must be finite")
        elif value is not None:
            s.check(value)
        out[s.name] = value
    return out


class ManagedNode(LifecycleNode):
    """A lifecycle node whose subclasses implement four hooks (:meth:`configure`,
    :meth:`activate`, :meth:`deactivate`, :meth:`release`); :attr:`active` gates every path that
    publishes or computes (one attribute test on the hot path)."""

    def __init__(self, node_name: str, context=None, **kwargs):
        super().__init__(node_name, context=context, **kwargs)
        self.active = False
        self.configured = False
        self.config_error = None        # the one-line reason of the last failed configuration
        self._unexpected = None         # an exception that is not a configuration error
        self.finished = False           # run_node exits when True
        self.exit_code = 0
        self.linger = 0.0
        self.activations = 0            # run_node starts the node's own loop on each one
        self._autostarting = False
        self.autostart = declare_once(self, (N.AUTOSTART,))["autostart"]
        # a transition not available in the current state (ros2 lifecycle set /plant activate on an
        # unconfigured node, a repeated request) is answered success = false; rclpy lets the
        # state machine's RCLError escape from the service callback, which would end the process
        srv = getattr(self, "_service_change_state", None)
        if srv is not None:
            srv.callback = self._guarded(srv.callback)

    def get_logger(self):
        """The node's logger as a :class:`NodeLogger` (rclpy's, without its 0.2-0.5 ms a call)."""
        lg = self.__dict__.get("_node_logger")
        if lg is None or lg.logger is not self._logger:
            lg = self._node_logger = NodeLogger(self._logger)
        return lg

    def _guarded(self, inner):
        def change_state(req, resp):
            try:
                return inner(req, resp)
            except Exception as exc:   # noqa: BLE001 - rclpy's RCLError: "Transition is not registered"
                self.get_logger().warning(f"transition {req.transition.label or req.transition.id} refused in state "
                                          f"{self.lifecycle_state()}: {str(exc).split(',')[0]}")
                resp.success = False
                return resp
        return change_state

    def autostart_now(self) -> None:
        """Autostart (called at the end of the subclass's constructor): configure and activate;
        NodeConfigError for a bad parameter (the node is then unconfigured)."""
        if not self.autostart:
            self.get_logger().info("autostart false: unconfigured, waiting for the lifecycle services")
            return
        self._autostarting = True       # the refusal is raised, not logged: one line
        try:
            self.trigger_configure()
        finally:
            self._autostarting = False
        if not self.configured:
            if self._unexpected is not None:
                raise self._unexpected
            raise NodeConfigError(self.config_error)
        self.trigger_activate()
        if not self.active:
            if self._unexpected is not None:
                raise self._unexpected
            raise NodeConfigError(self.config_error or "activation failed")

    # ------------------------------------------------------------------ hooks
    def configure(self) -> None:
        """Declare and validate the parameters and build; NodeConfigError for bad values."""
        raise NotImplementedError

    def activate(self) -> None:
        """Start the loop (after :attr:`active` is set)."""

    def deactivate(self) -> None:
        """Stop the loop (after :attr:`active` is cleared; the publishers are still enabled, so
        that the node can say so)."""

    def release(self) -> None:
        """Destroy what :meth:`configure` built (it may have stopped half-way)."""

    # ------------------------------------------------------------------ transitions
    def on_configure(self, state) -> TransitionCallbackReturn:
        self.config_error = None
        self._unexpected = None
        try:
            self.configure()
        except (NodeConfigError, ConfigError) as exc:
            return self._failed(str(exc))
        except Exception as exc:   # noqa: BLE001 - rclpy refusing a parameter (e.g. a bad params file)
            if "Parameter" in type(exc).__name__:
                return self._failed(str(exc))
            self._unexpected = exc
            self.get_logger().error(CONFIGURE_FAILED + f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}")
            self._release_quietly()
            return TransitionCallbackReturn.FAILURE
        self.configured = True
        self.get_logger().info("configured")
        return super().on_configure(state)

    def _failed(self, reason: str) -> TransitionCallbackReturn:
        self.config_error = reason.splitlines()[0] if reason else "unknown"
        if not self._autostarting:
            self.get_logger().error(CONFIGURE_FAILED + self.config_error)
        self._release_quietly()
        return TransitionCallbackReturn.FAILURE

    def _release_quietly(self) -> None:
        try:
            self.release()
        except Exception as exc:   # noqa: BLE001 - a half-built node: release what exists
            self.get_logger().warning(f"release after a failed configuration: {exc}")

    def on_activate(self, state) -> TransitionCallbackReturn:
        ret = super().on_activate(state)        # the lifecycle publishers: enabled
        if ret != TransitionCallbackReturn.SUCCESS:
            return ret
        self.active = True
        try:
            self.activate()
        except Exception as exc:   # noqa: BLE001
            self.active = False
            self._unexpected = exc
            self.get_logger().error(f"activation failed: {exc}\n{traceback.format_exc()}")
            super().on_deactivate(state)
            return TransitionCallbackReturn.FAILURE
        self.activations += 1
        self.get_logger().info("active")
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        self.active = False
        self.deactivate()
        self.get_logger().info("inactive")
        return super().on_deactivate(state)     # the lifecycle publishers: disabled

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        self.release()
        self.configured = False
        self.get_logger().info("cleaned up: unconfigured")
        return super().on_cleanup(state)

    def on_shutdown(self, state) -> TransitionCallbackReturn:
        if self.active:
            self.active = False
            self.deactivate()
            super().on_deactivate(state)
        if self.configured:
            self.release()
            self.configured = False
        self.finished = True
        return TransitionCallbackReturn.SUCCESS

    def lifecycle_state(self) -> str:
        """The current state's label: unconfigured, inactive, active, finalized ..."""
        return self._state_machine.current_state[1]

    # ------------------------------------------------------------------ entities
    def destroy_entities(self, *entities) -> None:
        """Destroy what configure/activate created: publishers (lifecycle or plain), subscriptions,
        timers, bare subscriptions and input pairs (backlash_common.take, input_subscription.InputSubscription);
        None entries are skipped."""
        from rclpy.lifecycle import LifecyclePublisher
        from rclpy.publisher import Publisher
        from rclpy.subscription import Subscription
        from rclpy.timer import Timer
        from .record_batch import RecordTap, TappedPublisher
        for e in entities:
            if e is None:
                continue
            if isinstance(e, (TappedPublisher, RecordTap)):
                e = e.publisher
            try:
                if isinstance(e, LifecyclePublisher):
                    self.destroy_lifecycle_publisher(e)
                elif isinstance(e, Publisher):
                    self.destroy_publisher(e)
                elif isinstance(e, Subscription):
                    self.destroy_subscription(e)
                elif isinstance(e, Timer):
                    self.destroy_timer(e)
                elif hasattr(e, "destroy"):
                    e.destroy()               # BareSubscription, BareInput
                elif hasattr(e, "subscriptions"):
                    self.destroy_entities(*e.subscriptions)   # InputSubscription
            except Exception:   # noqa: BLE001 - already destroyed with the node
                pass

    def record_tap(self, period: float, readers: int = 0):
        """A :class:`~backlash_common.record_batch.RecordTap` whose batches go out on record_batch
        (a lifecycle publisher), ``period`` s old at most (parameter ``record_batch``), waiting for
        ``readers`` (``wait_for_recorder``); None for 0."""
        if period <= 0:
            return None
        from backlash_msgs.msg import RecordBatch
        from . import topics as T
        from .record_batch import RecordTap
        name = T.REL.RECORD_BATCH
        pub = self.create_lifecycle_publisher(RecordBatch, name, T.qos(name))
        return RecordTap(pub, self.get_fully_qualified_name(), period, readers=readers)

    def on_stop(self, reason: str = "") -> None:
        """run_node's end of the process (signal or finished); subclasses report."""

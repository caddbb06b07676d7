"""The process entry point of every node: spin loop, signals, clean exit, one-line errors."""
from __future__ import annotations

import signal
import sys
import time

from .validation import ConfigError

def wait_acked(publishers, timeout: float) -> bool:
    """Wait (bounded) until every reliable reader acknowledged what ``publishers`` sent: a node
    that exits with unacknowledged samples takes them with it (a recorder that missed one and
    waits for its repair would lose the rest of the run)."""
    from rclpy.duration import Duration
    t_end = time.monotonic() + timeout
    ok = True
    for pub in publishers:
        left = max(0.0, t_end - time.monotonic())
        try:
            ok = pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))) and ok
        except Exception:   # noqa: BLE001 - a destroyed publisher, a shut-down context
            ok = False
    return ok


class _Stop:
    requested = False
    signum = 0


#: how often a node's own loop asks whether its context is still up: ``Context.ok()`` takes a lock
#: and the context's handle (1.3 us here, more from cold caches after each sleep), once per
#: period otherwise; a signal needs no asking (it sets ``_Stop.requested``)
CONTEXT_CHECK_NS = 100_000_000


def _should_stop(stop: _Stop, context, node):
    """``should_stop`` for the node's own loop: the signal, done, deactivated, every call; the
    context's shutdown every :data:`CONTEXT_CHECK_NS`."""
    clock = time.monotonic_ns
    next_check = [clock()]          # None once the context is down (for good)

    def should_stop() -> bool:
        if stop.requested or node.finished or not getattr(node, "active", True) or next_check[0] is None:
            return True
        now = clock()
        if now < next_check[0]:
            return False
        next_check[0] = now + CONTEXT_CHECK_NS if context.ok() else None
        return next_check[0] is None
    return should_stop


def run_node(factory, args=None, prog: str = "node") -> int:
    """Create the node with ``factory(context)``, spin it until SIGINT/SIGTERM or ``node.finished``.

    Spins an EventsExecutor with ``spin_once(timeout)`` in a loop (its ``spin()`` is broken in
    this build); a node with a ``spin_loop(executor, should_stop)`` method runs that first (its own
    loop: the wall clock's deadline loop; it returns False, or when done, and the default loop
    follows); a managed node (``active``, ``activations``) runs it on each activation, and
    ``should_stop`` turns true when it is deactivated (the lifecycle services are served by the
    default loop, and by the own loop's executor spins). On a signal the node gets ``on_stop()`` (final diagnostics) while the context is
    still alive, then everything is destroyed. A NodeConfigError ends the process with one line
    ``<prog>: error: ...`` and exit status 2.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions
    args = list(sys.argv if args is None else args)
    stop = _Stop()

    def handler(signum, _frame):
        stop.requested = True
        stop.signum = signum

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    context = rclpy.Context()
    try:
        rclpy.init(args=args, context=context, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:   # bad --ros-args syntax, unreadable params file
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    node = None
    rc = 0
    try:
        try:
            node = factory(context)
        except ConfigError as exc:
            print(f"{prog}: error: {exc}", file=sys.stderr)
            return 2
        except Exception as exc:   # rclpy refusing a parameter (e.g. a bad params file)
            name = type(exc).__name__
            if "Parameter" in name:
                print(f"{prog}: error: {exc}", file=sys.stderr)
                return 2
            raise
        from rclpy.experimental import EventsExecutor
        executor = EventsExecutor(context=context)
        executor.add_node(node)
        try:
            own = getattr(node, "spin_loop", None)
            seen = 0
            while not stop.requested and context.ok() and not node.finished:
                # the node's own loop (wall clock: deadlines, bare subscriptions) once per activation
                # of a managed node (backlash_common.managed_node), while it stays active; it
                # returns False, or when done or deactivated, and the default loop follows
                if own is not None and getattr(node, "active", True) and getattr(node, "activations", 1) != seen:
                    seen = getattr(node, "activations", 1)
                    own(executor, _should_stop(stop, context, node))
                    continue
                executor.spin_once(timeout_sec=0.05)
        except (KeyboardInterrupt, ExternalShutdownException):
            stop.requested = True
        if context.ok():
            node.on_stop(reason="signal" if stop.requested else "finished")
            if not stop.requested:
                # let reliable writers deliver the last samples before the participant goes
                t_end = time.monotonic() + node.linger
                while time.monotonic() < t_end and not stop.requested and context.ok():
                    executor.spin_once(timeout_sec=0.02)
        rc = node.exit_code
        executor.remove_node(node)
        executor.shutdown()
    finally:
        if node is not None:
            try:
                node.destroy_node()
            except Exception:   # noqa: BLE001 - best effort at teardown
                pass
        try:
            rclpy.try_shutdown(context=context)
        except Exception:   # noqa: BLE001
            pass
        for s, h in old.items():
            signal.signal(s, h)
    return rc

"""Which torque the plant applies over each sampling interval: the computational-delay contract.

With a delay of N samples the command computed from sample k (stamped t_k) acts over
[t_{k+N}, t_{k+N+1}); before t_N the initial torque acts (docs/INTERFACES.md). The plant asks,
at the start of interval k (its tick k), :meth:`CommandSchedule.torque` for the torque over
[t_k, t_{k+1}):

- ``k < N``: the initial torque (``"initial"``);
- the command of sample k-N has arrived: it (``"command"``, the deadline was met);
- else a deadline miss: the entry for sample k-N of the newest closed-loop plan that has arrived
  (``"planned"``: a command may carry the controller's predicted commands of the samples after
  its own, ``Planning``), else the newest command that has arrived since (of a sample before k-N,
  so late; ``"late"``; with a plan that ends before k-N, that plan's last entry) or, if none, the
  torque held from the interval before (``"held"``);
- but zero torque (``"zero"``) once the command that would be held has outlived its own interval
  by more than ``timeout_ns`` (``command_timeout``): a stale-command watchdog, not a deadline
  detector. With no command at all the initial torque counts as the command of sample -1; a plan
  entry counts as the command that carried it.

So a late command degrades the loop by a sample; it never collapses it. No ROS and no clock in
here: the plant node feeds it (:meth:`offer`) and asks it (:meth:`torque`), on the sim clock when
the command is there (:meth:`ready`), on the wall clock at each tick.
"""
from __future__ import annotations

#: what :meth:`CommandSchedule.offer` says about a command
ACCEPTED, STALE, FUTURE, LATE = "accepted", "stale", "future", "late"
#: the kinds of torque :meth:`CommandSchedule.torque` returns, and the counter of each
KINDS = {"initial": "initial_steps", "command": "on_time_steps", "planned": "planned_steps", "late": "late_steps",
         "held": "held_steps", "zero": "zero_torque_steps"}


class CommandSchedule:
    """Commands by sample stamp, applied N samples later; holds, then zero, when one is missing.

    Parameters: ``delay`` N >= 0 (samples), ``period_ns``, ``timeout_ns`` (command_timeout),
    ``u_init`` (the initial torque, finite); ``counters``: a dict to keep the counters in (the
    node's), else a new one (:attr:`n`)."""

    def __init__(self, delay: int, period_ns: int, timeout_ns: int, u_init: float = 0.0, counters=None):
        if delay < 0:
            raise ValueError(f"delay = {delay!r}: must be >= 0 samples")
        self.delay = int(delay)
        self.period_ns = int(period_ns)
        self.timeout_ns = int(timeout_ns)
        self.u_init = float(u_init)
        self.pending: dict[int, float] = {}     # stamp -> command, arrived and not yet applied
        self.u = self.u_init                    # the torque of the last interval decided
        self.stamp = -self.period_ns            # the sample the applied command was computed from
        self.decided = -1                       # the last interval k decided
        self.got_command = False
        self.plans: dict[int, tuple] = {}       # stamp -> its plan: u of the samples 1, 2, ... periods after
        self.n = counters if counters is not None else {}
        self.n.update({c: 0 for c in KINDS.values()})
        self.n.update(commands=0, stale_commands=0, future_commands=0, late_commands=0, dropped_commands=0,
                      deadlines=0, deadline_misses=0)

    # ------------------------------------------------------------------ input
    def offer(self, stamp: int, u: float, current_ns: int, plan: tuple = ()) -> str:
        """A (valid, finite) command stamped ``stamp`` has arrived; the plant's latest sample is
        ``current_ns``; ``plan``: the (finite) commands it predicts for the samples after it, one
        period apart. Returns ACCEPTED, STALE (a sample whose command was applied or superseded,
        or a repetition), FUTURE (a sample not yet published) or LATE (accepted, but its interval
        has been decided already: it can only be held from now on)."""
        if stamp > current_ns:
            self.n["future_commands"] += 1
            return FUTURE
        if stamp <= self.stamp or stamp in self.pending:
            self.n["stale_commands"] += 1
            return STALE
        self.pending[stamp] = u
        self.got_command = True
        if plan:
            self.plans[stamp] = plan
        self.n["commands"] += 1
        if stamp + self.delay * self.period_ns <= self.decided * self.period_ns:
            self.n["late_commands"] += 1
            return LATE
        return ACCEPTED

    # ------------------------------------------------------------------ output
    def due(self, k: int) -> int:
        """The stamp of the command scheduled for interval k (t_{k-N})."""
        return (k - self.delay) * self.period_ns

    def ready(self, k: int) -> bool:
        """The torque of interval k is known without a miss (k < N, or the command is here)."""
        return k < self.delay or self.due(k) in self.pending

    def superseded(self, k: int) -> bool:
        """A command of a sample after the one due at interval k has arrived (so, from one
        controller, whose commands arrive in order, the one due never will)."""
        due = self.due(k)
        return any(t > due for t in self.pending)

    def torque(self, k: int) -> tuple[float, str]:
        """(torque over [t_k, t_k+1), kind); decides interval k (call once per k, in order)."""
        self.decided = k
        if k < self.delay:
            self.n["initial_steps"] += 1
            self.u = self.u_init
            return self.u, "initial"
        self.n["deadlines"] += 1
        s = self.due(k)
        pend = self.pending
        if s in pend:
            u = pend.pop(s)
            self.u, self.stamp = u, s
            self._drop_before(s)
            self.n["on_time_steps"] += 1
            return u, "command"
        self.n["deadline_misses"] += 1
        kind = "held"
        plans = self.plans
        if plans:
            # the newest command before the one due (arrived late, or the one applied): if its plan
            # has the sample due, that entry acts in place of the command that did not come
            older = [t for t in pend if t < s] if pend else None
            b = max(older) if older else self.stamp
            plan = plans.get(b)
            j = (s - b) // self.period_ns
            if plan is not None and j <= len(plan):
                self.u, self.stamp = plan[j - 1], b
                self._drop_before(s)
                kind = "planned"
                pend = None
            elif plan is not None and older:
                # a late command whose plan ends before the sample due: the plan's last entry is
                # the torque it meant for the latest sample, not its own (long past) command
                self.u, self.stamp = plan[-1], b
                self._drop_before(s)
                kind = "late"
                pend = None
        if pend:
            older = [t for t in pend if t < s]
            if older:
                t = max(older)
                u = pend.pop(t)
                self.u, self.stamp = u, t
                self._drop_before(t)
                kind = "late"
        age = k * self.period_ns - (self.stamp + self.delay * self.period_ns)
        if age > self.timeout_ns:
            self.n["zero_torque_steps"] += 1
            return 0.0, "zero"
        self.n[KINDS[kind]] += 1
        return self.u, kind

    def _drop_before(self, s: int) -> None:
        old = [t for t in self.pending if t < s]
        for t in old:
            del self.pending[t]
        self.n["dropped_commands"] += len(old)
        plans = self.plans
        if plans:     # a plan is of use only while its command is the newest applied (or after it)
            for t in [t for t in plans if t < self.stamp]:
                del plans[t]

    def missing(self, k_end: int) -> list[int]:
        """Stamps of samples < k_end whose command has not arrived and is still awaited (sim
        clock, after the last step: the commands the recorder should still get)."""
        first = max(0, self.stamp // self.period_ns + 1) if self.stamp >= 0 else 0
        return [j * self.period_ns for j in range(first, k_end) if j * self.period_ns not in self.pending]

    def age(self, k: int) -> int:
        """How long (ns) the last applied command has outlived its own interval at t_k."""
        return k * self.period_ns - (self.stamp + self.delay * self.period_ns)

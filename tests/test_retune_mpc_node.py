"""mpc_node retuned through its parameter services in process (a client node, as ros2 param set):
sim clock, the change applies at the next sample (the commands equal the offline controller
taking the redesign over there); wall clock, the old law answers every sample while the new one
is designed in a child process, then the new one from the sample it applied to; refusals of a
configuration field, a name, a solver and a type change nothing."""
import time

import pytest

from backlash_common import topics as T
from backlash_mpc import SwitchedMPC
from backlash_mpc.config import load_config, with_overrides
from backlash_mpc.mpc_node import MPCNode

from support import Harness, params
from test_retune_pi import Drive

pytestmark = pytest.mark.ros

TAU = 250e-6
PNS = 250_000
W_REF = 40.0
#: (w_m, w_l, dtheta): a drive train closing the gap, then in contact
STATES = [(0.2 * k, 0.15 * k, min(-2.5e-3 + 2e-4 * k, 2.6e-3)) for k in range(60)]


def _sample(d, s, x, wait=0.5):
    """Publish sample ``s`` (stamp, ns) with state ``x``; the command, or None if none came."""
    n0 = len(d.rec.msgs[T.MOTOR_TORQUE_COMMAND])
    w_m, w_l, dth = x
    d.js.publish(T.joint_states(s, [w_m, w_l, dth, 0.0, 0.0], 0.0, 0.0))
    if not d.h.spin_until(lambda: len(d.rec.msgs[T.MOTOR_TORQUE_COMMAND]) > n0, wait):
        return None
    return d.rec.msgs[T.MOTOR_TORQUE_COMMAND][-1][1].effort[0]


def _start(h, **kw):
    node = h.add(MPCNode(context=h.ctx, parameter_overrides=params(**kw)))
    d = Drive(h, "mpc")
    d.ref.publish(T.speed_reference(0, W_REF))
    assert h.spin_until(lambda: node.ref.count == 1, 5)
    return node, d


OVERRIDES = "{contact: {R: 3.0}, backlash: {N: 9, R: 0.5}}"


def test_sim_clock_redesign_applies_at_the_next_sample():
    with Harness() as h:
        node, d = _start(h)
        ref = SwitchedMPC("paper-tuned")
        got, want = [], []
        for k in range(20):
            got.append(_sample(d, k * PNS, STATES[k]))
            want.append(ref.update(k * TAU, TAU, *STATES[k], W_REF, 0.0))
        res = d.set(config="tuned-hysteresis", config_overrides=OVERRIDES)
        assert all(r.successful for r in res), [r.reason for r in res]
        ref.take_over(ref.redesign(config=with_overrides(load_config("tuned-hysteresis"), OVERRIDES)))
        for k in range(20, 60):
            got.append(_sample(d, k * PNS, STATES[k]))
            want.append(ref.update(k * TAU, TAU, *STATES[k], W_REF, 0.0))
        assert got == want
        st = node.stats(full=False)
        assert st["retunes"] == 1 and st["retuned_at"] == 20 * TAU
        assert node.ctrl.config.backlash.N == 9 and node.ctrl.config.switching.rule == "hysteresis"


def test_refusals_change_nothing():
    with Harness() as h:
        node, d = _start(h)
        for kw, word in [(dict(config_overrides="{contact: {R: -1.0}}"), "contact.R"),
                         (dict(config_overrides="{contact: {N_u: 500}}"), "N_u"),
                         (dict(config_overrides="[1, 2]"), "config_overrides"),
                         (dict(config="no-such-config"), "no-such-config"),
                         (dict(solver="cvxpy"), "solver"),
                         (dict(compensate_delay="yes"), "compensate_delay"),
                         (dict(clock="wall"), "clock")]:
            (r,) = d.set(**kw)
            assert not r.successful and word in r.reason and "\n" not in r.reason, (kw, r.reason)
        assert d.get("config", "config_overrides", "solver", "compensate_delay") == ["paper-tuned", "", "daqp", True]
        assert not node.retuner.due and node.ctrl.config.name == "paper-tuned"
        assert node.stats(full=False)["retunes_refused"] == 7


def test_wall_clock_old_law_runs_until_the_new_one_is_designed():
    """The redesign takes seconds in its child process; the node answers the samples meanwhile
    with the old law, from the sample it applied to with the new one (memory carried over): the
    commands equal the offline controller fed the samples the node answered, swapped there."""
    with Harness() as h:
        # trigger timer: the node's 4 kHz wall timer computes the latest sample (the deadline rule
        # of trigger sample would skip this client's samples whenever the test process is slow)
        node, d = _start(h, clock="wall", control_delay=2, max_jump=5.0, trigger="timer")
        t0 = time.monotonic_ns()
        last = [-PNS]
        sent = {}

        def step(x):
            # stamped on the client's clock grid, as a plant stamps its ticks (else the node's
            # deadline rule skips them); a sample without an answer is simply followed by the next
            s = max(last[0] + PNS, (time.monotonic_ns() - t0) // PNS * PNS)
            last[0] = s
            sent[s] = x
            _sample(d, s, x, wait=0.05)

        for k in range(10):
            step(STATES[k])
        (r,) = d.set(config_overrides=OVERRIDES)
        assert r.successful, r.reason
        k, during = 10, 0
        t_end = time.monotonic() + 120
        while node.stats(full=False)["retunes"] == 0 and time.monotonic() < t_end:
            step(STATES[k % 40])
            k += 1
            during += node.retuner.job is not None
        st = node.stats(full=False)
        assert st["retunes"] == 1 and st["retune_failures"] == 0, "the redesign never applied"
        assert during >= 2                      # samples were answered while it was designed
        for _ in range(10):
            step(STATES[k % 40])
            k += 1
        assert h.spin_until(lambda: d.rec.msgs[T.MOTOR_TORQUE_COMMAND][-1][0] == last[0], 2)
        applied = round(node.stats(full=False)["retuned_at"] * 1e9)
        got = dict((s, m.effort[0]) for s, m in d.rec.msgs[T.MOTOR_TORQUE_COMMAND])
        ref = SwitchedMPC("paper-tuned", control_delay=2)
        new = ref.redesign(config=with_overrides(load_config("paper-tuned"), OVERRIDES))
        want, prev = {}, None
        for s in sorted(got):
            if s >= applied and new is not None:
                ref.take_over(new)
                new = None
            if prev is not None and s - prev > PNS:
                ref.skip((s - prev) // PNS - 1)    # as the node: the samples it did not answer
            prev = s
            want[s] = ref.update(s * 1e-9 if s % PNS else (s // PNS) * TAU, TAU, *sent[s], W_REF, 0.0)
        assert new is None and applied in got
        assert got == want
        assert sum(1 for s in got if s < applied) >= 10 + 2 and sum(1 for s in got if s >= applied) >= 10

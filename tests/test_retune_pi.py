"""Live retuning of the PI (``ros2 param set`` semantics): the core's bumpless rule against hand
algebra, and pi_node through its parameter services with a client node, as ``ros2 param set``
calls them: changes apply at the next sample, a request's changes together; refused values (range,
type, cross-field, read-only) change nothing and say why in one line."""
import math

import pytest
from rcl_interfaces.msg import ParameterType
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient

from backlash_common import topics as T
from backlash_common.pi_params import PIParams
from backlash_pi import PIController
from backlash_pi.pi_node import PINode, gain_params

from support import Collector, Harness

TAU = 250e-6
PNS = 250_000


# ----------------------------------------------------------------------------- the core
def test_kp_change_is_bumpless_at_constant_error():
    """At a constant error e the output moves by the new integral increment K_i' tau e only:
    u_k = u_{k-1} + K_i' tau e, where control_toolbox's Pid (i_term kept, K_p' e) would jump by
    (K_p' - K_p) e on top."""
    c = PIController(PIParams(u_clamp_max=math.inf, u_clamp_min=-math.inf, antiwindup_strategy="none"))
    c.reset(0.5)
    e = 0.8
    u_prev = [c.update(k * TAU, TAU, 0.0, 0.0, 0.0, e, 0.0) for k in range(5)][-1]
    assert u_prev == pytest.approx(2.5 * e + 0.5 + 5 * 75.0 * TAU * e, rel=1e-15)
    c.retune(PIParams(p=7.0, i=30.0, u_clamp_max=math.inf, u_clamp_min=-math.inf, antiwindup_strategy="none"))
    u = c.update(5 * TAU, TAU, 0.0, 0.0, 0.0, e, 0.0)
    assert u == pytest.approx(u_prev + 30.0 * TAU * e, rel=1e-14)
    # and the gains are the new ones from then on: a step of the error moves u by K_p' de + K_i' tau e
    u2 = c.update(6 * TAU, TAU, 0.0, 0.0, 0.0, e + 1.0, 0.0)
    assert u2 == pytest.approx(u + 7.0 * 1.0 + 30.0 * TAU * (e + 1.0), rel=1e-14)


def test_ki_change_keeps_the_integral_term():
    c = PIController()
    for k in range(3):
        c.update(k * TAU, TAU, 0.0, 0.0, 0.0, 1.0, 0.0)
    before = c.integral
    c.retune(PIParams(i=10.0))
    assert c.integral == before
    assert c.params.i == 10.0


def test_new_clamps_and_antiwindup_from_the_next_sample():
    c = PIController()
    u = c.update(0.0, TAU, 0.0, 0.0, 0.0, 100.0, 0.0)       # saturates at +10
    assert u == 10.0 and c.info.saturated
    c.retune(PIParams(u_clamp_max=4.0, u_clamp_min=-4.0, antiwindup_strategy="none"))
    integral = c.integral
    u = c.update(TAU, TAU, 0.0, 0.0, 0.0, 100.0, 0.0)
    assert u == 4.0
    assert c.integral == pytest.approx(integral + 75.0 * TAU * 100.0)    # "none": integrates on
    with pytest.raises(TypeError):
        c.retune({"p": 1.0})


# ----------------------------------------------------------------------------- the node
class Drive:
    """A client that plays the plant (one sample at a time, waiting for each command) and sets
    parameters through the node's services, as ros2 param set does."""

    def __init__(self, h, node_name="pi"):
        n = self.node = h.client("retune_client")
        self.h = h
        self.rec = Collector(n, [T.MOTOR_TORQUE_COMMAND, T.DIAGNOSTICS])
        from sensor_msgs.msg import JointState
        self.js = n.create_publisher(JointState, T.JOINT_STATES, T.qos(T.JOINT_STATES))
        self.ref = n.create_publisher(JointState, T.SPEED_REFERENCE, T.qos(T.SPEED_REFERENCE))
        self.params = AsyncParameterClient(n, node_name)
        assert self.params.wait_for_services(10.0)
        assert h.spin_until(lambda: self.js.get_subscription_count() >= 1
                            and self.ref.get_subscription_count() >= 1, 10)

    def sample(self, k, w_l):
        n0 = len(self.rec.msgs[T.MOTOR_TORQUE_COMMAND])
        self.js.publish(T.joint_states(k * PNS, [w_l, w_l, 0.0, 0.0, 0.0], 0.0, 0.0))
        assert self.h.spin_until(lambda: len(self.rec.msgs[T.MOTOR_TORQUE_COMMAND]) > n0, 10)
        return self.rec.msgs[T.MOTOR_TORQUE_COMMAND][-1][1].effort[0]

    def _wait(self, fut):
        assert self.h.spin_until(fut.done, 10)
        return fut.result()

    def set(self, **kw):
        return [r for r in self._wait(self.params.set_parameters([Parameter(k, value=v) for k, v in kw.items()])).results]

    def set_atomically(self, **kw):
        return self._wait(self.params.set_parameters_atomically([Parameter(k, value=v) for k, v in kw.items()])).result

    def get(self, *names):
        return [Parameter.from_parameter_msg(type("M", (), {"name": n, "value": v})()).value
                for n, v in zip(names, self._wait(self.params.get_parameters(list(names))).values)]


W_REF = 50.0
SPEEDS = [0.0, 3.0, 7.0, 12.0, 16.0, 19.0, 25.0, 28.0, 30.0, 31.0, 33.0, 34.0]


def _run(d, ks, ref_ctrl, out):
    for k in ks:
        u = d.sample(k, SPEEDS[k])
        out.append((u, ref_ctrl.update(k * TAU, TAU, SPEEDS[k], SPEEDS[k], 0.0, W_REF, 0.0)))


def _driven_pi(h):
    """A PI node in ``h`` and a Drive feeding it, the speed reference received."""
    node = h.add(PINode(context=h.ctx))
    d = Drive(h)
    d.ref.publish(T.speed_reference(0, W_REF))
    assert h.spin_until(lambda: node.ref.count == 1, 5)
    return node, d


def test_gains_set_in_one_request_apply_together_at_the_next_sample():
    with Harness() as h:
        node, d = _driven_pi(h)
        ref = PIController()
        got = []
        _run(d, range(4), ref, got)
        res = d.set(p=4.0, i=20.0, u_clamp_max=6.0)
        assert all(r.successful for r in res), [r.reason for r in res]
        assert d.get("p", "i", "u_clamp_max") == [4.0, 20.0, 6.0]
        ref.retune(PIParams(p=4.0, i=20.0, u_clamp_max=6.0))      # what the node must do at sample 4
        _run(d, range(4, 8), ref, got)
        assert [a for a, _ in got] == [b for _, b in got]         # exactly, sample by sample
        assert max(a for a, _ in got[4:]) <= 6.0 < max(a for a, _ in got[:4])
        st = node.stats(full=False)
        assert st["retunes"] == 1 and st["retuned_at"] == 4 * TAU and st["retunes_refused"] == 0
        # the applied change went out on /diagnostics at once
        diag = [{kv.key: kv.value for kv in m.status[0].values} for _, m in d.rec.msgs[T.DIAGNOSTICS]]
        assert h.spin_until(lambda: any(x.get("retunes") == "1" for x in
                                        ({kv.key: kv.value for kv in m.status[0].values}
                                         for _, m in d.rec.msgs[T.DIAGNOSTICS])), 5), diag


def test_refused_values_change_nothing_and_say_why():
    with Harness() as h:
        node, d = _driven_pi(h)
        ref = PIController()
        got = []
        _run(d, range(3), ref, got)
        before = d.get("p", "i", "u_clamp_max", "u_clamp_min", "antiwindup_strategy")
        cases = [
            (dict(p=-1.0), "p"),                                   # the descriptor's range
            (dict(u_clamp_min=20.0), "u_clamp_min"),               # cross-field: above u_clamp_max
            (dict(antiwindup_strategy="clip"), "antiwindup_strategy"),
            (dict(i=3), "i"),                                      # an integer for a double
            (dict(i=math.nan), "i"),
            (dict(clock="wall"), "clock"),                         # read-only
            (dict(period=0.001), "period"),
        ]
        for kw, name in cases:
            (r,) = d.set(**kw)
            assert not r.successful, kw
            assert name in r.reason and "\n" not in r.reason, r.reason
        # atomically: a good value beside a bad one is refused with it
        r = d.set_atomically(p=3.0, u_clamp_max=-20.0)
        assert not r.successful and "u_clamp_max" in r.reason
        assert d.get("p", "i", "u_clamp_max", "u_clamp_min", "antiwindup_strategy") == before
        assert node.retuner.staged == {} and not node.retuner.due
        _run(d, range(3, 7), ref, got)
        assert [a for a, _ in got] == [b for _, b in got]          # the old law throughout
        st = node.stats(full=False)
        assert st["retunes"] == 0 and st["retunes_refused"] >= 4 and st["retuned_at"] == -1.0


def test_cross_field_check_sees_the_changes_of_the_same_request():
    """SetParameters sets its parameters one by one: the second is checked against the first."""
    with Harness() as h:
        node = h.add(PINode(context=h.ctx))
        d = Drive(h)
        res = d.set(u_clamp_min=-30.0, u_clamp_max=-20.0)
        assert all(r.successful for r in res), [r.reason for r in res]
        res = d.set(u_clamp_max=-40.0)
        assert not res[0].successful and "u_clamp_min" in res[0].reason
        assert node.retuner.staged == {"u_clamp_min": -30.0, "u_clamp_max": -20.0}


def test_descriptors_say_which_parameters_are_live():
    with Harness() as h:
        node = h.add(PINode(context=h.ctx))
        live = {s.name for s in gain_params(PIParams())}
        names = [n for n in node._parameters if n not in ("use_sim_time", "start_type_description_service")]
        for dsc in node.describe_parameters(names):
            assert dsc.read_only == (dsc.name not in live), dsc.name
            assert ("(live:" in dsc.description) == (dsc.name in live), dsc.name
            assert ("(read-only:" in dsc.description) == (dsc.name not in live), dsc.name
        assert node.describe_parameters(["p"])[0].type == ParameterType.PARAMETER_DOUBLE

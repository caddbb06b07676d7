"""Any controller with an estimator in front: the controller keeps its interface and its code
(docs/INTERFACES.md); the front end turns what the drive measures into the ``w_m, w_l, dtheta``
the controller's ``update`` takes.

Per sample (the simulator; the controller nodes through :class:`SampleFrontEnd`, below)::

    front = EstimatedController(ctrl, make_estimator(scenario))     # once
    front.reset(u_init)                                            # before the first sample
    u = front.step(t, period, th_m, th_l, w_m, w_l, T_m_applied, T_l_applied, w_ref, T_l)
    front.estimate                                                 # (w_m, w_l, dtheta) it used
    front.joints                                                   # (th_m, th_l, w_m, w_l): estimated_joint_states
    front.missed(T_m_applied, T_l_applied)                         # a sample that never came: predict only

with the measured joints as the sensors publish them (NaN where a joint is not measured) and
the torques that acted over [t_{k-1}, t_k] (joint_states' effort).
"""
from __future__ import annotations

import math

from .estimator import SwitchedKalmanFilter


class RawMeasurement:
    """``estimator: none`` with encoders: the controller gets the measurement itself, the
    M-method speeds and dtheta = th_m_q - th_l_q (needs a load encoder)."""

    def __init__(self):
        self.mode = 0
        self.joints = (math.nan,) * 4

    def reset(self) -> None:
        self.joints = (math.nan,) * 4

    def update(self, th_m, th_l, w_m, w_l, T_m, T_l):
        self.joints = (float(th_m), float(th_l), float(w_m), float(w_l))
        return float(w_m), float(w_l), float(th_m) - float(th_l)

    def predict(self, T_m, T_l):
        """A missed sample: nothing measured, the last values hold."""
        th_m, th_l, w_m, w_l = self.joints
        return w_m, w_l, th_m - th_l


class _KalmanFront:
    """The filter behind the front-end signature (angles only; speeds are the filter's)."""

    def __init__(self, kf: SwitchedKalmanFilter):
        self.kf = kf

    @property
    def mode(self) -> int:
        return self.kf.mode

    def reset(self) -> None:
        self.kf.reset()

    @property
    def joints(self):
        return self.kf.joints

    def update(self, th_m, th_l, w_m, w_l, T_m, T_l):
        return self.kf.update(th_m, th_l, T_m, T_l)

    def predict(self, T_m, T_l):
        return self.kf.predict(T_m, T_l)


def make_estimator(scenario):
    """The front end a scenario asks for: None with ideal sensors (the controller reads the exact
    state), :class:`RawMeasurement` for ``estimator: none``, the switched Kalman filter on the
    scenario's design model for ``switched_kf``."""
    if scenario.sensors.ideal:
        return None
    typ = scenario.estimator.type
    if typ == "none":
        if not scenario.sensors.measures_load:
            raise ValueError("estimator none with a motor encoder only: w_l and dtheta are not measured")
        return RawMeasurement()
    if typ == "switched_kf":
        return _KalmanFront(SwitchedKalmanFilter.from_scenario(scenario))
    raise ValueError(f"estimator type {typ!r}: unknown")


class EstimatedController:
    """``controller`` (any ``backlash_common.Controller``) behind ``estimator`` (see the module
    docstring). ``info`` and ``fallback_count`` are the controller's."""

    def __init__(self, controller, estimator):
        self.controller = controller
        self.estimator = estimator
        self.estimate = (math.nan, math.nan, math.nan)

    @property
    def info(self):
        return self.controller.info

    @property
    def fallback_count(self) -> int:
        return self.controller.fallback_count

    def reset(self, u_prev: float = 0.0) -> None:
        """The controller's reset(u_prev); the estimator starts over at the next sample."""
        self.controller.reset(u_prev)
        self.estimator.reset()
        self.estimate = (math.nan, math.nan, math.nan)

    def step(self, time: float, period: float, th_m: float, th_l: float, w_m: float, w_l: float,
             T_m: float, T_l_applied: float, w_ref: float, T_l: float) -> float:
        """One sample: the measured joints (NaN where not measured) and the torques applied over
        the last period -> the estimate -> ``controller.update`` -> the motor torque [N m]."""
        est = self.estimator.update(th_m, th_l, w_m, w_l, T_m, T_l_applied)
        self.estimate = est
        return self.controller.update(time, period, est[0], est[1], est[2], w_ref, T_l)

    def missed(self, T_m: float, T_l_applied: float) -> tuple:
        """A sample whose measurement never came (wall clock): the estimator predicts over that
        period with the torques applied over it and no correction; the controller is not called.
        Returns the estimate."""
        self.estimate = self.estimator.predict(T_m, T_l_applied)
        return self.estimate

    @property
    def joints(self) -> tuple:
        """The estimate in joint_states' layout, (th_m, th_l, w_m, w_l), for ``estimated_joint_states``
        (the raw front end: the last measurement)."""
        return self.estimator.joints


#: a gap of more than this many periods between two samples a node computes (0.1 s at 4 kHz, the
#: plant's command_timeout) restarts the estimator at the next measurement instead of predicting
MAX_BRIDGE = 400


class SampleFrontEnd:
    """The front end as a controller node runs it, sample by stamp (the hook
    ``ControllerNode.front_end`` that mpc_node and pi_node fill; no ROS here).

    ``SampleFrontEnd(controller, scenario, period_ns, control_delay)`` puts ``controller`` behind
    ``make_estimator(scenario)`` (a scenario with a sensor model). It has the controller's
    ``reset(u_prev)`` (controller and estimator), ``info``, ``fallback_count`` and every other
    attribute of the controller, so the node keeps it where it kept the controller. Per sample:

    ``sample(s, t, period, y, w_ref, T_l, load_at)`` with ``y = (th_m, th_l, w_m, w_l, T_m, T_l_applied)``
    as ``cdr.parse_measured_joint_states_raw`` gives them: ``front.step`` as ``backlash sim`` calls
    it. ``T_l_applied`` NaN (a motor encoder alone: joint_states has no load joint) is the load
    torque in force at t_{k-1}, ``load_at(s - period_ns)``, the profile the plant applies. Samples
    that never reached the node since the last one it took (wall clock) are predicted over
    (``front.missed``) with the torques that acted then as far as the node knows them: its own
    command of sample j-1-N (the newest computed at or before it, which the plant holds), and
    ``load_at(t_{j-1})``; a gap of more than :data:`MAX_BRIDGE` periods restarts the estimator
    instead. A sample that reached the node but is not computed (skipped as too late) is
    ``observe(s, y, load_at)``: its measurement still corrects the estimator, with the torques its
    joint_states says acted, so that the next sample computed starts from the estimate ``backlash
    sim`` would have. Counters in ``n``.

    With a ``Planning`` controller (the MPC's ``command_plan``) it plans too: ``plan()`` is the
    controller's plan from the last estimate, kept, and over a gap after it the estimator predicts
    with the plan's entries where the plant applies them (the sample due newer than the last one
    computed: its entry, beyond the plan its last); ``resume(n)`` is the controller's.
    """

    def __init__(self, controller, scenario, period_ns: int, control_delay: int = 0):
        est = make_estimator(scenario)
        if est is None:
            raise ValueError("the scenario has ideal sensors: no front end")
        self.front = EstimatedController(controller, est)
        self.controller = controller
        self.period_ns = int(period_ns)
        self.delay = int(control_delay)
        self.n = {"estimator_predictions": 0, "estimator_restarts": 0, "estimator_observations": 0}
        self._cmds = []               # (stamp, command) of the last delay + 2 computed samples
        self._last = -1               # stamp of the last sample computed
        self._seen = -1               # stamp of the last sample the estimator took (computed or observed)
        self._applied = 0.0           # the last motor torque joint_states said had acted
        self._plan = ()               # plan() of the last sample computed (u_{k+1}, ..., u_{k+M})

    def __getattr__(self, name):      # solver_name, ... : the controller's
        if name in ("front", "controller"):
            raise AttributeError(name)
        return getattr(self.controller, name)

    @property
    def info(self):
        return self.controller.info

    @property
    def fallback_count(self) -> int:
        return self.controller.fallback_count

    @property
    def joints(self) -> tuple:
        """(th_m, th_l, w_m, w_l) of the last sample: ``estimated_joint_states``."""
        return self.front.joints

    def reset(self, u_prev: float = 0.0) -> None:
        self.front.reset(u_prev)
        self._cmds = []
        self._last = self._seen = -1
        self._applied = float(u_prev)
        self._plan = ()

    def plan(self) -> tuple:
        """The controller's ``plan()`` after the last sample (Planning; an AttributeError for a
        controller without one), kept for the bridge over a gap after it."""
        self._plan = plan = tuple(self.controller.plan())
        return plan

    def drop_plan(self) -> None:
        """The last command went without its plan (the node refused to send one): the plant holds."""
        self._plan = ()

    def resume(self, n: int) -> None:
        """The controller's ``resume(n)`` (the estimator predicts over the gap at the next sample)."""
        self.controller.resume(n)

    def sample(self, s: int, t: float, period: float, y, w_ref: float, T_l: float, load_at) -> float:
        if s <= self._seen:
            # taken already (observed, then computed after all): the estimate has its measurement
            self._plan = ()
            w_m, w_l, dtheta = self.front.estimate
            u = self.controller.update(t, period, w_m, w_l, dtheta, w_ref, T_l)
        else:
            th_m, th_l, w_m, w_l, T_m_a, T_l_a = self._catch_up(s, y, load_at)
            self._plan = ()            # (a sample whose plan() is not asked for has none)
            u = self.front.step(t, period, th_m, th_l, w_m, w_l, T_m_a, T_l_a, w_ref, T_l)
            self._seen = s
            self._applied = T_m_a
        self._last = s
        cmds = self._cmds
        cmds.append((s, u))
        if len(cmds) > self.delay + 2:
            del cmds[0]
        return u

    def observe(self, s: int, y, load_at) -> None:
        """Sample ``s`` (``y`` as in ``sample``), not computed: the estimator's update (predict
        with the torques that acted, correct with the measurement); the controller is not called
        (the node's ``resume``/``skip`` at the next sample computed tells it of the gap) and the
        plan of the last sample computed stays in force. A sample taken already is ignored."""
        if s <= self._seen:
            return
        th_m, th_l, w_m, w_l, T_m_a, T_l_a = self._catch_up(s, y, load_at)
        self.front.estimate = self.front.estimator.update(th_m, th_l, w_m, w_l, T_m_a, T_l_a)
        self._seen = s
        self._applied = T_m_a
        self.n["estimator_observations"] += 1

    def _catch_up(self, s: int, y, load_at) -> tuple:
        """``y`` with ``T_l_applied`` known (NaN: the profile's, ``load_at(t_{k-1})``), once the
        estimator has predicted over the samples never taken since the last one."""
        th_m, th_l, w_m, w_l, T_m_a, T_l_a = y
        pns = self.period_ns
        if T_l_a != T_l_a:
            T_l_a = load_at(s - pns)
        seen = self._seen
        if seen >= 0 and s - seen > pns:
            self._bridge(seen, s, load_at)
        return th_m, th_l, w_m, w_l, T_m_a, T_l_a

    def _bridge(self, seen: int, s: int, load_at) -> None:
        pns = self.period_ns
        gap = (s - seen) // pns - 1          # samples never taken between the two
        if gap > MAX_BRIDGE:
            self.front.estimator.reset()     # starts over from the next measurement
            self.n["estimator_restarts"] += 1
            return
        plan = self._plan
        last = self._last
        for j in range(1, gap + 1):
            t_j = seen + j * pns
            due = t_j - (1 + self.delay) * pns   # the command acting over [t_{j-1}, t_j]
            if plan and due > last:              # never computed: the last plan's entry for it
                T_m = plan[min((due - last) // pns, len(plan)) - 1]
            else:
                T_m = self._applied
                for st, u in self._cmds:
                    if st <= due:
                        T_m = u
            self.front.missed(T_m, load_at(t_j - pns))
            self.n["estimator_predictions"] += 1

"""Live retuning as processes: ``backlash run`` (every node its own process) and a parameter
client setting the controller's parameters through its services mid-run, as ``ros2 param set``
does. On the sim clock the bag equals the offline simulation with the same change at the sample
it applied to (found in the bag's /diagnostics: ``retuned_at``); a refused value changes nothing
(the bag equals the unchanged offline run); on the wall clock the gains apply midway."""
import json
import os
import time
from functools import partial

import pytest
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient

from backlash_common import topics as T
from backlash_common.pi_params import PIParams
from backlash_common.scenario import load_scenario
from backlash_tools.sim import make_controller, simulate

from support import assert_bag_equals_sim, events_executor, popen_run, reap, ros_context, stack_processes, \
    write_scenario

pytestmark = [pytest.mark.ros, pytest.mark.slow]


class Scheduled:
    """An offline controller that makes the node's change just before sample ``k`` (what the node
    must have done), for ``backlash_tools.sim.simulate``."""

    def __init__(self, ctrl, k, change):
        self.ctrl, self.k, self.change = ctrl, k, change

    @property
    def info(self):
        return self.ctrl.info

    @property
    def fallback_count(self):
        return self.ctrl.fallback_count

    def reset(self, u_prev=0.0):
        self.ctrl.reset(u_prev)

    def update(self, time, period, *x):
        if round(time / period) == self.k:
            self.change(self.ctrl)
        return self.ctrl.update(time, period, *x)


def _retune_midway(start, node, params, after_commands, atomically=False, timeout=120, info=None):
    """Start the run (``start()``: the Popen) once the client node is up, so that it discovers the
    graph while the run sets up (a lockstep run of a few thousand samples can be over in a
    second); wait for the controller's services and ``after_commands`` commands, then set
    ``params`` (one request). -> (the run's Popen, the result list). The run is killed on any
    failure. ``info`` (a dict) gets ``answered_after``: the stamp [s] of the newest command seen
    when the answer came."""
    from sensor_msgs.msg import JointState
    p = None
    try:
        with ros_context() as ctx:
            ex = events_executor(ctx)
            client = __import__("rclpy").create_node(f"retune_client_{os.getpid()}", context=ctx)
            ex.add_node(client)
            seen = [0, 0.0]

            def count(m):
                seen[0] += 1
                seen[1] = max(seen[1], m.header.stamp.sec + m.header.stamp.nanosec * 1e-9)
            client.create_subscription(JointState, T.MOTOR_TORQUE_COMMAND, count, T.qos(T.MOTOR_TORQUE_COMMAND))
            pc = AsyncParameterClient(client, node)
            p = start()
            t_end = time.monotonic() + timeout
            while time.monotonic() < t_end and (not pc.services_are_ready() or seen[0] < after_commands):
                assert p.poll() is None, "the run ended before the retune"
                ex.spin_once(timeout_sec=0.01)
            assert seen[0] >= after_commands, "no commands"
            req = [Parameter(k, value=v) for k, v in params.items()]
            fut = pc.set_parameters_atomically(req) if atomically else pc.set_parameters(req)
            while time.monotonic() < t_end and not fut.done():
                ex.spin_once(timeout_sec=0.01)
            assert fut.done(), "no answer from the parameter service"
            if info is not None:
                info["answered_after"] = seen[1]
            r = fut.result()
            ex.remove_node(client)
            client.destroy_node()
            ex.shutdown()
            return p, ([r.result] if atomically else list(r.results))
    except BaseException:
        if p is not None:
            os.killpg(p.pid, 9)
            p.communicate()
        raise


def _diagnostics(bag, name):
    """Key-value dicts of ``name``'s /diagnostics statuses in the bag, in order."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    out = []
    with Reader(bag) as r:
        for conn, _t, raw in r.messages():
            if conn.topic == T.DIAGNOSTICS:
                m = ts.deserialize_cdr(raw, conn.msgtype)
                for st in m.status:
                    if st.name.startswith(f"{name}:"):
                        out.append({kv.key: kv.value for kv in st.values})
    return out


def _applied_sample(bag, name, period_ns):
    last = [d for d in _diagnostics(bag, name) if "retunes" in d][-1]
    assert int(last["retunes"]) == 1, last
    t = float(last["retuned_at"])
    k = round(t * 1e9 / period_ns)
    assert abs(k * period_ns - t * 1e9) < 1.0
    return k, last


@pytest.fixture
def long_scenario(tmp_path):
    # long enough for the client to find the node's parameter services and retune it midway:
    # 40,000 samples (4000 took 0.6 s of lockstep on a fast host, and 12,000 1.2 s once the runs
    # held the CPU latency request: both times the run ended before the client had found the
    # services; at the fastest lockstep measured, 10,500 steps/s, this is about 4 s)
    return write_scenario(tmp_path / "long.yaml", duration=10.0,
                          reference=[{"t": 0.0, "value": 20.0}, {"t": 0.4, "value": -20.0}],
                          load=[{"t": 0.0, "value": 0.0}, {"t": 0.7, "value": -2.0}])


def test_pi_retune_in_a_sim_run_equals_the_offline_run(long_scenario, tmp_path):
    out = tmp_path / "bag"
    marker = f"retune-pi-{os.getpid()}-{time.monotonic_ns()}"
    start = partial(popen_run, [str(long_scenario), "--controller", "pi", "--out", str(out), "--json"], marker)
    p, res = _retune_midway(start, "/pi", {"p": 4.0, "i": 40.0, "u_clamp_max": 8.0}, after_commands=300)
    assert all(r.successful for r in res), [r.reason for r in res]
    rc, stdout, err = reap(p, timeout=240)
    assert rc == 0, err[-3000:]
    sc = load_scenario(long_scenario)
    k, diag = _applied_sample(out, "pi", sc.period_ns)
    assert 300 <= k < sc.n_steps
    assert float(diag["retuned_at"]) > 0
    expected = simulate(sc, "pi", ctrl=Scheduled(make_controller(sc, "pi"), k,
                                                  lambda c: c.retune(PIParams(p=4.0, i=40.0, u_clamp_max=8.0))))
    assert_bag_equals_sim(out, expected, atol=0.0)
    assert json.loads(stdout)["controller"]["retunes"] == 1
    assert not stack_processes(marker)


def test_refused_retune_leaves_the_sim_run_unchanged(long_scenario, tmp_path):
    out = tmp_path / "bag"
    marker = f"retune-refused-{os.getpid()}-{time.monotonic_ns()}"
    logs = tmp_path / "logs"
    start = partial(popen_run, [str(long_scenario), "--controller", "pi", "--out", str(out), "--json", "--logs", str(logs)], marker)
    p, res = _retune_midway(start, "/pi", {"p": 4.0, "u_clamp_min": 50.0}, after_commands=300, atomically=True)
    assert not res[0].successful and "u_clamp_min" in res[0].reason, res[0].reason
    rc, stdout, err = reap(p, timeout=240)
    assert rc == 0, err[-3000:]
    text = "\n".join(f.read_text(errors="replace") for f in logs.rglob("*") if f.is_file())
    assert res[0].reason in text                                # and said so in the node's log
    sc = load_scenario(long_scenario)
    assert_bag_equals_sim(out, simulate(sc, "pi"), atol=0.0)
    assert all(int(d.get("retunes", 0)) == 0 for d in _diagnostics(out, "pi"))


def test_mpc_redesign_in_a_sim_run_equals_the_offline_run(long_scenario, tmp_path):
    out = tmp_path / "bag"
    marker = f"retune-mpc-{os.getpid()}-{time.monotonic_ns()}"
    start = partial(popen_run, [str(long_scenario), "--controller", "mpc", "--out", str(out), "--json"], marker)
    change = {"config": "tuned-hysteresis", "config_overrides": "{contact: {R: 4.0}, backlash: {N: 10}}"}
    p, res = _retune_midway(start, "/mpc", change, after_commands=300)
    assert all(r.successful for r in res), [r.reason for r in res]
    rc, stdout, err = reap(p, timeout=240)
    assert rc == 0, err[-3000:]
    sc = load_scenario(long_scenario)
    k, _ = _applied_sample(out, "mpc", sc.period_ns)
    from backlash_mpc.config import load_config, with_overrides
    cfg = with_overrides(load_config("tuned-hysteresis"), change["config_overrides"])
    assert (cfg.contact.R, cfg.backlash.N) == (4.0, 10)
    expected = simulate(sc, "mpc", ctrl=Scheduled(make_controller(sc, "mpc"), k,
                                                   lambda c: c.take_over(c.redesign(config=cfg))))
    assert_bag_equals_sim(out, expected, atol=0.0)
    assert not stack_processes(marker)


def test_pi_retune_during_a_wall_run(tmp_path):
    """Wall clock, every node its own process: the gains set midway apply (at the next sample the
    controller computes after the request) and the run goes on to its end. Without the recorder
    (``--no-record``: on this loaded machine a 4 s wall run's bag loses a few samples whether or
    not anything is retuned, which the run reports as a failure); the node's own statistics. A
    10 s run: once, in the full suite on two CPUs, a 4 s run's controller answered the request
    (successful) and computed no sample after it (retunes 0: a change accepted applies at the
    next sample computed), so the client had found the services only near the run's end."""
    path = write_scenario(tmp_path / "wall.yaml", duration=10.0)
    logs = tmp_path / "logs"
    marker = f"retune-wall-{os.getpid()}-{time.monotonic_ns()}"
    start = partial(popen_run, [str(path), "--controller", "pi", "--clock", "wall", "--no-realtime", "--no-record", "--out",
                str(tmp_path / "bag"), "--json", "--logs", str(logs)], marker)
    info = {}
    p, res = _retune_midway(start, "/pi", {"p": 3.0, "antiwindup_strategy": "back_calculation"}, after_commands=400,
                            info=info)
    assert all(r.successful for r in res), [r.reason for r in res]
    rc, stdout, err = reap(p, timeout=240)
    assert rc == 0, err[-3000:]
    c = json.loads(stdout)["stats"]["pi"]
    assert c["retunes"] == 1 and c["retunes_refused"] == 0 and c["retune_failures"] == 0, (info, c)
    assert 0.1 <= c["retuned_at"] < 10.0 and c["samples"] > 20000
    text = (logs / "pi.log").read_text(errors="replace")
    assert "retuned at t = " in text and "p = 3.0" in text and "antiwindup_strategy = 'back_calculation'" in text
    assert not stack_processes(marker)

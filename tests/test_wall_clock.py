"""``backlash run --clock wall``: semantics, never shares (a loaded CI machine misses deadlines;
what must hold whatever the timing is checked from the bag):

- every sample is in the bag, the default delay is 2, the deadline accounting is reported;
- the states are the exact plant stepped with the torques the bag says were applied;
- the commands are the offline controller (delay-compensating MPC) fed with the recorded samples
  it computed (those that queued up behind a late one are skipped, counted);
- each interval's torque is the command due (of sample k-N), a held or late earlier command, the
  initial torque, or zero where the watchdog says so (with ``--command-plan``: or the entry for
  sample k-N of an earlier command's plan, every plan the offline controller's); never NaN;
- up to the first missed deadline the run is ``backlash sim --control-delay 2`` bit for bit;
- ``backlash analyze`` shows the same accounting for the bag."""
import json
import os
import time

import numpy as np
import pytest

from backlash_common.controller import Skippable
from backlash_common.scenario import load_scenario
from backlash_plant import BacklashPlant
from backlash_tools.sim import make_controller, simulate
from backlash_tools.wall_defaults import resolve

from support import marked_env, read_bag, run_cli, stack_processes, write_scenario

pytestmark = pytest.mark.ros

RT_KEYS = ("control_delay", "samples", "deadlines", "deadline_misses", "deadline_met_share", "zero_torque_steps", "planned_steps",
           "tick_jitter_median", "tick_jitter_p99", "round_trip_median", "round_trip_p99", "plant_cpu_per_period",
           "controller_cpu_per_period", "steal")


@pytest.mark.parametrize("kind,margin,solver", [("pi", 0.0, None), ("mpc", 40e-6, "daqp"), ("mpc", 0.0, None)])
def test_wall_run_semantics(kind, margin, solver, tmp_path):
    """(The MPC's run with a wake margin and DAQP: the plant busy-waits the last 40 us before each
    tick; the same semantics. The MPC's defaults, with a C compiler: the generated C law with a
    closed-loop plan of 16, and the node resumes from the plan after a gap.)"""
    path = write_scenario(tmp_path / "short.yaml", duration=0.1)
    sc = load_scenario(path)
    n, pns, N = sc.n_steps, sc.period_ns, 2
    out = tmp_path / "bag"
    marker = f"wall-{kind}-{os.getpid()}-{time.monotonic_ns()}"
    # semantics only: --no-realtime, so that parallel test runs never compete at SCHED_FIFO (the
    # real-time settings are checked in test_run.py::test_run_wall_clock)
    p = run_cli(["run", str(path), "--controller", kind, "--clock", "wall", "--no-realtime", "--out", str(out),
                 "--json"] + (["--wake-margin", repr(margin)] if margin else [])
                + (["--solver", solver] if solver else []), env=marked_env(marker))
    assert p.returncode == 0, p.stderr[-3000:]
    m = json.loads(p.stdout)
    for role in ("plant", "controller"):
        # --no-realtime: normal scheduling, unlocked memory, where the nodes' defaults are FIFO 50
        # and locked; the loop's timer slack is its own either way
        rt = m["real_time"][f"{role}_realtime"]
        assert (rt["thread_priority"], rt["lock_memory"], rt["timer_slack_ns"]) == (0, False, 1), rt
    want = resolve(sc, kind, "wall", solver=solver)       # backlash_tools.wall_defaults
    plan = want.command_plan or 0
    if kind == "mpc":
        assert (m["solver"], m["command_plan"]) == (want.solver or "daqp", plan)
        solver = m["solver"]
    # a tick more than catchup_publish periods late publishes only the newest of the samples it
    # stepped (unpublished_samples): the controller never gets the others, the bag still has them
    # (they come in the plant's batches, record_batch)
    unpub = m["plant"].get("unpublished_samples", 0)
    assert m["clock"] == "wall" and m["control_delay"] == N and m["samples"] == n + 1
    rt = m["real_time"]
    assert set(RT_KEYS) <= set(rt), set(RT_KEYS) - set(rt)
    assert rt["deadlines"] == n - N and 0 <= rt["deadline_misses"] <= n - N
    assert rt["steal"] is None or 0.0 <= rt["steal"] <= 1.0
    assert rt["plant_realtime"]["wake_margin"] == margin
    # the loop thread's CPU: the ticks (and the sleeps between them) and the executor, no more
    pl = m["plant"]
    assert pl["tick_cpu_per_period"] > 0 and pl["executor_cpu_per_period"] >= 0
    assert pl["tick_cpu_per_period"] + pl["executor_cpu_per_period"] == pytest.approx(pl["loop_cpu_per_period"],
                                                                                       rel=1e-9)
    assert not stack_processes(marker)

    js, gs, cmd, _cs = read_bag(out)
    have = sorted(s // pns for s in js)
    assert have == list(range(n + 1))
    x = {k: [js[k * pns][0].velocity[0], js[k * pns][0].velocity[1], js[k * pns][0].position[0],
             js[k * pns][0].position[1]] for k in have}
    eff = {k: list(js[k * pns][0].effort) for k in have}
    assert np.isfinite(list(x.values())).all() and np.isfinite(list(eff.values())).all()
    # the physics: the exact plant stepped with the recorded torques (load: the scenario's)
    x0, u_init = sc.initial_state()
    ref = BacklashPlant(sc.plant, x0)
    T_l = sc.load_torque_samples()
    for k in range(n):
        assert eff[k + 1][1] == T_l[k]
        xs = ref.step(eff[k + 1][0], T_l[k], sc.period)
        assert list(xs[:4]) == x[k + 1], k
    # the controller: the offline controller fed with the samples it computed (all it got, but
    # those skipped because they had queued up behind a late one or came too late: counted; it
    # never got the unpublished ones)
    computed = sorted(cmd)
    assert computed[0] >= 0 and computed[-1] < n * pns and len(computed) == len(set(computed))
    counters = {k: v for k, v in m["controller"].items() if type(v) is int and v}   # (for a failure's message)
    assert n - len(computed) == m["controller"]["skipped_samples"] + unpub, (
        counters, m["plant"].get("missed_periods"), sorted(set(range(n)) - {c // pns for c in computed}))
    # one plant, one stream: nothing refused, no reset (a plant held up for longer than max_jump, which
    # publishes only its newest sample once it has caught up, goes on: docs/INTERFACES.md)
    assert all(m["controller"][k] == 0 for k in ("stale_states", "stray_states", "stream_restarts", "stream_resumes",
                                                 "stream_resyncs")), counters
    u = {s: cmd[s][0].effort[0] for s in computed}
    plans = {s: tuple(cmd[s][0].effort[1:]) for s in computed}
    assert all(cmd[s][0].name == ["motor"] + [f"motor/plan/{j}" for j in range(1, plan + 1)] for s in computed)
    ctrl = make_controller(sc, kind, solver=solver, control_delay=N, plan_horizon=plan)
    ctrl.reset(u_init)
    w_ref = sc.reference_samples()
    last = None
    for s in computed:
        k = s // pns
        if last is not None and k - last > 1:        # as the node: the plant applied the plan of
            if plan:                                 # u_(k-1) over the gap, or held it
                ctrl.resume(k - last - 1)
            elif isinstance(ctrl, Skippable):
                ctrl.skip(k - last - 1)
        last = k
        w_m, w_l, th_m, th_l = x[k]                  # a computed sample was published
        assert ctrl.update(k * sc.period, sc.period, w_m, w_l, th_m - th_l, w_ref[k], T_l[k]) == u[s], (k, counters)
        if plan:
            assert ctrl.plan() == plans[s], k
    # each interval's torque: the command due, or an earlier one held / applied late, or zero
    zero = m["plant"].get("zero_torque_steps", 0)
    first_miss = None
    for k in range(n):
        if k + 1 not in eff:
            continue
        a = eff[k + 1][0]
        if k < N:
            assert a == u_init
            continue
        if u.get((k - N) * pns) == a:
            continue
        first_miss = k if first_miss is None else first_miss
        due = (k - N) * pns
        earlier = [v for s, v in u.items() if s < due]
        # an earlier plan's entry for sample k-N, or its last (a late command whose plan ended before)
        planned = [plans[s][min((due - s) // pns, len(plans[s])) - 1] for s in plans if s < due and plans[s]]
        held = eff[k][0] if k in eff else u_init
        assert a == held or a in earlier or a in planned or a == u_init or (a == 0.0 and zero), (k, a)
    # up to the first miss: backlash sim --control-delay 2, bit for bit
    res = simulate(sc, kind, solver=solver, control_delay=N)
    upto = n if first_miss is None else first_miss
    np.testing.assert_array_equal([x[k] for k in range(upto + 1)], res.x[:upto + 1, :4])
    if first_miss is None and not unpub and not m["controller"]["skipped_samples"]:
        np.testing.assert_array_equal([u[k * pns] for k in range(n)], res.T_cmd)

    # backlash analyze shows the accounting of the bag
    a = run_cli(["analyze", str(out), "--json"], timeout=120)
    assert a.returncode == 0, a.stderr
    got = json.loads(a.stdout)[0]["real_time"]
    for k in ("control_delay", "deadlines", "deadline_misses", "zero_torque_steps", "tick_jitter_p99",
              "round_trip_p99", "samples"):
        assert got[k] == rt[k], k
    assert got["bag_missing_samples"] == 0 and got["bag_intervals"] == n - N
    text = run_cli(["analyze", str(out)], timeout=120).stdout
    assert "real time: control delay 2 (500 us)" in text and "host CPU steal" in text


def test_a_silent_controller_trips_the_watchdog_and_the_report_says_when(tmp_path):
    """A controller stopped (SIGSTOP) for 0.4 s of a wall run: the plant holds its last command,
    applies zero torque once that has outlived its interval by command_timeout, until the commands
    are back. The report gives that stretch (its first interval and its steps, which are the bag's
    zero-torque intervals) with what the host took of each CPU around it; ``backlash analyze``
    the stretch from the bag."""
    import signal
    from support import popen_run, reap
    path = write_scenario(tmp_path / "s.yaml", duration=3.0)
    sc = load_scenario(path)
    pns = sc.period_ns
    out, logs = tmp_path / "bag", tmp_path / "logs"
    marker = f"silent-{os.getpid()}-{time.monotonic_ns()}"
    p = popen_run([str(path), "--controller", "pi", "--clock", "wall", "--no-realtime", "--out", str(out),
                   "--logs", str(logs), "--json"], marker)
    stopped = None
    try:
        t_end = time.monotonic() + 120
        while time.monotonic() < t_end and p.poll() is None:
            plant_log = logs / "plant.log"
            if plant_log.exists() and "starting: publishing sample 0" in plant_log.read_text(errors="replace"):
                break
            time.sleep(0.05)
        time.sleep(1.0)                         # the clock is armed by the answer to sample 0
        (ctrl,) = [pid for pid, cmd in stack_processes(marker) if "backlash_pi.pi_node" in cmd]
        os.kill(ctrl, signal.SIGSTOP)
        stopped = ctrl
        time.sleep(0.4)
        os.kill(ctrl, signal.SIGCONT)
        stopped = None
        rc, stdout, err = reap(p, 120)
    finally:
        if stopped is not None:
            os.kill(stopped, signal.SIGCONT)
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    assert rc == 0, err[-3000:]
    m = json.loads(stdout)
    rt = m["real_time"]
    stretches = rt["watchdog_stretches"]
    assert rt["watchdog_trips"] >= 1 and len(stretches) == rt["watchdog_trips"], rt
    assert sum(s["steps"] for s in stretches) == rt["zero_torque_steps"]
    # 0.4 s without a command, of which the first command_timeout (0.1 s) held: most of the rest zero
    assert max(s["steps"] for s in stretches) * sc.period > 0.1, stretches
    for s in stretches:
        assert s["from"] <= s["to"] and len(s["host_steal"]) == os.cpu_count(), s
        assert all(0.0 <= v <= m["wall_time"] for v in s["host_steal"]), s
    assert rt["steal_burst"] is None or 0.0 <= rt["steal_burst"]["seconds"] <= 0.12
    # the bag: each stretch's intervals applied zero torque (effort of the sample after), the
    # interval before it did not
    js, _gs, _cmd, _cs = read_bag(out)
    for s in stretches:
        k0 = round(s["t"] * 1e9) // pns
        assert js[k0 * pns][0].effort[0] != 0.0
        assert all(js[(k + 1) * pns][0].effort[0] == 0.0 for k in range(k0, k0 + s["steps"])), s
    assert not stack_processes(marker)
    a = run_cli(["analyze", str(out), "--json"], timeout=120)
    assert a.returncode == 0, a.stderr
    got = json.loads(a.stdout)[0]["real_time"]
    assert [(g["t"], g["steps"]) for g in got["watchdog_stretches"]] == [(s["t"], s["steps"]) for s in stretches]

"""``backlash run``: the closed loop through the ROS 2 nodes, each its own process, recorded.

    backlash run SCENARIO --controller mpc|pi [--config NAME] [--solver NAME] [--clock sim|wall]
                 [--control-delay N] --out BAG_DIR [--json] [--timeout S] [--domain-id N] [--logs DIR]
                 [--pin-cpus] [--no-realtime] [--wake-margin S] [--command-plan M] [--namespace NS]

Starts ``recorder_node`` (bag ``BAG_DIR``), ``profile_node``, the controller node and
``plant_node``, runs the scenario to its end and stops them (``launch.py``; processes, clean-up
and graph waits: ``orchestration.py``); then the metrics are computed from the bag by the code of
``backlash sim`` (``compute_metrics(read_trace(BAG_DIR))``) and printed (``--json``: one JSON
object).

Sim clock (default): lockstep on simulated time, deterministic: the bag holds, at every
sample, the states and torques ``backlash sim --control-delay N`` computes. Wall clock: the
plant's tick is the sampling clock (4 kHz, absolute deadlines), the controller computes as each
sample arrives, and the command of sample k acts over [t_{k+N}, t_{k+N+1}) if it arrived in
time (else the last one is held: a deadline miss); N >= 1 (default 2, measured: docs/BENCHMARKS.md),
real-time scheduling as ros2_control does it (``--no-realtime``: none; on the sim clock it only
drops the CPU latency request this process holds), and the MPC, unless told otherwise, with the
generated C law and a closed-loop plan (``wall_defaults.py``). The deadline accounting
(misses, zero-torque steps, tick jitter, round trip, CPU per period, the host's CPU steal) is
printed, and is in ``--json`` under ``real_time`` (``backlash_tools.deadlines``).

``--namespace NS`` starts every node under NS (``--ros-args -r __ns:=NS``), records NS's topics
(``/NS/joint_states`` ...) and analyses them; the plant then publishes no /clock, so that several
stacks can share one DDS domain (docs/NODES.md, "Namespaces and the sim clock").

Exit status: 0 done, 1 run failed (a node crashed, timeout, incomplete bag), 2 bad arguments,
130 interrupted. Library: :func:`run` (from ``launch.py``).
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile

from backlash_common import topics as T
from backlash_common.validation import ConfigError

from .launch import CONTROLLER_MODULES, run
from .orchestration import RunError
from .wall_defaults import WALL_COMMAND_PLAN, WALL_SOLVER, resolve

__all__ = ["run", "main", "parser", "RunError"]


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="backlash run", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario", help="scenario YAML file (e.g. scenarios/paper_fig3.yaml) or its name")
    p.add_argument("--controller", required=True, choices=tuple(CONTROLLER_MODULES))
    p.add_argument("--config", default=None, help="MPC configuration or PI variant (as backlash sim)")
    p.add_argument("--solver", default=None,
                   help="MPC solver: daqp, osqp, explicit, explicit_c (the explicit law as generated C); "
                        "default: the scenario's mpc.solver, else daqp on the sim clock and "
                        f"{WALL_SOLVER} on the wall clock where a C compiler is found and the configuration has no gap estimator "
                        "(else daqp, one line says why)")
    p.add_argument("--clock", default="sim", choices=("sim", "wall"),
                   help="sim: lockstep on simulated time (default, deterministic); wall: real time, the "
                        "plant's 4 kHz tick is the sampling clock")
    p.add_argument("--control-delay", type=int, default=None, metavar="N",
                   help="computational delay in samples: the command computed from sample k acts over "
                        "[t_{k+N}, t_{k+N+1}) (default: the scenario's; wall clock: >= 1, default 2)")
    p.add_argument("--out", required=True, help="bag folder to create (must not exist or be empty)")
    p.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    p.add_argument("--timeout", type=float, default=None,
                   help="wall-clock bound of the whole run [s] (default 60 s + 10 x the scenario "
                        "duration for wall, + 5 ms per step for sim)")
    p.add_argument("--domain-id", type=int, default=None,
                   help="ROS_DOMAIN_ID for the nodes (default: the environment's, else 0)")
    p.add_argument("--namespace", default="/", metavar="NS",
                   help="start every node under NS (-r __ns:=NS), record and analyse NS's topics; the "
                        "plant publishes no /clock then (several stacks can share a domain)")
    p.add_argument("--logs", default=None, help="keep the nodes' stdout/stderr in this folder (new or empty)")
    p.add_argument("--pin-cpus", action="store_true",
                   help="pin the plant to the first CPU this process may use and the controller to the second "
                        "(lockstep 1.2-1.6x the steps/s with the recorder on an otherwise idle 2-core machine, "
                        "docs/BENCHMARKS.md; worse if those CPUs are busy; the wall clock pins through the nodes' "
                        "cpu_affinity, where unpinned, the default, held more deadlines here: a FIFO loop free on "
                        "every CPU moves away from one the host takes)")
    p.add_argument("--no-realtime", action="store_true",
                   help="wall clock: no SCHED_FIFO, memory locking or CPU latency request (default: "
                        "plant, controller and profile at FIFO 60/55/50, memory locked, the plant holding "
                        "cpu_dma_latency 0); sim clock: no CPU latency request "
                        "(default: held by this process over the run, when the OS allows)")
    p.add_argument("--wake-margin", type=float, default=None, metavar="S",
                   help="wall clock: the plant sleeps to S seconds before each tick's deadline and "
                        "busy-waits the rest (its node parameter wake_margin; e.g. 40e-6 trades CPU for "
                        "tick jitter, docs/BENCHMARKS.md; default 0: sleep to the deadline)")
    p.add_argument("--command-plan", type=int, default=None, metavar="M",
                   help="MPC: every command carries the controller's closed-loop plan of the next M samples, "
                        "which the plant applies for a command that does not come in time (its node parameter "
                        f"command_plan; default: {WALL_COMMAND_PLAN} on the wall clock with {WALL_SOLVER}, else 0: "
                        "none; 0 turns it off). Measured on this 2-vCPU VM, wall clock, delay 2, under a "
                        "hog taking 20 %% of each CPU in 2 ms bursts: with --solver explicit_c and M = 16 the "
                        "paper's claims held in 13 of 13 runs and a 60 s run, against 0 of 19 without; it costs "
                        "M law evaluations per sample (explicit_c, in its C: 4 us for M = 16; DAQP 8 us each), "
                        "docs/BENCHMARKS.md")
    p.add_argument("--no-record", action="store_true", help=argparse.SUPPRESS)   # benchmarks
    return p


def _node_stats(bag) -> dict:
    """The last /diagnostics summary of the plant and of the controller in the bag (the fallback
    when a node's final stats line is missing)."""
    from .deadlines import node_stats
    return node_stats(bag)


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    from .recording import read_trace
    from backlash_common.scenario import load_scenario
    from backlash_common.topics import validate_namespace
    args.namespace = validate_namespace(args.namespace, "--namespace")
    scenario = load_scenario(args.scenario)
    from .outputs import check_new_folder
    check_new_folder(args.out, "--out")
    if args.logs is not None:
        check_new_folder(args.logs, "--logs")
    if args.timeout is not None and not args.timeout > 0:
        raise ConfigError(f"--timeout {args.timeout!r}: must be > 0 s")
    from .launch import check_choices, resolve_delay
    check_choices(args.controller, args.config, args.solver)
    args.control_delay = resolve_delay(scenario, args.clock, args.control_delay)
    node_params = None
    if args.wake_margin is not None:
        if args.clock != "wall":
            raise ConfigError("--wake-margin: wall clock only (--clock wall)")
        from backlash_common.parameters import NodeConfigError
        from backlash_plant.plant_node import WAKE_MARGIN
        try:
            WAKE_MARGIN.check(args.wake_margin)
        except NodeConfigError:
            raise ConfigError(f"--wake-margin {args.wake_margin!r}: must be {WAKE_MARGIN.constraints()}") from None
        node_params = {"plant": {"wake_margin": args.wake_margin}}
    if args.command_plan is not None:
        if args.controller != "mpc":
            raise ConfigError("--command-plan: the MPC's only (--controller mpc)")
        from backlash_common.parameters import NodeConfigError
        from backlash_mpc.mpc_node import node_params as mpc_params
        spec = next(q for q in mpc_params() if q.name == "command_plan")
        try:
            spec.check(args.command_plan)
        except NodeConfigError:
            raise ConfigError(f"--command-plan {args.command_plan!r}: must be {spec.constraints()}") from None
    choice = resolve(scenario, args.controller, args.clock, args.config, args.solver, args.command_plan,
                     control_delay=args.control_delay, build=True)
    args.solver, args.command_plan = choice.solver, choice.command_plan
    if choice.note:
        print(f"backlash run: note: {choice.note}", file=sys.stderr, flush=True)
    if args.command_plan is not None:
        node_params = dict(node_params or {}, controller={"command_plan": args.command_plan})

    def progress(text):
        if not args.json:
            print(text, file=sys.stderr, flush=True)

    logs = args.logs if args.logs is not None else tempfile.mkdtemp(prefix="backlash-run-")
    keep = args.logs is not None
    try:
        facts = run(scenario, args.controller, args.out, config=args.config, solver=args.solver,
                    clock=args.clock, timeout=args.timeout, domain_id=args.domain_id, logs=logs,
                    record=not args.no_record, progress=progress, pin_cpus=args.pin_cpus,
                    namespace=args.namespace, control_delay=args.control_delay,
                    realtime=not args.no_realtime, node_params=node_params)
    except RunError as exc:
        print(f"backlash run: error: {exc}\n(node logs in {logs})", file=sys.stderr)
        return 1
    except BaseException:
        if not keep:
            shutil.rmtree(logs, ignore_errors=True)
        raise
    try:
        return _report(args, scenario, facts, read_trace)
    finally:
        if not keep and not facts.get("keep_logs"):
            shutil.rmtree(logs, ignore_errors=True)


def _report(args, scenario, facts, read_trace) -> int:
    if args.no_record:
        print(json.dumps(facts))
        return 0
    from .metrics import compute_metrics, format_table
    label = args.controller if args.config is None else f"{args.controller}:{args.config}"
    trace = read_trace(args.out, label=label, namespace=args.namespace)
    metrics = compute_metrics(trace)
    n_expected = scenario.n_steps + 1
    n_samples = len(trace.t)
    stats = _node_stats(args.out)
    final = facts.get("stats", {})
    plant = final.get("plant") or stats.get("plant", {})
    metrics["bag"] = str(args.out)
    metrics["clock"] = args.clock
    metrics["control_delay"] = facts.get("control_delay", args.control_delay)
    metrics["namespace"] = args.namespace
    if args.controller == "mpc":             # what the run used (backlash_tools.wall_defaults)
        from backlash_mpc.controller import SOLVER_NAMES
        metrics["solver"] = args.solver or scenario.mpc.get("solver", SOLVER_NAMES[0])
        metrics["command_plan"] = args.command_plan or 0
    metrics["samples"] = n_samples
    metrics["steps"] = plant.get("steps", n_samples - 1)
    run_wall = plant.get("run_wall_time")
    metrics["wall_time"] = run_wall
    metrics["real_time_factor"] = scenario.duration / run_wall if run_wall else None
    metrics["steps_per_second"] = plant.get("steps_per_second")
    metrics["total_wall_time"] = facts.get("total_wall_time")
    metrics["pinned_cpus"] = facts.get("pinned_cpus")     # {plant: [cpu], controller: [cpu]} or None
    keep = ("watchdog_trips", "zero_torque_steps", "late_commands", "missed_periods", "dropped_periods",
            "rejected_commands", "latency_median", "latency_p99", "tick_missed_share", "tick_late_share",
            "deadlines", "deadline_misses", "held_steps", "cpu_per_period", "commander_refusals",
            "commander_closings", "unpublished_samples", "loop_cpu_per_period", "tick_cpu_per_period",
            "executor_cpu_per_period")
    metrics["plant"] = {k: plant[k] for k in keep if k in plant}
    ctrl = final.get(args.controller) or stats.get(f"{args.controller} controller", {})
    keep_c = ("samples", "fallback_count", "compute_time_median", "compute_time_p99", "tick_missed_share",
              "tick_late_share", "stale_ticks", "rejected_states", "cpu_per_sample", "skipped_samples",
              "retunes", "retunes_refused", "retune_failures", "retuned_at", "profile_waits", "stale_states",
              "stray_states", "stream_restarts", "stream_resumes", "stream_resyncs")
    metrics["controller"] = {k: ctrl[k] for k in keep_c if k in ctrl}
    if args.clock == "wall":
        from .deadlines import summary
        metrics["real_time"] = summary(plant, ctrl, scenario.period, steal=facts.get("steal"),
                                       steal_burst=facts.get("steal_burst"),
                                       watchdog_stretches=facts.get("watchdog_stretches"),
                                       samples=n_samples, expected_samples=n_expected)
    import numpy as np
    n_cmd = int(np.isfinite(trace.T_m).sum())
    # wall clock: a tick more than catchup_publish periods late steps the samples it missed but
    # publishes only the newest (unpublished_samples, never on the wire); they still reach the bag
    # in the plant's batches (record_batch). Without batches the bag is complete when it holds
    # every sample the plant published
    unpublished = int(plant.get("unpublished_samples") or 0) if args.clock == "wall" and \
        not facts.get("record_batch") else 0
    complete = (n_samples == n_expected - unpublished if unpublished else
                n_samples == n_expected and n_cmd == scenario.n_steps)
    if args.json:
        json.dump(metrics, sys.stdout)
        sys.stdout.write("\n")
    else:
        print(f"scenario {scenario.name}: {scenario.duration:g} s at {1 / scenario.period:g} Hz, {label}, "
              f"clock {args.clock}, control delay {metrics['control_delay']}"
              + (f", solver {metrics['solver']}, command plan {metrics['command_plan']}" if "solver" in metrics else "")
              + ("" if args.namespace == "/" else f", namespace {args.namespace}")
              + f"; {n_samples} samples"
              + (f", {metrics['real_time_factor']:.2f}x real time" if metrics["real_time_factor"] else "")
              + f"; bag {args.out}")
        print(format_table([metrics]))
        if metrics["plant"]:
            print("plant: " + ", ".join(f"{k}={v}" for k, v in metrics["plant"].items()))
        if metrics["controller"]:
            print(f"{args.controller}: " + ", ".join(f"{k}={v}" for k, v in metrics["controller"].items()))
        if "real_time" in metrics:
            from .deadlines import format_lines
            print("\n".join(format_lines(metrics["real_time"])))
    if not complete:
        facts["keep_logs"] = True
        N = T.names(args.namespace)
        print(f"backlash run: error: incomplete bag: {n_samples} samples of {N.JOINT_STATES} (expected "
              f"{n_expected - unpublished}" + (f": {unpublished} the plant did not publish" if unpublished else "")
              + f"), {n_cmd} applied torques (expected {scenario.n_steps - unpublished}); node logs in "
              f"{facts.get('log_dir')}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    from .cli import main as _cli
    sys.exit(_cli(["run"] + sys.argv[1:]))

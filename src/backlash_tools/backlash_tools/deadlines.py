"""Deadline accounting of a wall-clock run, readable by a user: ``backlash run --json`` reports it
per run, ``backlash analyze`` shows it for a wall bag.

What a run reports (:func:`summary`; the plant's and the controller's own counters, plus the
host's CPU steal):

- ``control_delay`` N: the command computed from sample k acts over [t_{k+N}, t_{k+N+1});
- ``samples`` (in the bag) and ``expected_samples``;
- ``deadlines`` (intervals k >= N, each of which should get the command of sample k-N),
  ``deadline_misses`` (that command had not arrived at tick k: the plant applied the entry of
  the newest closed-loop plan for it, ``planned_steps``, or held the last one, or applied a newer
  late one) and ``deadline_met_share``;
- ``zero_torque_steps`` and ``watchdog_trips`` (the command held had outlived its interval by more
  than command_timeout);
- ``tick_jitter_median`` / ``_p99`` / ``_max`` [s]: how late the plant's ticks (its sampling
  clock) started after their absolute deadlines (``plant_realtime`` ``wake_margin``: how long
  before each deadline the plant stopped sleeping and busy-waited; ``cpu_dma_latency``: the PM QoS
  CPU latency request it held, us);
- ``round_trip_median`` / ``_p99`` [s]: sample k published -> command of sample k received;
- ``plant_cpu_per_period`` / ``controller_cpu_per_period`` [s] and their ``_share`` of the period
  (process CPU time, every thread of the node, per period); ``controller_skipped_samples``: samples
  the controller skipped because they had queued up behind a late one (it computes the newest);
- ``steal``: share of the machine's CPU time the hypervisor took over the run (``/proc/stat``;
  this project's machine is a VM whose host takes 0-28 % from run to run: a wall-clock figure
  means little without it); ``steal_burst`` (``seconds``, ``cpu``): the most the host took of one
  CPU within one ``command_timeout`` (a vCPU held that long stops a loop thread on it, and the
  watchdog trips although the run's share is small);
- ``watchdog_stretches``: per trip of the watchdog (the plant's first ``MAX_STRETCHES``), ``t``
  (the sample time of its first zero-torque interval), ``steps``, ``from`` / ``to`` (monotonic s
  of the trip and of the commands' return), and from ``backlash run`` ``host_steal``: what the
  host took of each CPU from ``command_timeout`` plus the control delay before the trip (the
  silence began there) to the commands' return [s].

From a bag (:func:`for_bag`): the last ``/diagnostics`` summaries of the plant and the controller
(they hold those counters) and, checked from the samples themselves, ``bag_commands_as_due``: the
intervals whose applied torque (``joint_states`` effort) equals the command computed from the
sample N before (a held command of equal value counts as applied, so this is an upper bound of the
plant's own count).
"""
from __future__ import annotations

import json
import math

import numpy as np

from backlash_common import topics as T

#: the keys of a summary, in the order they are printed
KEYS = ("control_delay", "samples", "expected_samples", "deadlines", "deadline_misses", "deadline_met_share",
        "zero_torque_steps", "watchdog_trips", "planned_steps", "held_steps", "late_steps", "late_commands",
        "missed_periods", "dropped_periods", "tick_jitter_median", "tick_jitter_p99", "tick_jitter_max", "round_trip_median",
        "round_trip_p99", "plant_cpu_per_period", "plant_cpu_share", "controller_cpu_per_period",
        "controller_cpu_share", "controller_backlog_max", "controller_skipped_samples", "steal", "steal_burst",
        "watchdog_stretches", "period")


def _num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def summary(plant: dict, controller: dict, period: float, *, steal=None, samples=None,
            expected_samples=None, steal_burst=None, watchdog_stretches=None) -> dict:
    """The deadline accounting of one run from the nodes' final stats (see the module docstring);
    ``steal`` (0..1) as measured around the run, else the plant's own measurement; ``steal_burst``
    and ``watchdog_stretches`` as :func:`host_steal` made them, else the plant's stretches."""
    p, c = plant or {}, controller or {}
    d = {"control_delay": p.get("control_delay", c.get("control_delay")), "period": period,
         "samples": samples, "expected_samples": expected_samples}
    for k in ("deadlines", "deadline_misses", "deadline_met_share", "zero_torque_steps", "watchdog_trips",
              "planned_steps", "held_steps", "late_steps", "late_commands", "missed_periods", "dropped_periods",
              "tick_jitter_median", "tick_jitter_p99", "tick_jitter_max"):
        d[k] = p.get(k)
    d["round_trip_median"] = p.get("latency_median")
    d["round_trip_p99"] = p.get("latency_p99")
    d["plant_cpu_per_period"] = p.get("cpu_per_period")
    cpc = c.get("cpu_per_sample")
    d["controller_cpu_per_period"] = cpc
    d["plant_cpu_share"] = d["plant_cpu_per_period"] / period if _num(d["plant_cpu_per_period"]) else None
    d["controller_cpu_share"] = cpc / period if _num(cpc) else None
    d["controller_backlog_max"] = c.get("backlog_max")
    d["controller_skipped_samples"] = c.get("skipped_samples")
    st = steal if steal is not None else p.get("steal")
    d["steal"] = st if _num(st) else None
    d["steal_burst"] = steal_burst
    d["watchdog_stretches"] = watchdog_stretches if watchdog_stretches is not None else \
        p.get("watchdog_stretches")
    rt = {k[3:]: v for k, v in p.items() if k.startswith("rt_")}
    if rt:
        d["plant_realtime"] = rt
    rtc = {k[3:]: v for k, v in c.items() if k.startswith("rt_")}
    if rtc:
        d["controller_realtime"] = rtc
    return d


def host_steal(plant: dict, timeline) -> dict:
    """From a :class:`~backlash_common.stats.StealTimeline` sampled over the run and the plant's
    final stats: ``steal_burst`` and the ``watchdog_stretches`` with their ``host_steal`` (see the
    module docstring); {} without the plant's ``command_timeout``."""
    timeout = plant.get("command_timeout")
    if not _num(timeout):
        return {}
    delay, per = plant.get("control_delay"), plant.get("period")
    lead = timeout + (delay * per if _num(delay) and _num(per) else 0.0)
    stretches = [dict(s, host_steal=timeline.within(int((s["from"] - lead) * 1e9), int(s["to"] * 1e9)))
                 for s in plant.get("watchdog_stretches") or ()]
    return {"steal_burst": timeline.burst(timeout), "watchdog_stretches": stretches}


def _ms(v) -> str:
    return "-" if not _num(v) else f"{v * 1e3:.0f} ms"


def _us(v) -> str:
    return "-" if not _num(v) else f"{v * 1e6:.0f} us"


def _pct(v, digits=2) -> str:
    return "-" if not _num(v) else f"{100 * v:.{digits}f} %"


def format_lines(d: dict) -> list[str]:
    """The summary as a few lines of text."""
    n, per = d.get("control_delay"), d.get("period") or 0.0
    lines = []
    head = f"real time: control delay {n}" + (f" ({n * per * 1e6:.0f} us)" if _num(n) and per else "")
    if _num(d.get("samples")):
        head += f"; {d['samples']}" + (f"/{d['expected_samples']}" if _num(d.get("expected_samples")) else "") \
            + " samples"
    if _num(d.get("deadlines")):
        met = d["deadlines"] - (d.get("deadline_misses") or 0)
        head += f"; deadlines met {met}/{d['deadlines']} ({_pct(d.get('deadline_met_share'))})"
    if _num(d.get("planned_steps")) and d["planned_steps"]:
        head += f" ({d['planned_steps']} missed ones from a plan)"
    head += f"; zero-torque steps {d.get('zero_torque_steps', '-')}"
    lines.append(head)
    prt = d.get("plant_realtime") or {}
    wm, lat = prt.get("wake_margin"), prt.get("cpu_dma_latency")
    notes = ([f"wake margin {_us(wm)}"] if _num(wm) and wm > 0 else []) + \
        ([f"CPU latency request {lat} us"] if _num(lat) else [])
    lines.append(f"  plant tick jitter median {_us(d.get('tick_jitter_median'))}, p99 "
                 f"{_us(d.get('tick_jitter_p99'))}, max {_us(d.get('tick_jitter_max'))}"
                 + (f" ({', '.join(notes)})" if notes else "") + "; round trip median "
                 f"{_us(d.get('round_trip_median'))}, p99 {_us(d.get('round_trip_p99'))}; missed periods "
                 f"{d.get('missed_periods', '-')}, late commands {d.get('late_commands', '-')}")
    lines.append(f"  CPU per period: plant {_us(d.get('plant_cpu_per_period'))} "
                 f"({_pct(d.get('plant_cpu_share'), 0)}), controller {_us(d.get('controller_cpu_per_period'))} "
                 f"({_pct(d.get('controller_cpu_share'), 0)}); host CPU steal {_pct(d.get('steal'), 1)}"
                 + (f", at most {_ms(b['seconds'])} of CPU {b['cpu']} within a command timeout"
                    if (b := d.get("steal_burst")) else ""))
    stretches = d.get("watchdog_stretches") or []
    for s in stretches[:3]:
        host = s.get("host_steal")
        lines.append(f"  watchdog: zero torque from t = {s['t']:.6f} s for {s['steps']} steps"
                     + ("" if not host else "; the host took " + ", ".join(
                         f"{_ms(v)} of CPU {c}" for c, v in enumerate(host)) + " from the silence's start to its end"))
    if len(stretches) > 3:
        lines.append(f"  watchdog: {len(stretches) - 3} more stretches")
    if "bag_commands_as_due" in d:
        lines.append(f"  from the samples: {d['bag_commands_as_due']}/{d.get('bag_intervals')} intervals applied "
                     f"the command due; {d.get('bag_missing_samples', 0)} samples missing")
    return lines


# ------------------------------------------------------------------------------ bags
def node_stats(bag, diagnostics_topic: str = T.DIAGNOSTICS) -> dict:
    """The last /diagnostics summary of each node role in the bag: {"plant": {...}, "pi controller":
    {...}, ...}, values decoded (JSON where they parse). /diagnostics is global: with several stacks
    in one domain it holds theirs too."""
    from .bag import BagReader
    out = {}
    try:
        for _topic, _log, msg in BagReader(bag).messages(topics=[diagnostics_topic]):
            for st in msg.status:
                role = st.name.rsplit(": ", 1)[-1]
                vals = {}
                for kv in st.values:
                    if kv.value in ("True", "False"):
                        vals[kv.key] = kv.value == "True"
                        continue
                    try:
                        vals[kv.key] = json.loads(kv.value)
                    except ValueError:
                        vals[kv.key] = kv.value
                out[role] = vals
    except Exception:   # noqa: BLE001 - statistics are a bonus, never a failure
        pass
    return out


def applied_vs_due(bag, delay: int, namespace: str | None = None) -> dict:
    """From the samples: intervals k >= N whose applied torque (effort of sample k+1) equals the
    command computed from sample k-N, intervals checked, samples missing (gaps in the stamps)."""
    from .bag import BagReader
    from .recording import stack_namespace
    reader = BagReader(bag)
    N = T.names(stack_namespace(reader, namespace))
    eff, cmd = {}, {}
    for topic, _log, msg in reader.messages(topics=[t for t in (N.JOINT_STATES, N.MOTOR_TORQUE_COMMAND)
                                                    if t in reader.topics]):
        s = T.stamp_ns(msg.header.stamp)
        if topic == N.JOINT_STATES:
            eff[s] = float(msg.effort[0]) if len(msg.effort) else math.nan
        else:
            cmd[s] = float(msg.effort[0]) if len(msg.effort) else math.nan
    if len(eff) < 2:
        return {}
    st = np.array(sorted(eff))
    pns = int(np.median(np.diff(st)))
    k0, k1 = int(st[0] // pns), int(st[-1] // pns)
    ok = checked = 0
    for k in range(max(k0, delay), k1):
        a = eff.get((k + 1) * pns)
        if a is None:
            continue
        checked += 1
        c = cmd.get((k - delay) * pns)
        if c is not None and c == a:
            ok += 1
    return {"bag_commands_as_due": ok, "bag_intervals": checked, "bag_samples": len(eff),
            "bag_missing_samples": (k1 - k0 + 1) - len(eff)}


def for_bag(bag, namespace: str | None = None):
    """The deadline accounting of a wall-clock bag (None for a sim-clock or offline bag)."""
    stats = node_stats(bag)
    plant = stats.get("plant", {})
    if plant.get("clock") != "wall":
        return None
    ctrl = next((v for k, v in stats.items() if k.endswith("controller")), {})
    d = summary(plant, ctrl, float(plant.get("period", 250e-6)))
    n = plant.get("control_delay")
    if isinstance(n, int):
        d.update(applied_vs_due(bag, n, namespace))
        if "bag_samples" in d:
            d["samples"] = d["bag_samples"]
    if isinstance(plant.get("steps"), int) and not plant.get("dropped_periods"):
        d["expected_samples"] = plant["steps"] + 1
    return d

"""The computational-delay section of docs/RESULTS.md: the paper's benchmark with a delay of 1 and
2 samples (the command computed from sample k acts over [t_{k+N}, t_{k+N+1})), for both paper
scenarios: the MPC with the delay compensation (prediction N samples ahead with its design
model, ``backlash_mpc.delay``), the same MPC without it, and the PI, beside delay 0; and the
compensated MPC at the longer delays of ``LONG_DELAYS`` (how long a deadline it tolerates).

    python -m backlash_tools.delaydoc                         # print the section
    python -m backlash_tools.delaydoc --update docs/RESULTS.md  # replace (or append) it in the page

Offline (``backlash_tools.sim.simulate``, the code of ``backlash sim --control-delay N``); the ROS
nodes give the same numbers in lockstep (``backlash run --clock sim --control-delay N``, tested
bit for bit), and a wall-clock run wherever no deadline was missed.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

HEADING = "## Computational delay (beyond the paper)"
SCENARIOS = ("paper_fig3", "paper_fig3_steady")
DELAYS = (0, 1, 2)
#: the longer delays of the compensated MPC alone: the deadline a host that stalls needs
LONG_DELAYS = (3, 4, 6, 8, 10, 12, 13, 14, 16)
#: (label, controller, compensate) of each row set
SETUPS = (("MPC paper-tuned, compensated", "mpc", True), ("MPC paper-tuned, not compensated", "mpc", False),
          ("PI conditional_integration", "pi", True))


def measure() -> dict:
    """{(scenario, setup label, delay): metrics} of every run of the section."""
    from backlash_common.scenario import load_scenario
    from .metrics import compute_metrics
    from .sim import make_controller, simulate
    out = {}
    for name in SCENARIOS:
        sc = load_scenario(name)
        for label, kind, comp in SETUPS:
            for n in DELAYS:
                if n == 0 and not comp:
                    continue
                ctrl = make_controller(sc, kind, control_delay=n, compensate_delay=comp)
                res = simulate(sc, kind, ctrl=ctrl, control_delay=n)
                out[(name, label, n)] = compute_metrics(res.trace())
        for n in LONG_DELAYS:
            res = simulate(sc, "mpc", control_delay=n)
            m = out[(name, SETUPS[0][0], n)] = compute_metrics(res.trace())
            impacts = [e for e in res.events if e.kind == "impact"]
            m["hardest_impact_time"] = max(impacts, key=lambda e: e.relative_speed).time if impacts else None
    return out


def holds(m: dict) -> bool:
    """The MPC's claims: 0 rebounds, every impact below 1 rad/s."""
    return m["rebounds"] == 0 and m["max_impact_speed"] < 1.0


def longest(r: dict) -> int:
    """The longest delay up to which the compensated MPC keeps its claims on both scenarios at
    every delay measured."""
    ok = 0
    for n in sorted(set(DELAYS[1:]) | set(LONG_DELAYS)):
        if not all(holds(r[(name, SETUPS[0][0], n)]) for name in SCENARIOS):
            break
        ok = n
    return ok


def _seg(m, kind, key):
    """``key`` of the first segment of ``kind`` after t = 0 (the reversal at 75 ms, the load step)."""
    for s in m.get("segments", []):
        if s.get("kind") == kind and s.get("t_start", 0.0) > 0.0 and s.get(key) is not None:
            return s[key]
    return None


def _ms(v):
    return "-" if v is None else f"{v * 1e3:.2f}"


def section(results: dict | None = None) -> str:
    from backlash_mpc.delay import SUBSTEPS
    r = measure() if results is None else results
    lines = [HEADING, "",
             "(Not written by `make results`, which keeps it: `python -m backlash_tools.delaydoc --update "
             "docs/RESULTS.md`.) A real digital controller cannot apply the command computed from sample k at "
             "t_k: with a computational delay of N samples it acts over [t_{k+N}, t_{k+N+1}) "
             "(`control_delay`, `backlash sim/run --control-delay N`; the wall-clock loop runs with N = 2 by "
             "default, docs/BENCHMARKS.md). The MPC compensates it by predicting the state N samples ahead "
             "with its design model and the N torques already committed (`backlash_mpc/delay.py`: each "
             "sample in the mode of Fig. 2 its start is in, a sample in which the teeth land or leave split "
             f"in {SUBSTEPS} parts); *not "
             "compensated* is the same MPC controlling the measured state as if there were no delay. The PI "
             "uses the delayed command as it is. Offline runs at 4 kHz, exact plant; the nodes give the same "
             "numbers in lockstep (tested bit for bit).", ""]
    cols = ("impacts", "rebounds", "max impact [rad/s]", "max rebound [rad/s]", "t90 after the reversal [ms]",
            "load-step dip [rad/s]", "final error [rad/s]", "IAE [rad]", "fallback steps")
    for name in SCENARIOS:
        lines += [f"### `{name}`", "", "| controller | delay | " + " | ".join(cols) + " |",
                  "|---|---|" + "---|" * len(cols)]
        for label, _kind, comp in SETUPS:
            for n in DELAYS:
                m = r.get((name, label, n))
                if m is None:
                    continue
                t90 = _seg(m, "reference_step", "t90")
                t0 = _seg(m, "reference_step", "t_start")
                dip = _seg(m, "load_step", "dip")
                cells = [str(m["impacts"]), str(m["rebounds"]), f"{m['max_impact_speed']:.3f}",
                         f"{m['max_rebound_speed']:.3f}", _ms(None if t90 is None or t0 is None else t90 - t0),
                         "-" if dip is None else f"{dip:+.2f}", f"{m['final_speed_error']:+.4f}",
                         f"{m['iae']:.3f}", str(m["fallback_steps"])]
                lines.append(f"| {label} | {n} | " + " | ".join(cells) + " |")
        lines.append("")
    ok = all(r[(name, SETUPS[0][0], n)]["rebounds"] == 0 and r[(name, SETUPS[0][0], n)]["max_impact_speed"] < 1.0
             for name in SCENARIOS for n in (1, 2))
    worst = max(r[(name, SETUPS[0][0], n)]["max_impact_speed"] for name in SCENARIOS for n in (1, 2))
    unc = {(name, n): r[(name, SETUPS[1][0], n)]["rebounds"] for name in SCENARIOS for n in (1, 2)}
    pi = {(name, n): r[(name, SETUPS[2][0], n)]["rebounds"] for name in SCENARIOS for n in (1, 2)}
    lines += ["**Goal** (the MPC still has 0 rebounds and impacts below 1 rad/s with delays 1 and 2 on both "
              f"scenarios): {'met' if ok else 'NOT met'}; the largest impact of the compensated MPC is "
              f"{worst:.3f} rad/s. Without the compensation the MPC rebounds "
              + ", ".join(f"{v} times ({k[0]}, delay {k[1]})" for k, v in unc.items())
              + "; the PI rebounds " + ", ".join(f"{v} ({k[0]}, delay {k[1]})" for k, v in pi.items()) + ".", ""]
    lines += ["### How long a delay the compensation holds", "",
              "A loop on a host that stalls it for a while meets its deadlines only with a delay longer than "
              "the stall (docs/BENCHMARKS.md, \"A deadline longer than the stalls\"); the compensated MPC at "
              "longer delays (rebounds, largest impact [rad/s]):", "",
              "| delay [samples] | [ms] | " + " | ".join(f"`{name}`" for name in SCENARIOS) + " |",
              "|---|---|" + "---|" * len(SCENARIOS)]
    for n in sorted(set(DELAYS[1:]) | set(LONG_DELAYS)):
        lines.append(f"| {n} | {n * 0.25:g} | " + " | ".join(
            f"{r[(name, SETUPS[0][0], n)]['rebounds']}, {r[(name, SETUPS[0][0], n)]['max_impact_speed']:.3f}"
            for name in SCENARIOS) + " |")
    n = longest(r)
    lines += ["", f"The claims hold on both scenarios up to a delay of {n} samples ({n * 0.25:g} ms)."]
    after = [d for d in sorted(LONG_DELAYS) if d > n]
    if after:
        d = after[0]
        when = {name: r[(name, SETUPS[0][0], d)].get("hardest_impact_time") for name in SCENARIOS}
        lines[-1] += (f" At {d} the hardest landing is at " + ", ".join(
            f"{_ms(t)} ms on `{name}`" for name, t in when.items())
            + f" (the load step is at {_ms(_load_step())} ms). The prediction holds T_l at its value at t_k "
            "over the delay: a load step within the delay is a disturbance it cannot foresee, and the longer "
            "the delay, the later the torque that answers it acts (told T_l ahead, the same prediction keeps "
            "the claims at 13 and 14 on both scenarios: tests/test_delaydoc.py). Before the prediction split "
            "the samples in which the teeth land or leave, the claims held up to 8 samples only.")
    lines.append("")
    return "\n".join(lines)


def _load_step() -> float:
    """The time of the paper scenario's load step [s]."""
    from backlash_common.scenario import load_scenario
    return load_scenario(SCENARIOS[0]).load_torque.change_times()[0]


def update(page: str, text: str) -> str:
    """``page`` with its delay section replaced by ``text`` (appended if it has none)."""
    lines = page.splitlines(keepends=True)
    start = next((i for i, ln in enumerate(lines) if ln.strip() == HEADING), None)
    if start is None:
        return page.rstrip("\n") + "\n\n" + text.rstrip("\n") + "\n"
    end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("## ")), len(lines))
    return "".join(lines[:start]) + text.rstrip("\n") + "\n" + ("\n" + "".join(lines[end:]) if end < len(lines) else "")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m backlash_tools.delaydoc", description=__doc__.split("\n\n")[0])
    ap.add_argument("--update", metavar="PAGE", help="replace (or append) the section in this Markdown page")
    a = ap.parse_args(argv)
    text = section()
    if a.update:
        p = Path(a.update)
        p.write_text(update(p.read_text(), text))
        print(f"{p}: section '{HEADING[3:]}' written")
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

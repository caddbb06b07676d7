"""The MPC's solver and closed-loop plan on ``backlash run --clock wall`` where the command line and
the scenario are silent: the generated C law (``explicit_c``) with a plan of
:data:`WALL_COMMAND_PLAN` samples, where the configuration and the machine allow it; else the node's
defaults (DAQP, no plan), with one line saying why. ``backlash run`` builds the C law first (a
compiler that fails on it: DAQP too), into the cache the node then loads.

Measured (docs/BENCHMARKS.md, "the closed-loop plan in the nodes"): at the default delay 2 under
20 % steal in 2 ms bursts, explicit_c with a plan of 16 held the paper's claims in 13 of 13 runs
and over 60 s, DAQP without a plan in 0 of 15 and explicit_c without one in 0 of 4; a plan of 16
costs 4 us per sample in the C, 125 us with DAQP (more than the controller's budget)."""
from __future__ import annotations

from dataclasses import dataclass

#: the wall clock's MPC solver where a C compiler is found and the configuration has no gap estimator
WALL_SOLVER = "explicit_c"
#: the wall clock's plan with WALL_SOLVER (samples): 4 ms, a 2 ms stall and the controller's way
#: back after it (8, the stall alone, held the claims in 3 of 4 runs)
WALL_COMMAND_PLAN = 16


@dataclass(frozen=True)
class MpcChoice:
    """What a run passes on: ``solver`` None = the node's default (the scenario's ``mpc.solver``,
    else daqp), ``command_plan`` None = the node's (0); ``note``: why the wall default was not
    taken (one line), else None."""

    solver: str | None
    command_plan: int | None
    note: str | None = None


def resolve(scenario, controller: str, clock: str, config=None, solver=None, command_plan=None, *,
            control_delay: int | None = None, build: bool = False) -> MpcChoice:
    """The solver and plan of a run (``--solver``, ``--command-plan`` as given, None if not).
    ``build``: build the C law the node will load (for ``control_delay``, into the cache it reads,
    so that the node configures at once), and run DAQP if the compiler fails on it."""
    if controller != "mpc" or clock != "wall":
        return MpcChoice(solver, command_plan)
    from backlash_mpc.controller import SOLVER_NAMES
    note = None
    if solver is None and "solver" not in scenario.mpc:
        from backlash_mpc.config import DEFAULT_CONFIG, load_config
        name = config or scenario.mpc.get("config", DEFAULT_CONFIG)
        if load_config(name).gap_estimator is not None:
            note = (f"configuration {name!r} has a gap estimator, which the generated C lacks: "
                    "the MPC runs DAQP without a command plan")
        else:
            from backlash_mpc.explicit_c import CompilerError, find_compiler
            try:
                find_compiler()
                if build:
                    from backlash_mpc import SwitchedMPC
                    SwitchedMPC.from_scenario(scenario, name, WALL_SOLVER, control_delay=control_delay)
                solver = WALL_SOLVER
            except CompilerError as exc:
                note = f"{exc}: the MPC runs DAQP without a command plan"
    used = solver or scenario.mpc.get("solver", SOLVER_NAMES[0])
    if command_plan is None and used == WALL_SOLVER:
        command_plan = WALL_COMMAND_PLAN
    return MpcChoice(solver, command_plan, note)

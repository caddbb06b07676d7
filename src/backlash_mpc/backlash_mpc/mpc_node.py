"""``mpc_node``: the switched MPC (SwitchedMPC) as a ROS 2 node.

Topics, clocks and the handling of bad input are those of
:class:`backlash_common.controller_node.ControllerNode`. Parameters, on top of the common ones:
``config`` (named configuration or YAML path; default the scenario's ``mpc.config`` or
paper-tuned) and ``solver`` (daqp, osqp, explicit; default the scenario's ``mpc.solver`` or
daqp), ``compensate_delay`` (with ``control_delay`` N >= 1, predict the state N samples
ahead; default true) and ``command_plan`` (M: the closed-loop plan each command carries,
``SwitchedMPC.plan``; default 0). With a scenario the controller is built by ``SwitchedMPC.from_scenario``,
exactly as ``backlash sim`` builds it (plant parameters of the scenario, tau = its period, the
node's control delay).
The design (and, for the explicit law, the region computation or cache load) happens in
``on_configure`` (at start with ``autostart``), before the node subscribes; ``/controller_state`` carries the active mode code (+-1 contact,
+-2 backlash) and the fallback flag of every step.

Live retuning (``ros2 param set``, backlash_common.retune): ``config``, ``config_overrides``
(weights, horizons, any field of the configuration), ``solver`` and ``compensate_delay`` are
checked in the callback (a bad value is refused in one line), then the controller is redesigned
off the loop (``SwitchedMPC.redesign``, explicit regions included) while the old law keeps
running, and swapped in at a sample boundary (``SwitchedMPC.take_over``: u_{k-1}, the switching
memory and the committed torques carry over). Wall clock: at the first sample after the design
finished; sim clock: the next sample waits for the design, so the change applies at the first
sample computed after it was accepted (deterministic).
"""
from __future__ import annotations

from backlash_common.controller_node import ControllerNode
from backlash_plant.estimation import SampleFrontEnd
from backlash_common.parameters import NodeConfigError, P
from backlash_common.retune import Retuner, set_parameters_result
from backlash_common.runner import run_node
from backlash_common.validation import ConfigError

from .config import DEFAULT_CONFIG, available_configs, load_config, with_overrides
from .controller import SOLVER_NAMES, SwitchedMPC

NODE_NAME = "mpc"
SOLVERS = SOLVER_NAMES
#: the longest closed-loop plan (command_plan), 16 ms at 4 kHz: a plan longer than a stall is idle work
MAX_PLAN = 64
#: when a live change of the MPC takes effect (descriptions)
SWAP = "; a change is redesigned off the loop and swapped in at a sample boundary"


def node_params(scenario=None) -> tuple:
    """The parameters of mpc_node beyond ControllerNode's COMMON_PARAMS, with the defaults it
    uses for ``scenario`` (its ``mpc:`` section; None: none)."""
    mpc = scenario.mpc if scenario is not None else {}
    return (
        P("config", mpc.get("config", DEFAULT_CONFIG), "MPC configuration: a name in "
          f"backlash_mpc/config ({', '.join(available_configs())}) or a YAML path" + SWAP, live=True),
        P("config_overrides", "", "fields deep-merged over config, as YAML (weights, horizons, bounds, "
          "switching), e.g. {contact: {R: 10.0}, backlash: {N: 15}} (weight maps Q, P replaced as a whole); "
          "empty: none" + SWAP, live=True),
        P("solver", mpc.get("solver", SOLVERS[0]), "QP solver, or the explicit law" + SWAP, choices=SOLVERS,
          live=True),
        P("compensate_delay", True, "with control_delay N >= 1: predict the state N samples ahead with the "
          "design model and the committed torques, and control that (false: control the measured state, "
          "as if there were no delay)" + SWAP, live=True),
        P("command_plan", 0, "M >= 1: every command carries this controller's closed-loop plan of the next M "
          "samples (its law on its design model from the sample, w_ref and T_l held; joints motor/plan/1..M), "
          "which the plant applies for a command that does not come in time, and after such an outage the "
          "controller resumes from the plan; costs M more law evaluations per sample (docs/BENCHMARKS.md); "
          "needs compensate_delay; 0: none", unit="samples", ge=0, le=MAX_PLAN),
    )


def design_config(values: dict):
    """The configuration ``values`` (config, config_overrides) ask for: the name or path itself
    without overrides (as backlash sim builds it), else the loaded MPCConfig with them merged."""
    if not values["config_overrides"].strip():
        return values["config"]
    return with_overrides(load_config(values["config"]), values["config_overrides"])


class MPCNode(ControllerNode):
    kind = "mpc"
    front_end = staticmethod(SampleFrontEnd)   # encoders: the estimator in the sample handler

    def __init__(self, context=None, node_name: str = NODE_NAME, **kwargs):
        super().__init__(node_name, context=context, **kwargs)

    def configure(self) -> None:
        """on_configure: ControllerNode's, i.e. the design (and the explicit regions) happen here."""
        super().configure()
        self.get_logger().info(f"mpc: solver={self.ctrl.solver_name} control_delay={self.delay} "
                               f"compensate_delay={self.cfg['compensate_delay']}")

    def extra_params(self, scenario):
        return node_params(scenario)

    def build_controller(self, scenario, values):
        try:
            kw = dict(control_delay=self.delay, compensate_delay=values["compensate_delay"],
                      plan_horizon=values["command_plan"])
            cfg = design_config(values)
            if scenario is not None:
                core = SwitchedMPC.from_scenario(scenario, cfg, values["solver"], **kw)
            else:
                core = SwitchedMPC(cfg, plant_params=None, tau=self.period, solver=values["solver"], **kw)
        except (ConfigError, ValueError, FileNotFoundError) as exc:
            raise NodeConfigError(f"parameters config = {values['config']!r}, config_overrides = "
                                  f"{values['config_overrides']!r}, solver = {values['solver']!r}, command_plan = "
                                  f"{values['command_plan']}: {exc}") from None

        def plan(v):                 # the callback's check: every field of the configuration
            if v["command_plan"] and self.delay and not v["compensate_delay"]:
                raise ValueError(f"compensate_delay = false: command_plan = {v['command_plan']} needs the delay "
                                 "prediction (set command_plan 0 at start to control without it)")
            return load_config(design_config(v)), v["solver"], v["compensate_delay"]

        # live: redesigned off the loop (a worker thread on the wall clock), swapped in at a sample
        # (the design and explicit regions in a child process: they would hold the loop's GIL)
        self.retuner = Retuner(self, node_params(scenario), values, check=plan,
                               build=lambda q: core.redesign(*q, apart=not self.sim),
                               install=core.take_over, sim=self.sim, background=True).attach()
        return core

    def retune(self, params):
        return set_parameters_result(self.retuner, params)


def main(args=None) -> int:
    return run_node(lambda ctx: MPCNode(context=ctx, own_loop=True), args, prog="mpc_node")


if __name__ == "__main__":
    raise SystemExit(main())

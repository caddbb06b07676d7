"""``mpc_node``: the switched MPC (SwitchedMPC) as a ROS 2 node.

Topics, clocks and the handling of bad input are those of
:class:`backlash_plant.controller_node.ControllerNode`. Parameters, on top of the common ones:
``config`` (named configuration or YAML path; default the scenario's ``mpc.config`` or
paper-tuned) and ``solver`` (daqp, osqp, explicit; default the scenario's ``mpc.solver`` or
daqp). With a scenario the controller is built by ``backlash_tools.sim.make_controller``,
exactly as ``backlash sim`` builds it (plant parameters of the scenario, tau = its period).
The design (and, for the explicit law, the region computation or cache load) happens at start,
before the node subscribes; ``/controller_state`` carries the active mode code (+-1 contact,
+-2 backlash) and the fallback flag of every step.
"""
from __future__ import annotations

from backlash_plant.controller_node import ControllerNode
from backlash_plant.node_common import NodeConfigError, P, run_node
from backlash_plant.validation import ConfigError

NODE_NAME = "mpc"
SOLVERS = ("daqp", "osqp", "explicit")


class MPCNode(ControllerNode):
    kind = "mpc"

    def __init__(self, context=None, node_name: str = NODE_NAME, **kwargs):
        super().__init__(node_name, context=context, **kwargs)

    def extra_params(self, scenario):
        mpc = scenario.mpc if scenario is not None else {}
        return (
            P("config", mpc.get("config", "paper-tuned"), "MPC configuration: a name in "
              "backlash_mpc/config (paper-tuned, paper-literal, tuned-hysteresis) or a YAML path"),
            P("solver", mpc.get("solver", "daqp"), "QP solver, or the explicit law", choices=SOLVERS),
        )

    def build_controller(self, scenario, values):
        try:
            if scenario is not None:
                from backlash_tools.sim import make_controller
                return make_controller(scenario, "mpc", values["config"], values["solver"])
            from backlash_mpc import SwitchedMPC
            return SwitchedMPC(values["config"], plant_params=None, tau=self.period, solver=values["solver"])
        except (ConfigError, ValueError, FileNotFoundError) as exc:
            raise NodeConfigError(f"parameters config = {values['config']!r}, solver = "
                                  f"{values['solver']!r}: {exc}") from None


def main(args=None) -> int:
    return run_node(lambda ctx: MPCNode(context=ctx), args, prog="mpc_node")


if __name__ == "__main__":
    raise SystemExit(main())

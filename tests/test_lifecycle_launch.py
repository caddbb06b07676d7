"""launch/backlash.launch.xml against ``backlash run``'s plan (backlash_tools.launch.plan).

The launch package is not on PyPI here, so the XML is read with xml.etree and evaluated the way
the ROS 2 XML front end does: ``$(var NAME)`` is the argument's (or ``<let>``'s) value,
``$(eval 'EXPR')`` a Python expression, ``if``/``unless`` keep or drop an element, parameter
values are typed as YAML. For every combination of controller, clock, namespace, recording,
real time, config and solver the nodes it starts (package, executable, name, namespace,
launch-prefix niceness, arguments) and their parameters must be the plan's; a parameter the plan
does not give must be at the node's own default there (the node gets the same value).
"""
from __future__ import annotations

import itertools
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml

from backlash_common.node_parameters import effective_delay
from backlash_common.scenario import load_scenario
from backlash_tools.launch import NODE_MODULES, plan, resolve_delay
from backlash_tools.nodes_doc import node_specs

REPO = Path(__file__).resolve().parents[1]
LAUNCH = REPO / "src" / "backlash_tools" / "launch" / "backlash.launch.xml"
SCENARIO = str(REPO / "scenarios" / "paper_fig3.yaml")

_VAR = re.compile(r"\$\(var ([A-Za-z_][A-Za-z0-9_]*)\)")
_EVAL = re.compile(r"^\$\(eval '(.*)'\)$", re.S)


def _subst(text: str, env: dict) -> str:
    """``$(var x)`` replaced, then a whole-value ``$(eval '...')`` evaluated (its \\' are quotes)."""
    text = _VAR.sub(lambda m: env[m.group(1)], text)
    m = _EVAL.match(text)
    if m:
        return str(eval(m.group(1).replace("\\'", "'"), {}, {}))   # noqa: S307 - the launch file's own
    return text


def _true(text: str) -> bool:
    v = text.strip().lower()
    assert v in ("true", "false"), f"condition {text!r} is not true/false"
    return v == "true"


def _typed(text: str):
    return yaml.safe_load(text) if text != "" else ""


def evaluate(args: dict) -> list[dict]:
    """The nodes the launch file starts with ``args``: dicts of package, executable, name,
    namespace, prefix, args, params (typed)."""
    root = ET.parse(LAUNCH).getroot()
    env = {}
    for a in root.iter("arg"):
        name = a.get("name")
        if name in args:
            env[name] = str(args[name])
        else:
            assert a.get("default") is not None, f"launch arg {name!r} has no default: give it"
            env[name] = a.get("default")
    unknown = set(args) - set(env)
    assert not unknown, f"not launch args: {unknown}"
    nodes = []

    def keep(el) -> bool:
        if el.get("if") is not None and not _true(_subst(el.get("if"), env)):
            return False
        if el.get("unless") is not None and _true(_subst(el.get("unless"), env)):
            return False
        return True

    def walk(el, ns: str):
        for c in el:
            if c.tag == "let":
                env[c.get("name")] = _subst(c.get("value"), env)
            elif c.tag == "push-ros-namespace":
                ns = _subst(c.get("namespace"), env)
            elif c.tag == "group" and keep(c):
                walk(c, ns)
            elif c.tag == "node" and keep(c):
                params = {p.get("name"): _typed(_subst(p.get("value"), env)) for p in c.findall("param")}
                nodes.append(dict(package=c.get("pkg"), executable=c.get("exec"), name=c.get("name"),
                                  namespace=ns, prefix=_subst(c.get("launch-prefix") or "", env),
                                  args=_subst(c.get("args") or "", env).split(), params=params))
            elif c.tag not in ("arg", "group", "node"):
                raise AssertionError(f"launch element <{c.tag}> not understood by this test")
    walk(root, "/")
    return nodes


def _defaults(executable: str) -> dict:
    """The node's parameter defaults (no scenario section changes them for paper_fig3)."""
    return {s.name: (list(s.default) if isinstance(s.default, tuple) else s.default) for s in node_specs(executable)}


CASES = list(itertools.product(("mpc", "pi"), ("sim", "wall"), ("/", "/drive1"), (True, False), (True, False)))


@pytest.mark.parametrize("controller,clock,namespace,record,realtime", CASES,
                         ids=["-".join(map(str, c)) for c in CASES])
def test_launch_file_starts_the_plan(controller, clock, namespace, record, realtime):
    sc = load_scenario(SCENARIO)
    delay = resolve_delay(sc, clock, None)
    for config, solver in ((None, None), ("soft-landing" if controller == "mpc" else "back_calculation",
                                          "osqp" if controller == "mpc" else None)):
        expected = plan(SCENARIO, controller, "bagdir", clock=clock, delay=delay, namespace=namespace,
                        record=record, config=config, solver=solver, realtime=realtime, cpus=[0, 1])
        largs = dict(scenario=SCENARIO, controller=controller, clock=clock, namespace=namespace, out="bagdir",
                     record=str(record).lower(), realtime=str(realtime).lower(), control_delay=delay,
                     autostart="false")
        if config is not None:
            largs["config"] = config
        if solver is not None:
            largs["solver"] = solver
        got = evaluate(largs)
        assert [(n["package"], n["executable"], n["name"]) for n in got] == \
            [(p.package, p.executable, p.name) for p in expected]
        for n, p in zip(got, expected):
            assert n["namespace"] == p.remaps.get("__ns", "/"), p.name
            assert n["args"] == p.extra, p.name
            assert n["prefix"] == (f"nice -n {p.nice}" if p.nice else ""), p.name
            defaults = _defaults(p.executable)
            for k, v in n["params"].items():
                want = p.params.get(k, defaults.get(k, "<not a parameter>"))
                if k == "use_sim_time":
                    want = p.params.get(k, False)
                assert v == want, f"{p.name}: parameter {k} = {v!r} in the launch file, {want!r} in the plan"
            missing = set(p.params) - set(n["params"])
            assert not missing, f"{p.name}: the launch file does not set {missing}"
            assert NODE_MODULES[p.role if p.role != "controller" else controller] == p.module


def test_launch_defaults_are_the_nodes_and_run_rules():
    """With its defaults the launch file autostarts, and control_delay -1 resolves in the nodes
    as backlash run resolves it."""
    for clock in ("sim", "wall"):
        for name in ("paper_fig3", "paper_fig3_encoders"):
            sc = load_scenario(str(REPO / "scenarios" / f"{name}.yaml"))
            assert effective_delay(-1, sc, clock) == resolve_delay(sc, clock, None)
    got = evaluate(dict(scenario=SCENARIO))
    assert [n["name"] for n in got] == ["recorder", "mpc", "plant", "profile"]
    for n in got[1:]:
        assert n["params"]["autostart"] is True
        assert n["params"].get("control_delay", -1) == -1


@pytest.mark.parametrize("clock,realtime", [("sim", "true"), ("wall", "true"), ("wall", "false")])
def test_launch_file_passes_the_command_plan_to_the_mpc(clock, realtime):
    """command_plan (0 by default, the node's) reaches mpc_node; with solver explicit_c and 16 it is
    backlash run's wall-clock default (backlash_tools.wall_defaults)."""
    from backlash_tools.wall_defaults import WALL_COMMAND_PLAN, WALL_SOLVER
    got = evaluate(dict(scenario=SCENARIO, clock=clock, realtime=realtime, solver=WALL_SOLVER,
                        command_plan=str(WALL_COMMAND_PLAN)))
    mpc = next(n for n in got if n["name"] == "mpc")
    assert (mpc["params"]["solver"], mpc["params"]["command_plan"]) == (WALL_SOLVER, WALL_COMMAND_PLAN)
    assert next(n for n in evaluate(dict(scenario=SCENARIO, clock=clock)) if n["name"] == "mpc")["params"][
        "command_plan"] == 0 == _defaults("mpc_node")["command_plan"]


def test_launch_file_is_installed():
    setup = (REPO / "src" / "backlash_tools" / "setup.py").read_text()
    assert "launch/backlash.launch.xml" in setup or "launch/*.launch.xml" in setup

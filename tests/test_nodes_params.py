"""Node parameters: declared with type, range and description; settable by -p and by a params
YAML; a bad value is refused at start with a clear message (in process and as a process)."""
import math
import subprocess
import sys

import pytest
import rclpy
from rcl_interfaces.msg import ParameterType

from backlash_common.parameters import INT64_MAX, INT64_MIN, NodeConfigError, P, declare_parameters
from backlash_plant.plant_node import PlantNode
from backlash_pi.pi_node import PINode
from backlash_tools.bag import BagError
from backlash_tools.nodes_doc import node_specs
from backlash_tools.profile_node import ProfileNode
from backlash_tools.recorder_node import RecorderNode

from support import Harness, domain_id, params

pytestmark = pytest.mark.ros


def _node(cls, **kw):
    return lambda ctx: cls(context=ctx, parameter_overrides=params(**kw))


def _mpc(**kw):
    from backlash_mpc.mpc_node import MPCNode
    return _node(MPCNode, **kw)


def _recorder(ctx, tmp_path):
    return RecorderNode(context=ctx, parameter_overrides=params(output=str(tmp_path / "bag")))


#: parameters rclpy declares on every node
RCLPY_OWN = ("use_sim_time", "start_type_description_service")

NODES = [("plant_node", _node(PlantNode)), ("pi_node", _node(PINode)), ("profile_node", _node(ProfileNode)),
         ("mpc_node", _mpc()), ("recorder_node", None)]


@pytest.mark.parametrize("exe,make", NODES, ids=[e for e, _ in NODES])
def test_parameters_are_described(exe, make, tmp_path):
    with Harness() as h:
        node = h.add(make(h.ctx) if make else _recorder(h.ctx, tmp_path))
        names = [n for n in node._parameters if n != "use_sim_time"]
        assert names
        live = {s.name for s in node_specs(exe) if s.live}     # settable while running (retune)
        for d in node.describe_parameters(names):
            assert d.description, d.name
            assert d.type != ParameterType.PARAMETER_NOT_SET, d.name
            assert d.read_only == (d.name not in live), d.name
            if d.type in (ParameterType.PARAMETER_DOUBLE, ParameterType.PARAMETER_INTEGER):
                assert d.additional_constraints, d.name
        if make is None:
            node.close()


@pytest.mark.parametrize("exe,make", NODES, ids=[e for e, _ in NODES])
def test_declared_parameters_are_the_specifications(exe, make, tmp_path):
    """What a node declares is what docs/NODES.md is generated from: the same names in the same
    order, the defaults (no scenario), descriptions, ranges and constraints of the specifications."""
    specs = node_specs(exe)
    with Harness() as h:
        node = h.add(make(h.ctx) if make else _recorder(h.ctx, tmp_path))
        names = [n for n in node._parameters if n not in RCLPY_OWN]
        assert names == [s.name for s in specs]
        for s, d in zip(specs, node.describe_parameters(names)):
            assert d.description.startswith(s.description), s.name
            assert d.additional_constraints == s.additional_constraints(), s.name
            rng = s.descriptor_range()
            got = d.floating_point_range or d.integer_range
            assert ((got[0].from_value, got[0].to_value) if got else None) == rng, s.name
            if s.default is None:     # an unset array (x0)
                assert node.cfg[s.name] is None
            elif s.name != "output":  # the recorder's is the test's bag folder
                value = node.get_parameter(s.name).value
                expected = list(s.default) if s.kind else s.default
                assert (list(value) if isinstance(value, (list, tuple)) else value) == expected, s.name
        if make is None:
            node.close()


def test_plant_range_is_in_descriptor():
    with Harness() as h:
        node = h.add(PlantNode(context=h.ctx))
        (d,) = node.describe_parameters(["sim_wait_timeout"])
        assert d.floating_point_range[0].from_value == 0.0 and d.floating_point_range[0].to_value == 3600.0
        (c,) = node.describe_parameters(["clock"])
        assert "'sim'" in c.additional_constraints and "'wall'" in c.additional_constraints


def test_one_sided_ranges_in_descriptor():
    """A lone bound gives a range all the same: -inf/+inf or the int64 limits on the other side."""
    with Harness() as h:
        pi = h.add(PINode(context=h.ctx))
        (d,) = pi.describe_parameters(["p"])
        assert (d.floating_point_range[0].from_value, d.floating_point_range[0].to_value) == (0.0, math.inf)
        (c,) = pi.describe_parameters(["u_clamp_max"])       # +-inf allowed: no range
        assert not c.floating_point_range
        specs = (P("n", 3, "n", ge=1), P("m", 2, "m", gt=1), P("k", -5, "k", lt=0), P("x", 1.0, "x", gt=0.0),
                 P("y", -1.0, "y", le=0.0))
        node = h.add(rclpy.create_node("one_sided", context=h.ctx))
        declare_parameters(node, specs)
        r = {d.name: (d.integer_range or d.floating_point_range)[0] for d in node.describe_parameters(list("nmkxy"))}
        assert (r["n"].from_value, r["n"].to_value) == (1, INT64_MAX)
        assert (r["m"].from_value, r["m"].to_value) == (2, INT64_MAX)     # > 1 is >= 2 for integers
        assert (r["k"].from_value, r["k"].to_value) == (INT64_MIN, -1)
        assert (r["x"].from_value, r["x"].to_value) == (0.0, math.inf)
        assert (r["y"].from_value, r["y"].to_value) == (-math.inf, 0.0)
        (x,) = node.describe_parameters(["x"])
        assert "> 0" in x.additional_constraints and "inclusive" in x.additional_constraints


@pytest.mark.parametrize("value,text", [(0.0, "= 0.0: must be finite, > 0 s"),      # range edge: P.check
                                        (-1.0, "= -1.0: must be finite, > 0 s"),    # rclpy's range
                                        (math.nan, "= nan: must be finite, > 0 s"),
                                        (math.inf, "= inf: must be finite, > 0 s")])
def test_exclusive_and_outside_range_refused_in_one_line(value, text):
    with Harness() as h:
        node = rclpy.create_node("excl", context=h.ctx, parameter_overrides=params(x=value))
        try:
            with pytest.raises(NodeConfigError) as exc:
                declare_parameters(node, (P("x", 1.0, "x", unit="s", gt=0.0),))
            assert str(exc.value) == "parameter 'x' " + text
        finally:
            node.destroy_node()


BAD = [
    (PlantNode, dict(command_timeout=-1.0), "'command_timeout'"),
    (PlantNode, dict(clock="fast"), "'clock' = 'fast': must be one of 'sim', 'wall'"),
    (PlantNode, dict(command_timeout=1), "must be of type double"),
    (PlantNode, dict(period=0.0), "'period'"),
    # a period that rounds to 0 ns (hypothesis found 4.3e-264 s reaching SampleStream's traceback)
    (PlantNode, dict(period=4.277124932371081e-264), "'period' = 4.277124932371081e-264: must be finite, >= 1e-06"),
    (PINode, dict(period=4.277124932371081e-264), "'period' = 4.277124932371081e-264: must be finite, >= 1e-06"),
    (PINode, dict(period=250.5e-9), "'period' = 2.505e-07"),
    (PINode, dict(period=1.0000005e-3), "must be a whole number of nanoseconds"),
    (PINode, dict(max_jump=1e-300), "'max_jump' = 1e-300: must be >= period = 0.00025 s"),
    (PINode, dict(max_jump=249e-6), "'max_jump' = 0.000249: must be >= period"),
    (PlantNode, dict(x0=[1.0, 2.0]), "'x0'"),
    (PlantNode, dict(x0=[0.0, 0.0, 0.0, 0.0, 1.0]), "th_b"),
    (PlantNode, dict(scenario="/nonexistent.yaml"), "'scenario'"),
    (PlantNode, dict(max_torque=float("nan")), "'max_torque'"),
    (PlantNode, dict(scenario="paper_fig3", period=1e-3), "differs from the scenario"),
    (PINode, dict(p=-1.0), "'p'"),
    (PINode, dict(config="fancy"), "'config'"),
    (PINode, dict(antiwindup_strategy="magic"), "antiwindup_strategy"),
    (PINode, dict(u_clamp_min=5.0, u_clamp_max=1.0), "u_clamp_min"),
    (PINode, dict(wait_for_profile="yes"), "must be of type bool"),
    (PlantNode, dict(steps=-2), "'steps' = -2: must be >= -1 and <= 2147483647"),
    (PlantNode, dict(max_load_torque=math.inf), "'max_load_torque' = inf: must be finite"),
    (PlantNode, dict(max_torque=2e6), "'max_torque' = 2000000.0: must be finite, > 0 and <= 1e+06 N m"),
    (PINode, dict(max_torque=2e6), "'max_torque' = 2000000.0: must be finite, > 0 and <= 1e+06 N m"),
    (PINode, dict(max_load_torque=0.0), "'max_load_torque' = 0.0: must be finite, > 0"),
    (PINode, dict(tracking_time_constant=-1.0), "'tracking_time_constant' = -1.0: must be finite, >= 0 s"),
    (PINode, dict(ack_timeout=61.0), "'ack_timeout' = 61.0: must be finite, >= 0 and <= 60 s"),
    (ProfileNode, dict(lookahead=0), "'lookahead'"),
    (ProfileNode, dict(wait_for_load_subscribers=-1), "'wait_for_load_subscribers' = -1: must be >= 0"),
    (ProfileNode, dict(scenario="nope"), "'scenario'"),
]


@pytest.mark.parametrize("cls,kw,text", BAD, ids=[f"{c.__name__}-{'-'.join(k)}" for c, k, _ in BAD])
def test_bad_parameter_refused(cls, kw, text):
    with Harness() as h:
        with pytest.raises(NodeConfigError) as exc:
            cls(context=h.ctx, parameter_overrides=params(**kw))
        assert text in str(exc.value)
        assert "\n" not in str(exc.value)


def test_bad_recorder_parameters_refused(tmp_path):
    with Harness() as h:
        with pytest.raises(BagError, match=r"^parameter 'log_time' = 'bogus': must be one of 'stamp', 'receive'$"):
            RecorderNode(context=h.ctx, parameter_overrides=params(output=str(tmp_path / "a"), log_time="bogus"))
        with pytest.raises(BagError, match=r"^parameter 'topics' = '/clock' \(string\): must be of type string\[\]"):
            RecorderNode(context=h.ctx, parameter_overrides=params(output=str(tmp_path / "b"), topics="/clock"))
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_bad_mpc_parameters_refused():
    from backlash_mpc.mpc_node import MPCNode
    with Harness() as h:
        with pytest.raises(NodeConfigError, match="solver"):
            MPCNode(context=h.ctx, parameter_overrides=params(solver="cplex"))
        with pytest.raises(NodeConfigError, match="config"):
            MPCNode(context=h.ctx, parameter_overrides=params(config="no-such-config"))


def test_params_yaml_file(tmp_path):
    f = tmp_path / "params.yaml"
    f.write_text("plant:\n  ros__parameters:\n    clock: wall\n    command_timeout: 0.001\n"
                 "    x0: [0.0, 0.0, 0.1, 0.1, 0.0]\n"
                 "pi:\n  ros__parameters:\n    p: 1.5\n    antiwindup_strategy: back_calculation\n")
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id(), args=["x", "--ros-args", "--params-file", str(f)])
    try:
        plant = PlantNode(context=ctx)
        pi = PINode(context=ctx)
        assert plant.cfg["clock"] == "wall" and plant.timeout_ns == 1_000_000
        assert list(plant.plant.state) == [0.0, 0.0, 0.1, 0.1, 0.0]
        assert pi.ctrl.params.p == 1.5 and pi.ctrl.params.antiwindup_strategy == "back_calculation"
        plant.destroy_node()
        pi.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def test_ros_args_p():
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id(),
               args=["x", "--ros-args", "-p", "sim_wait_timeout:=0.5", "-p", "steps:=10"])
    try:
        plant = PlantNode(context=ctx)
        assert plant.cfg["sim_wait_timeout"] == 0.5 and plant.steps == 10
        plant.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


PROCESS_BAD = [
    ("backlash_plant.plant_node", ["-p", "command_timeout:=-1.0"], "plant_node: error: parameter 'command_timeout'"),
    ("backlash_plant.plant_node", ["-p", "command_timeout:=1"], "must be of type double (a double: write 100.0"),
    ("backlash_pi.pi_node", ["-p", "clock:=fast"], "pi_node: error: parameter 'clock' = 'fast'"),
    ("backlash_mpc.mpc_node", ["-p", "solver:=cplex"], "mpc_node: error: parameter 'solver'"),
    ("backlash_tools.profile_node", ["-p", "scenario:=/no/such.yaml"], "profile_node: error: parameter 'scenario'"),
    ("backlash_pi.pi_node", ["-p", "max_torque:=2.0e6"],
     "pi_node: error: parameter 'max_torque' = 2000000.0: must be finite, > 0 and <= 1e+06 N m"),
    ("backlash_plant.plant_node", ["-p", "steps:=-2"], "plant_node: error: parameter 'steps' = -2: must be >= -1"),
    ("backlash_tools.recorder_node", ["-p", "log_time:=bogus"], "recorder_node: error: parameter 'log_time'"),
]


@pytest.mark.parametrize("module,args,text", PROCESS_BAD, ids=[m.split(".")[1] + "-" + a[1].split(":")[0]
                                                               for m, a, _ in PROCESS_BAD])
def test_bad_parameter_process_exits_with_message(module, args, text):
    p = subprocess.run([sys.executable, "-m", module, "--ros-args"] + args, capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 2, p.stderr
    assert text in p.stderr, p.stderr
    assert "Traceback" not in p.stderr
    assert len([ln for ln in p.stderr.splitlines() if ln.strip()]) == 1, p.stderr


def test_plant_params_file_overrides_only_its_fields(tmp_path):
    f = tmp_path / "plant.yaml"
    f.write_text("plant:\n  alpha: 0.01\n")
    with Harness() as h:
        node = h.add(PlantNode(context=h.ctx, parameter_overrides=params(
            scenario="paper_fig3", plant_params=str(f))))
        assert node.plant.params.alpha == 0.01 and node.plant.params.c == 2.0213e4
    bad = tmp_path / "bad.yaml"
    bad.write_text("J_x: 1\n")
    with Harness() as h:
        with pytest.raises(NodeConfigError, match="J_x"):
            PlantNode(context=h.ctx, parameter_overrides=params(plant_params=str(bad)))

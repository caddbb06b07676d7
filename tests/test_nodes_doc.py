"""docs/NODES.md's parameter tables are the specifications, rendered; every parameter several
nodes declare has one specification (backlash_common.node_parameters). No ROS is started here
(the node modules are imported, not run; tests/test_nodes_params.py checks that the running
nodes declare exactly these specifications)."""
import difflib
import math
from collections import defaultdict
from pathlib import Path

import pytest

from backlash_common import node_parameters as N
from backlash_common.parameters import INT64_MAX, INT64_MIN, NodeConfigError, P
from backlash_common.plant_params import MIN_PERIOD
from backlash_tools import nodes_doc

DOC = Path(__file__).resolve().parents[1] / "docs" / "NODES.md"
EXECUTABLES = ("plant_node", "mpc_node", "pi_node", "profile_node", "recorder_node")
#: what may differ between the nodes declaring one shared parameter
PER_NODE = ("description", "default")


def test_docs_tables_are_generated_from_the_specifications():
    text = DOC.read_text(encoding="utf-8")
    rendered = nodes_doc.render(text)
    if rendered != text:
        diff = "".join(list(difflib.unified_diff(text.splitlines(True), rendered.splitlines(True),
                                                 "docs/NODES.md", "rendered"))[:40])
        pytest.fail(f"docs/NODES.md parameter tables differ from the specifications; regenerate with\n"
                    f"    .venv/bin/{nodes_doc.REGENERATE}\n{diff}")


def test_every_declared_parameter_is_in_a_table():
    text = DOC.read_text(encoding="utf-8")
    for exe in EXECUTABLES:
        for s in nodes_doc.node_specs(exe):
            assert f"| `{s.name}` |" in text, (exe, s.name)


def _fixed(spec):
    return {f: getattr(spec, f) for f in spec.__dataclass_fields__ if f not in PER_NODE} | \
        {"type": spec.type_name}


def test_shared_parameters_have_one_specification():
    """A parameter declared in more than one place (the plant, the controllers' COMMON_PARAMS, the
    profile node...) is node_parameters' one specification, only reworded or with its own default."""
    by_name = defaultdict(list)
    for table in nodes_doc.TABLES:
        for s in nodes_doc.table_specs(table):
            by_name[s.name].append((table, s))
    shared = {name: uses for name, uses in by_name.items() if len(uses) > 1}
    # config: mpc_node's and pi_node's are different parameters that share a name (per-node only)
    shared.pop("config")
    assert set(shared) == set(N.SHARED), "shared parameters must be (exactly) node_parameters.SHARED"
    for name, uses in shared.items():
        for exe, s in uses:
            assert _fixed(s) == _fixed(N.SHARED[name]), (exe, name)


def test_unified_bounds():
    """The bounds that had drifted between the plant and the controllers."""
    for exe in ("plant_node", "mpc_node", "pi_node"):
        s = {p.name: p for p in nodes_doc.node_specs(exe)}
        assert (s["max_torque"].gt, s["max_torque"].le) == (0.0, 1e6)
        assert (s["max_load_torque"].gt, s["max_load_torque"].le) == (0.0, 1e6)
        assert (s["period"].ge, s["period"].le) == (MIN_PERIOD, 1.0) == (1e-6, 1.0)
        assert (s["steps"].ge, s["steps"].le) == (-1, 2 ** 31 - 1)
        assert (s["ack_timeout"].ge, s["ack_timeout"].le) == (0.0, 60.0)
        assert (s["ack_every"].ge, s["ack_every"].le) == (0, 100000)
        assert (s["diagnostics_period"].gt, s["diagnostics_period"].le) == (0.0, 3600.0)


@pytest.mark.parametrize("exe", EXECUTABLES)
def test_defaults_satisfy_their_specifications(exe):
    for s in nodes_doc.node_specs(exe):
        if s.default is not None and s.type_name not in ("double[]", "string[]"):
            s.check(s.default)


def test_variant_changes_only_wording_and_default():
    v = N.MAX_TORQUE.variant(description="clamped", default=5.0)
    assert (v.description, v.default) == ("clamped", 5.0) and _fixed(v) == _fixed(N.MAX_TORQUE)
    with pytest.raises(TypeError, match="max_torque"):
        N.MAX_TORQUE.variant(default=5)          # an integer for a double parameter


def test_descriptor_ranges():
    assert P("a", 1.0, "", ge=0.0, le=2.0).descriptor_range() == (0.0, 2.0)
    assert P("a", 1.0, "", gt=0.0).descriptor_range() == (0.0, math.inf)
    assert P("a", -1.0, "", lt=0.0).descriptor_range() == (-math.inf, 0.0)
    assert P("a", 1.0, "").descriptor_range() is None
    assert P("a", 1.0, "", ge=0.0, allow_inf=True).descriptor_range() is None
    assert P("n", 1, "", ge=0).descriptor_range() == (0, INT64_MAX)
    assert P("n", 1, "", gt=0, lt=10).descriptor_range() == (1, 9)
    assert P("n", -1, "", le=-1).descriptor_range() == (INT64_MIN, -1)
    assert P("s", "x", "", choices=("x",)).descriptor_range() is None
    # rcl ranges are inclusive: an exclusive double bound is said so, and checked by P.check
    a = P("a", 1.0, "", unit="s", gt=0.0, le=1.0)
    assert a.additional_constraints().startswith("finite, > 0 and <= 1 s; ") and "inclusive" in \
        a.additional_constraints()
    assert P("n", 1, "", gt=0).additional_constraints() == "> 0"
    with pytest.raises(NodeConfigError, match=r"^parameter 'a' = 0\.0: must be finite, > 0 and <= 1 s$"):
        a.check(0.0)


def test_render_needs_every_table_and_knows_them_all():
    text = DOC.read_text(encoding="utf-8")
    with pytest.raises(ValueError, match="missing parameter tables: <!-- params:recorder_node -->"):
        nodes_doc.render(text.replace("<!-- params:recorder_node -->", "<!-- recorder -->"))
    with pytest.raises(ValueError, match="unknown parameter table"):
        nodes_doc.render(text + "\n<!-- params:bogus_node -->\n<!-- /params -->\n")


def test_check_and_write(tmp_path, capsys):
    stale = tmp_path / "NODES.md"
    stale.write_text(DOC.read_text(encoding="utf-8").replace("| `max_catchup` |", "| `max_catch` |"))
    assert nodes_doc.main(["--check", str(stale)]) == 1
    assert nodes_doc.REGENERATE in capsys.readouterr().err
    assert nodes_doc.main(["--write", str(stale)]) == 0
    assert stale.read_text(encoding="utf-8") == DOC.read_text(encoding="utf-8")
    assert nodes_doc.main(["--check", str(stale)]) == 0

"""``backlash run --clock wall --controller mpc``'s defaults (backlash_tools.wall_defaults): the
generated C law with a plan of 16 where a compiler is found and the configuration has no gap
estimator; what the command line or the scenario gives is kept; otherwise DAQP without a plan,
with one line saying why. (The run itself with these defaults: test_wall_clock.py.)"""
import dataclasses
import shutil

import pytest

from backlash_common.scenario import load_scenario
from backlash_common.validation import ConfigError
from backlash_tools.run import main as run_main
from backlash_tools.wall_defaults import WALL_COMMAND_PLAN, WALL_SOLVER, resolve

needs_cc = pytest.mark.skipif(not any(shutil.which(c) for c in ("cc", "gcc", "clang")), reason="no C compiler")


@pytest.fixture
def paper():
    return load_scenario("paper_fig3")


@needs_cc
def test_the_wall_clock_mpc_defaults_to_the_generated_c_law_with_a_plan(paper):
    c = resolve(paper, "mpc", "wall")
    assert (c.solver, c.command_plan, c.note) == (WALL_SOLVER, WALL_COMMAND_PLAN, None) == ("explicit_c", 16, None)
    # --solver explicit_c given: the same plan; --command-plan given (0 too): kept
    assert resolve(paper, "mpc", "wall", solver="explicit_c").command_plan == WALL_COMMAND_PLAN
    off = resolve(paper, "mpc", "wall", command_plan=0)
    assert (off.solver, off.command_plan) == (WALL_SOLVER, 0)
    assert resolve(paper, "mpc", "wall", command_plan=4).command_plan == 4


@pytest.mark.parametrize("kw", [dict(controller="mpc", clock="sim"), dict(controller="pi", clock="wall"),
                                dict(controller="pi", clock="sim")])
def test_the_sim_clock_and_the_pi_keep_the_node_defaults(paper, kw):
    c = resolve(paper, **kw)
    assert (c.solver, c.command_plan, c.note) == (None, None, None)
    c = resolve(paper, **kw, solver="explicit_c" if kw["controller"] == "mpc" else None, command_plan=3)
    assert c.command_plan == 3 and c.note is None


@pytest.mark.parametrize("solver", ["daqp", "osqp", "explicit"])
def test_another_solver_given_runs_without_a_plan_unless_asked(paper, solver):
    c = resolve(paper, "mpc", "wall", solver=solver)
    assert (c.solver, c.command_plan, c.note) == (solver, None, None)
    assert resolve(paper, "mpc", "wall", solver=solver, command_plan=8).command_plan == 8


def test_the_scenarios_mpc_solver_is_kept(paper):
    sc = dataclasses.replace(paper, mpc={"solver": "osqp"})
    c = resolve(sc, "mpc", "wall")
    assert (c.solver, c.command_plan, c.note) == (None, None, None)      # the node takes the scenario's
    sc = dataclasses.replace(paper, mpc={"solver": "explicit_c"})       # no compiler needed to decide
    assert resolve(sc, "mpc", "wall") == type(c)(None, WALL_COMMAND_PLAN)


def test_without_a_compiler_daqp_without_a_plan_and_one_line_why(paper, monkeypatch):
    monkeypatch.setenv("CC", "no-such-compiler-here")
    c = resolve(paper, "mpc", "wall")
    assert (c.solver, c.command_plan) == (None, None)
    assert c.note.startswith("solver 'explicit_c' needs a C compiler: $CC = 'no-such-compiler-here' not found")
    assert c.note.endswith("the MPC runs DAQP without a command plan") and "\n" not in c.note


def test_a_compiler_that_fails_on_the_law_means_daqp_without_a_plan(paper, monkeypatch, tmp_path):
    # backlash run builds the law before any node starts (build=True): a broken toolchain is one
    # line and DAQP, not a controller node that fails to configure
    monkeypatch.setenv("BACKLASH_CACHE_DIR", str(tmp_path))
    monkeypatch.setenv("CC", shutil.which("false") or "/bin/false")
    assert resolve(paper, "mpc", "wall", control_delay=2).solver == WALL_SOLVER       # not built: not tried
    c = resolve(paper, "mpc", "wall", control_delay=2, build=True)
    assert (c.solver, c.command_plan) == (None, None)
    assert "failed on the generated code" in c.note and c.note.endswith("the MPC runs DAQP without a command plan")
    assert "\n" not in c.note


@needs_cc
def test_building_puts_the_law_in_the_cache_the_node_reads(paper, monkeypatch, tmp_path):
    monkeypatch.setenv("BACKLASH_CACHE_DIR", str(tmp_path))
    c = resolve(paper, "mpc", "wall", control_delay=2, build=True)
    assert (c.solver, c.command_plan, c.note) == (WALL_SOLVER, WALL_COMMAND_PLAN, None)
    libs = sorted((tmp_path / "c").glob("*.so"))
    assert len(libs) == 1
    from backlash_mpc import SwitchedMPC         # what mpc_node builds: the same library, from the cache
    node = SwitchedMPC.from_scenario(paper, None, c.solver, control_delay=2, plan_horizon=c.command_plan)
    assert node._c.library == libs[0] and sorted((tmp_path / "c").glob("*.so")) == libs


@pytest.mark.parametrize("config", ["gap-adaptive", "soft-landing-gap"])
def test_a_gap_estimator_configuration_runs_daqp_without_a_plan(paper, config):
    c = resolve(paper, "mpc", "wall", config=config)
    assert (c.solver, c.command_plan) == (None, None)
    assert c.note == (f"configuration {config!r} has a gap estimator, which the generated C lacks: "
                      "the MPC runs DAQP without a command plan")
    sc = dataclasses.replace(paper, mpc={"config": config})
    assert resolve(sc, "mpc", "wall") == c


@needs_cc
def test_a_sensor_model_gets_the_c_law_with_a_plan():
    # its estimator front end plans from the estimate (tests/test_sample_front_end.py)
    c = resolve(load_scenario("paper_fig3_encoders"), "mpc", "wall")
    assert (c.solver, c.command_plan, c.note) == (WALL_SOLVER, WALL_COMMAND_PLAN, None)


def test_the_cli_still_refuses_a_plan_for_the_pi_before_anything_runs(tmp_path, capsys):
    with pytest.raises(ConfigError, match="--command-plan: the MPC's only"):
        run_main(["paper_fig3", "--controller", "pi", "--clock", "wall", "--command-plan", "4",
                  "--out", str(tmp_path / "bag")])
    assert not (tmp_path / "bag").exists()

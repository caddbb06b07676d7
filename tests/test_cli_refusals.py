"""Every bad invocation of every ``backlash`` command: exit status 2, exactly one line
``backlash <command>: error: ...`` on stderr naming the option or file, nothing on stdout, no
traceback, and nothing written (the folder the command runs in is unchanged, byte for byte).

Refusals happen before anything runs, so the whole list runs in process in a few seconds (the
``run`` cases never start a node)."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

from backlash_tools import cli

REPO = Path(__file__).resolve().parents[1]
S = str(REPO / "scenarios" / "paper_fig3.yaml")
SPEC = str(REPO / "sweeps" / "robustness.yaml")

#: (argv, a text the error line must contain)
BAD = [
    # the entry point
    (["nosuch"], "unknown command 'nosuch'"),
    # sim
    (["sim"], "required"),
    (["sim", S, "--controller", "nope", "--out", "o"], "--controller"),
    (["sim", S, "--controller", "pi", "--solver", "daqp", "--out", "o"], "solver"),
    (["sim", S, "--controller", "mpc", "--solver", "nosuch", "--out", "o"], "nosuch"),
    (["sim", S, "--controller", "mpc", "--config", "nosuch", "--out", "o"], "nosuch"),
    (["sim", S, "--controller", "pi", "--config", "nosuch", "--out", "o"], "nosuch"),
    (["sim", "nosuch.yaml", "--controller", "pi", "--out", "o"], "nosuch"),
    (["sim", "bad.yaml", "--controller", "pi", "--out", "o"], "bad.yaml"),
    (["sim", "dup.yaml", "--controller", "pi", "--out", "o"], "duplicate key"),
    (["sim", S, "--controller", "pi", "--out", "afile"], "--out afile"),
    (["sim", S, "--controller", "pi", "--out", "full"], "--out full"),
    (["sim", S, "--controller", "pi", "--out", "bag"], "--out bag"),
    (["sim", S, "--controller", "pi", "--out", "afile/sub"], "afile"),
    (["sim", S, "--controller", "pi", "--control-delay", "-1", "--out", "o"], "--control-delay"),
    (["sim", S, "--controller", "pi", "--control-delay", "x", "--out", "o"], "--control-delay"),
    # run (refused before any node starts)
    (["run", S, "--controller", "pi", "--config", "nosuch", "--out", "o"], "--config 'nosuch'"),
    (["run", S, "--controller", "mpc", "--config", "nosuch", "--out", "o"], "--config 'nosuch'"),
    (["run", S, "--controller", "mpc", "--solver", "nosuch", "--out", "o"], "--solver 'nosuch'"),
    (["run", S, "--controller", "pi", "--solver", "daqp", "--out", "o"], "--solver"),
    (["run", S, "--controller", "pi", "--out", "o", "--logs", "afile"], "--logs afile"),
    (["run", S, "--controller", "pi", "--out", "o", "--logs", "full"], "--logs full"),
    (["run", S, "--controller", "pi", "--out", "full"], "--out full"),
    (["run", S, "--controller", "pi", "--out", "o", "--timeout", "-1"], "--timeout"),
    (["run", S, "--controller", "pi", "--out", "o", "--timeout", "nan"], "--timeout"),
    (["run", S, "--controller", "pi", "--out", "o", "--domain-id", "999"], "--domain-id"),
    (["run", S, "--controller", "pi", "--out", "o", "--namespace", "1bad"], "--namespace"),
    (["run", S, "--controller", "pi", "--out", "o", "--clock", "nope"], "--clock"),
    (["run", S, "--controller", "pi", "--out", "o", "--clock", "wall", "--control-delay", "0"], "--control-delay"),
    (["run", "dup.yaml", "--controller", "pi", "--out", "o"], "duplicate key"),
    (["run", S, "--controller", "pi", "--out", "o", "--command-plan", "8"], "--command-plan: the MPC's only"),
    (["run", S, "--controller", "mpc", "--out", "o", "--command-plan", "65"], "--command-plan 65: must be"),
    (["run", S, "--controller", "mpc", "--out", "o", "--command-plan", "-1"], "--command-plan -1: must be"),
    (["run", S, "--controller", "mpc", "--clock", "wall", "--out", "o", "--command-plan", "65"], "--command-plan 65: must be"),
    (["run", S, "--controller", "mpc", "--out", "o", "--command-plan", "x"], "--command-plan"),
    (["run", S, "--out", "o"], "--controller"),
    # replay
    (["replay", "nosuchbag"], "nosuchbag"),
    (["replay", "garbage.mcap"], "garbage.mcap"),
    (["replay", "bag", "--rate", "-1"], "--rate"),
    (["replay", "bag", "--topics", "/nope"], "/nope"),
    (["replay", "bag", "--namespace", "1bad"], "--namespace"),
    # analyze
    (["analyze"], "required"),
    (["analyze", "nosuchbag"], "nosuchbag"),
    (["analyze", "garbage.mcap"], "garbage.mcap"),
    (["analyze", "bag", "--namespace", "1bad"], "--namespace"),
    (["analyze", "corrupt"], "metadata.yaml"),
    # export
    (["export", "bag"], "required"),
    (["export", "bag", "--csv", "bag"], "--csv bag"),
    (["export", "bag", "--csv", "full"], "--csv full"),
    (["export", "bag", "--csv", "afile"], "--csv afile"),
    (["export", "bag", "--parquet", "full"], "--parquet full"),
    (["export", "bag", "--recover", "--bag", "full"], "--bag full"),
    (["export", "bag", "--recover", "--bag", "bag"], "--bag bag"),
    (["export", "bag", "--csv", "c", "--topics", "/nope"], "/nope"),
    (["export", "nosuchbag", "--csv", "c"], "nosuchbag"),
    (["export", "garbage.mcap", "--csv", "c"], "garbage.mcap"),
    (["export", "bag", "--csv", "c", "--parquet", "d"], "not allowed"),
    # plot
    (["plot", "bag"], "-o"),
    (["plot", "bag", "-o", "missing/p.png"], "missing"),
    (["plot", "bag", "-o", "p.txt"], "'.txt'"),
    (["plot", "bag", "-o", "adir.png"], "folder"),
    (["plot", "nosuchbag", "-o", "p.png"], "nosuchbag"),
    (["plot", "bag", "garbage.mcap", "-o", "p.png"], "garbage.mcap"),
    (["plot", "bag", "-o", "p.png", "--labels", "a", "b"], "--labels"),
    # regions, codegen
    (["regions", "--config", "nosuch"], "nosuch"),
    (["codegen", "--out", "afile"], "--out afile"),
    (["codegen", "--out", "g", "--config", "nosuch"], "nosuch"),
    (["codegen", "--out", "g", "--tau", "x"], "--tau"),
    (["codegen", "--out", "g", "--tau", "-1"], "--tau"),
    (["codegen", "--out", "g", "--control-delay", "-1"], "--control-delay"),
    (["codegen", "--out", "g", "--plant", "nosuch.yaml"], "nosuch.yaml"),
    (["codegen", "--out", "g", "--plant", "dup.yaml"], "duplicate key"),
    # demo
    (["demo", "--out", "afile"], "--out afile"),
    (["demo", "--out", "blocked", "--offline"], "blocked"),
    # sweep
    (["sweep", "nosuch.yaml", "--out", "sw"], "nosuch.yaml"),
    (["sweep", "dup.yaml", "--out", "sw"], "duplicate key"),
    (["sweep", "bad.yaml", "--out", "sw"], "bad.yaml"),
    (["sweep", SPEC, "--out", "afile"], "--out afile"),
    (["sweep", SPEC, "--out", "sw", "--workers", "0"], "--workers"),
]


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    """A folder with the inputs the bad invocations name: a bag, a file, a non-empty folder,
    invalid and duplicate-key YAML, a garbage .mcap, a bag with a corrupt metadata.yaml, ..."""
    d = tmp_path_factory.mktemp("cli")
    from backlash_tools import simcli
    assert simcli.main([S, "--controller", "pi", "--out", str(d / "bag")]) == 0
    (d / "afile").write_text("x")
    (d / "full").mkdir()
    (d / "full" / "keep.txt").write_text("x")
    (d / "adir.png").mkdir()
    (d / "dup.yaml").write_text("name: a\nname: b\n")
    (d / "bad.yaml").write_text("a: [1\n")
    (d / "garbage.mcap").write_bytes(os.urandom(2000))
    (d / "corrupt").mkdir()
    (d / "corrupt" / "metadata.yaml").write_text("rosbag2_bagfile_information: [\n")
    (d / "blocked" / "paper_fig3").mkdir(parents=True)
    (d / "blocked" / "paper_fig3" / "mpc").write_text("a file where the demo writes a bag")
    return d


def _tree(d: Path) -> dict:
    out = {}
    for p in sorted(d.rglob("*")):
        st = p.lstat()
        out[str(p.relative_to(d))] = (p.is_dir(), st.st_size, st.st_mtime_ns)
    return out


@pytest.mark.parametrize("argv,needle", BAD, ids=[" ".join(a)[:60] for a, _ in BAD])
def test_bad_invocation_is_one_line_exit_2_nothing_written(workdir, argv, needle, capsys, monkeypatch):
    monkeypatch.chdir(workdir)
    before = _tree(workdir)
    rc = cli.main(list(argv))
    out, err = capsys.readouterr()
    assert rc == 2, (rc, err)
    lines = err.splitlines()
    cmd = argv[0] if argv[0] in cli.COMMANDS else None
    assert len(lines) == 1, err
    assert lines[0].startswith(f"backlash {cmd}: error: " if cmd else "backlash: error: "), err
    assert needle in lines[0], err
    assert "Traceback" not in err and out == ""
    assert _tree(workdir) == before, "something was written"


def test_every_command_is_covered():
    assert {a[0] for a, _ in BAD if a[0] in cli.COMMANDS} == set(cli.COMMANDS)

"""Scenario files: the shipped ones load; malformed ones are refused before anything runs."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from backlash_plant import ConfigError
from backlash_common.scenario import Scenario, load_scenario

ROOT = Path(__file__).resolve().parents[1]
PAPER = yaml.safe_load((ROOT / "scenarios" / "paper_fig3.yaml").read_text())


def test_paper_profiles_land_on_samples():
    s = load_scenario(ROOT / "scenarios" / "paper_fig3.yaml")
    assert s.n_steps == 1600 and s.period == 250e-6
    r, tl = s.reference_samples(), s.load_torque_samples()
    assert r[299] == -100 and r[300] == 100            # t1 = 0.075 s is k = 300
    assert tl[799] == 0 and tl[800] == -9              # t2 = 0.2 s is k = 800
    x0, u0 = s.initial_state()
    assert np.all(x0 == 0) and u0 == 0


def test_steady_scenario_rests_on_the_negative_flank():
    s = load_scenario(ROOT / "scenarios" / "paper_fig3_steady.yaml")
    x0, u0 = s.initial_state()
    assert x0[0] == pytest.approx(-100) and x0[1] == pytest.approx(-100)
    assert x0[4] == pytest.approx(-s.plant.alpha)
    assert u0 == pytest.approx(-100 * (s.plant.b_m + s.plant.b_l))


def test_ramp_profile():
    d = dict(PAPER, reference=[{"t": 0.0, "value": 0.0, "interp": "linear"}, {"t": 0.01, "value": 40.0}])
    s = Scenario.from_dict(d)
    r = s.reference_samples()
    np.testing.assert_allclose(r[:41], np.linspace(0, 40, 41), atol=1e-12)
    assert np.all(r[40:] == 40)


def bad(**changes):
    d = {k: v for k, v in PAPER.items()}
    d.update(changes)
    return d


@pytest.mark.parametrize("data,match", [
    (bad(duration=-1.0), "duration"),
    (bad(duration="long"), "duration"),
    (bad(duration=0.40001), "duration"),
    (bad(reference=[{"t": 0.0, "value": 1.0}, {"t": 0.0751, "value": 2.0}]), r"reference\[1\]\.t"),
    (bad(reference=[{"t": 0.1, "value": 1.0}]), r"reference\[0\]\.t"),
    (bad(reference=[{"t": 0.0, "value": float("nan")}]), r"reference\[0\]\.value"),
    # found by test_properties_loaders: t / period overflowed to inf (an OverflowError, not a refusal)
    (bad(reference=[{"t": 0.0, "value": 1.0}, {"t": 4.49423283715579e304, "value": 2.0}]),
     r"reference\[1\]\.t = 4.49.*<= 3600 s"),
    (bad(reference=[]), "reference"),
    (bad(period=1e-300), r"scenario\.period = 1e-300: must be >= 1e-06 and <= 1 s"),
    (bad(load_torque=[{"t": 0.0, "value": 1.0, "slope": 2}]), "unknown key"),
    (bad(initial={"type": "spinning"}), "initial.type"),
    (bad(initial={"type": "steady", "speed": -100.0, "flank": 0}), "flank"),
    (bad(initial={"type": "state", "x0": [0, 0, 0, 0, 1.0]}), r"x0\[4\]"),
    (bad(plant={"c": -1.0}), "PlantParams.c"),
    (bad(pi={"p": -2.0}), "PIParams.p"),
    (bad(mpc={"weights": "x"}), "scenario.mpc"),
    (bad(colour="red"), "unknown key"),
    ({k: v for k, v in PAPER.items() if k != "duration"}, "duration: required"),
])
def test_malformed_scenarios_are_refused(data, match):
    with pytest.raises(ConfigError, match=match):
        Scenario.from_dict(data)


def test_infeasible_steady_state_is_refused_at_load():
    # +100 rad/s needs positive torque through the gear: the -alpha flank cannot carry it
    with pytest.raises(Exception, match="flank"):
        Scenario.from_dict(bad(initial={"type": "steady", "speed": 100.0, "flank": -1}))


def test_cli_refuses_a_bad_scenario_before_running(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text(yaml.safe_dump(bad(duration=-0.4)))
    out = tmp_path / "bag"
    p = subprocess.run([sys.executable, "-m", "backlash_tools.cli", "sim", str(f), "--controller", "pi",
                        "--out", str(out)], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    assert "scenario.duration" in p.stderr and "Traceback" not in p.stderr
    assert not out.exists()


def test_cli_refuses_invalid_yaml(tmp_path):
    f = tmp_path / "broken.yaml"
    f.write_text("name: [unclosed\n")
    p = subprocess.run([sys.executable, "-m", "backlash_tools.cli", "sim", str(f), "--controller", "pi",
                        "--out", str(tmp_path / "o")], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "not valid YAML" in p.stderr and "Traceback" not in p.stderr

"""Explicit MPC (mp-QP regions): cache, counts, agreement with the online QP, fallback."""
import json
import math
import time

import numpy as np
import pytest

from backlash_mpc import SwitchedMPC, load_config
from backlash_mpc.design import CONTROLLERS
from backlash_mpc.explicit import TOL_LOCATE
from backlash_mpc.regions import main as regions_main, regions_report, sample_box, sample_operating
from backlash_mpc.solvers import DaqpSolver
from backlash_plant import SAMPLE_PERIOD, PlantParams

P = PlantParams()


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("mpc-regions")


@pytest.fixture(scope="module")
def tuned(cache):
    return SwitchedMPC("paper-tuned", solver="explicit", cache_dir=cache)


def test_cache_file_reused_and_keyed(tuned, cache, tmp_path):
    assert tuned.regions_file.exists() and tuned.regions_file.parent == cache
    t0 = time.perf_counter()
    again = SwitchedMPC("paper-tuned", solver="explicit", cache_dir=cache)
    assert time.perf_counter() - t0 < 1.0          # loaded, not recomputed
    assert again.regions_file == tuned.regions_file
    for n in CONTROLLERS:
        np.testing.assert_array_equal(again.laws[n].A, tuned.laws[n].A)
        assert again.laws[n].active == tuned.laws[n].active
    # the switching rule does not change the QPs: same file
    hy = SwitchedMPC("tuned-hysteresis", solver="explicit", cache_dir=cache)
    assert hy.regions_file == tuned.regions_file
    # another controller tuning, tau or plant gives another file
    cfg = tmp_path / "short.yaml"
    cfg.write_text("base: paper-tuned\nbacklash: {N: 10}\n")
    short = SwitchedMPC(cfg, solver="explicit", cache_dir=cache)
    other_tau = SwitchedMPC("paper-tuned", tau=200e-6, solver="explicit", cache_dir=cache)
    other_plant = SwitchedMPC("paper-tuned", plant_params=PlantParams(alpha=0.01), solver="explicit",
                              cache_dir=cache)
    files = {tuned.regions_file, short.regions_file, other_tau.regions_file, other_plant.regions_file}
    assert len(files) == 4
    # a corrupt file is regenerated
    other_tau.regions_file.write_bytes(b"garbage")
    again = SwitchedMPC("paper-tuned", tau=200e-6, solver="explicit", cache_dir=cache)
    assert again.laws["PC"].n_regions == other_tau.laws["PC"].n_regions


def test_region_counts(tuned):
    counts = tuned.region_counts()
    assert counts["PC"]["regions"] == counts["NC"]["regions"]      # mirror images
    assert counts["PB"]["regions"] == counts["NB"]["regions"]
    for c in counts.values():
        assert 1 <= c["laws"] <= c["regions"] <= c["candidates"]
        assert c["regions_in_mode_domain"] <= c["regions"]
    print({n: (c["regions"], c["laws"]) for n, c in counts.items()})


@pytest.mark.parametrize("name", list(CONTROLLERS))
def test_explicit_equals_online(tuned, name):
    """On thousands of sampled states: |explicit - online| <= 1e-6 N m and no gaps."""
    d = tuned.designs[name]
    rng = np.random.default_rng(7)
    online = DaqpSolver(d.qp, tuned.fallbacks[name])
    expl = tuned.solvers[name]
    X = np.vstack([sample_operating(d, 1500, rng, P), sample_box(d.qp, 1500, rng)])
    located = 0
    for x in X:
        ue, fe = expl.solve(x)
        uo, fo = online.solve(x)
        assert abs(ue - uo) <= 1e-6, (x, ue, uo)
        assert fe == fo, x                       # no gaps; outside only where infeasible
        located += not fe
    assert located >= 1000


def test_explicit_outside_regions_never_nan(tuned):
    rng = np.random.default_rng(8)
    for name, d in tuned.designs.items():
        for x in rng.uniform(-10, 10, (200, d.qp.n_x)) * d.qp.x_scale:
            du, fb = tuned.solvers[name].solve(x)
            assert math.isfinite(du)
            if tuned.laws[name].locate(x) < 0:
                assert fb


def test_point_location_is_consistent(tuned):
    """The located region's inequalities hold and its law is the stored affine law."""
    rng = np.random.default_rng(9)
    law = tuned.laws["PC"]
    d = tuned.designs["PC"]
    for x in sample_operating(d, 200, rng, P):
        j = law.locate(x)
        if j < 0:
            continue
        stop = law.starts[j + 1] if j + 1 < law.n_regions else len(law.b)
        assert np.all(law.A[law.starts[j]:stop] @ x - law.b[law.starts[j]:stop] <= TOL_LOCATE)
        assert law.evaluate(x) == pytest.approx(law.Kz[j][0] @ x + law.kz[j][0])


def test_regions_report(cache, capsys):
    from backlash_tools.regionscli import paper_closed_loop
    rep = regions_report("paper-tuned", samples=300, cache_dir=cache, quiet=True,
                         closed_loop=paper_closed_loop)
    assert rep["ok"] and rep["max_abs_diff"] <= 1e-6
    assert set(rep["controllers"]) == set(CONTROLLERS)
    for c in rep["controllers"].values():
        assert set(c["validation"]) == {"box", "operating", "closed_loop"}
        assert c["paper_regions"] in (9, 15) and "regions" in c and "laws" in c
        assert all(v["explicit_gaps"] == 0 for v in c["validation"].values())
    # the closed loop visits both contact and both backlash controllers
    assert sum(c["validation"]["closed_loop"]["states"] for c in rep["controllers"].values()) == 2 * 1600
    assert "critical regions" in rep["how_counted"]


def test_regions_main_json(cache, monkeypatch, capsys):
    monkeypatch.setenv("BACKLASH_CACHE_DIR", str(cache))
    assert regions_main(["--config", "paper-tuned", "--json", "--samples", "200"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["config"] == "paper-tuned" and out["ok"]
    assert regions_main(["--config", "paper-tuned", "--samples", "100"]) == 0
    text = capsys.readouterr().out
    assert "PASSED" in text and "paper" in text


def test_literal_regions(cache):
    c = SwitchedMPC(load_config("paper-literal"), solver="explicit", cache_dir=cache)
    u = c.update(0.0, SAMPLE_PERIOD, 0.0, 0.0, 0.0, -100.0, 0.0)
    assert math.isfinite(u)
    counts = c.region_counts()
    assert counts["PC"]["regions"] == counts["NC"]["regions"]

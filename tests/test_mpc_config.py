"""MPC configurations: the paper's numbers, inheritance, validation (config.py)."""
import numpy as np
import pytest

from backlash_mpc import MPCConfig, available_configs, load_config
from backlash_plant import ConfigError, PlantParams

ALPHA = PlantParams().alpha


def test_shipped_configs():
    assert {"paper-literal", "paper-tuned", "tuned-hysteresis"} <= set(available_configs())
    for name in available_configs():
        assert load_config(name).name == name


def test_paper_literal_is_the_paper():
    c = load_config("paper-literal")
    k = c.contact
    assert (k.N, k.N_u, k.N_c, k.R, k.du_max, k.P_equals_Q, k.scaling) == (70, 2, 1, 1.0, 20.0, True, "none")
    Q, P, R = k.weights(ALPHA)
    expected = np.zeros((6, 6))
    expected[1, 1] = 1000.0
    np.testing.assert_array_equal(Q, expected)
    np.testing.assert_array_equal(P, Q)
    np.testing.assert_allclose(k.bounds(ALPHA), [100, 200, 2 * ALPHA, 10, 100, 10])
    b = c.backlash
    assert (b.N, b.N_u, b.N_c, b.R, b.du_max, b.target_factor) == (12, 2, 1, 0.1, 20.0, 1.0)
    Q, _, _ = b.weights(ALPHA)
    expected = np.zeros((5, 5))
    expected[0, 0] = expected[1, 1] = 100.0
    expected[0, 1] = expected[1, 0] = -100.0
    expected[2, 2] = 10.0
    np.testing.assert_array_equal(Q, expected)
    np.testing.assert_allclose(b.bounds(ALPHA), [100, 100, 2 * ALPHA, 10, 10])
    assert c.switching.rule == "paper"


def test_paper_tuned_scaling_and_target():
    lit, tun = load_config("paper-literal"), load_config("paper-tuned")
    for fam in ("contact", "backlash"):
        cl, ct = getattr(lit, fam), getattr(tun, fam)
        assert ct.scaling == "bounds"
        Ql, Pl, Rl = cl.weights(ALPHA)
        Qt, Pt, Rt = ct.weights(ALPHA)
        Di = np.diag(1.0 / cl.bounds(ALPHA))
        np.testing.assert_allclose(Qt, Di @ Ql @ Di)
        np.testing.assert_allclose(Pt, Qt)
        assert Rt == pytest.approx(Rl / 20.0 ** 2)
        assert (ct.N, ct.N_u, ct.N_c, ct.x_max) == (cl.N, cl.N_u, cl.N_c, cl.x_max)
    assert tun.backlash.target_factor == 1.05
    assert tun.contact.weights(ALPHA)[0][1, 1] == pytest.approx(1000.0 / 200.0 ** 2)
    hy = load_config("tuned-hysteresis")
    assert hy.switching.rule == "hysteresis" and hy.switching.e_l_hysteresis > 0
    assert hy.contact == tun.contact and hy.backlash == tun.backlash


def test_round_trip_and_passthrough():
    c = load_config("paper-tuned")
    assert load_config(c) is c
    again = MPCConfig.from_dict(c.to_dict(), name=c.name)
    assert again == c


def _write(tmp_path, text, name="c.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_inheritance_from_file(tmp_path):
    p = _write(tmp_path, "base: paper-tuned\ncontact: {N: 40}\n")
    c = load_config(p)
    base = load_config("paper-tuned")
    assert c.contact.N == 40
    assert c.contact.Q == base.contact.Q and c.backlash == base.backlash


@pytest.mark.parametrize("text, match", [
    ("base: paper-tuned\nbogus: 1\n", "unknown field.*bogus"),
    ("base: paper-tuned\ncontact: {horizon: 3}\n", "contact: unknown field.*horizon"),
    ("base: paper-tuned\ncontact: {Q: {Q22: -1}}\n", r"contact\.Q\.Q22 = -1.*>= 0"),
    ("base: paper-tuned\ncontact: {Q: {Q77: 1}}\n", r"contact\.Q\.Q77.*1 <= i, j <= 6"),
    ("base: paper-tuned\nbacklash: {Q: {Q11: 1, Q22: 1, Q12: 5}}\n", "positive semi-definite"),
    ("base: paper-tuned\nbacklash: {N_u: 13}\n", r"backlash\.N_u = 13.*<= N = 12"),
    ("base: paper-tuned\ncontact: {N_c: 71}\n", r"contact\.N_c = 71.*<= N = 70"),
    ("base: paper-tuned\ncontact: {N: 0}\n", r"contact\.N = 0.*>= 1"),
    ("base: paper-tuned\ncontact: {N: 7.5}\n", r"contact\.N = 7.5.*integer"),
    ("base: paper-tuned\ncontact: {R: 0}\n", r"contact\.R = 0.*> 0"),
    ("base: paper-tuned\ncontact: {du_max: -20}\n", r"contact\.du_max = -20.*> 0"),
    ("base: paper-tuned\ncontact: {scaling: log}\n", r"contact\.scaling.*'none', 'bounds'"),
    ("base: paper-tuned\ncontact: {x_max: {w_x: 1}}\n", r"x_max: unknown state.*w_x"),
    ("base: paper-tuned\ncontact: {x_max: {w_m: .nan}}\n", r"x_max\.w_m.*finite"),
    ("base: paper-tuned\nbacklash: {x_max: {dtheta: 0.0174}}\n", r"x_max\.dtheta.*multiple of alpha"),
    ("base: paper-tuned\nbacklash: {x_max: {dtheta: 0.5 alpha}}\n", r"x_max\.dtheta = 0.5.*> 1"),
    ("base: paper-tuned\nbacklash: {target_factor: 3}\n", r"target_factor = 3.*<= 2"),
    ("base: paper-tuned\ncontact: {target_factor: 1.05}\n", "contact: unknown field.*target_factor"),
    ("base: paper-tuned\ncontact: {P_equals_Q: true, P: {P11: 1}}\n", "P_equals_Q is true"),
    ("base: paper-tuned\nswitching: {rule: paper, e_l_hysteresis: 1}\n", "e_l_hysteresis.*rule 'paper'"),
    ("base: paper-tuned\nswitching: {rule: fuzzy}\n", r"switching\.rule"),
    ("base: paper-tuned\nswitching: {rule: hysteresis, e_l_hysteresis: -1}\n", r"e_l_hysteresis = -1.*>= 0"),
    ("base: no-such-config\n", "unknown configuration 'no-such-config'"),
    ("contact: {N: 3}\n", "missing section 'backlash'"),
    ("[1, 2]\n", "mapping"),
])
def test_bad_values_are_refused(tmp_path, text, match):
    with pytest.raises(ConfigError, match=match):
        load_config(_write(tmp_path, text))


def test_circular_base(tmp_path):
    _write(tmp_path, "base: b.yaml\n", "a.yaml")
    _write(tmp_path, "base: a.yaml\n", "b.yaml")
    with pytest.raises(ConfigError, match="circular"):
        load_config(tmp_path / "a.yaml")


def test_unknown_name_lists_available():
    with pytest.raises(ConfigError, match="available: .*paper-tuned"):
        load_config("nope")


def test_explicit_P(tmp_path):
    c = load_config(_write(tmp_path, "base: paper-tuned\ncontact: {P_equals_Q: false, P: {P22: 2000}}\n"))
    Q, P, _ = c.contact.weights(ALPHA)
    assert P[1, 1] == pytest.approx(2000 / 200.0 ** 2) and Q[1, 1] == pytest.approx(1000 / 200.0 ** 2)


def test_partial_override_of_bounds_and_missing_bound(tmp_path):
    c = load_config(_write(tmp_path, "base: paper-tuned\ncontact: {x_max: {w_m: 120}}\n"))
    assert c.contact.x_max[0] == 120 and c.contact.x_max[1:] == load_config("paper-tuned").contact.x_max[1:]
    d = load_config("paper-literal").to_dict()
    del d["contact"]["x_max"]["e_l"]
    with pytest.raises(ConfigError, match="contact.x_max: missing bound.*e_l"):
        MPCConfig.from_dict(d)
    d = load_config("paper-literal").to_dict()
    del d["backlash"]["N"]
    with pytest.raises(ConfigError, match="backlash: missing field.*N"):
        MPCConfig.from_dict(d)

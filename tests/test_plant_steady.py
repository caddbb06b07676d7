"""steady_state / at_rest: equilibria that the exact plant (and the oracle) keep stationary."""
import numpy as np
import pytest

from backlash_plant import BacklashPlant, ConfigError, PlantParams, at_rest, steady_state
from backlash_plant.oracle import IvpPlant

P = PlantParams()
DT = 250e-6


@pytest.mark.parametrize("speed, load, flank", [
    (-100.0, 0.0, -1),        # the benchmark's steady initial condition
    (100.0, 0.0, None),
    (100.0, -9.0, None),      # the load step pushes on +alpha
    (-50.0, 3.0, -1),
    (20.0, 5.0, None),        # load drives the motor: negative flank
    (0.0, 1.0, -1),
])
def test_steady_state_is_stationary(speed, load, flank):
    x0, T_m = steady_state(P, speed, load, flank)
    T_g = P.b_l * speed - load
    f = np.sign(T_g)
    assert flank is None or f == flank
    assert x0[0] == x0[1] == speed and x0[4] == f * P.alpha
    assert abs(T_m - ((P.b_m + P.b_l) * speed - load)) < 1e-15
    plant = BacklashPlant(P, x0)
    assert plant.mode_code == f
    assert abs(plant.gear_torque - T_g) < 1e-9 * max(1.0, abs(T_g))
    for _ in range(400):                       # 0.1 s
        x = plant.step(T_m, load, DT)
        assert abs(x[0] - speed) < 1e-9 and abs(x[1] - speed) < 1e-9
        assert plant.mode_code == f
    assert plant.events == []
    assert abs(x[3] - speed * 0.1) < 1e-9 * max(1.0, abs(speed))
    assert abs(plant.dtheta - (x0[2] - x0[3])) < 1e-15
    # the oracle agrees it is an equilibrium
    ref = IvpPlant(P, x0)
    for _ in range(20):
        y = ref.step(T_m, load, DT)
    assert np.max(np.abs(y[:2] - speed)) < 1e-9 and ref.events == []


def test_constant_torque_on_a_flank_settles_at_the_friction_speed():
    """From rest on +alpha under constant torques: w -> (T_m + T_l) / (b_m + b_l).

    The rigid-body time constant is (J_m + J_l) / (b_m + b_l) = 16.7 s: steps of 20 s.
    """
    T_m, T_l = 1.0, -0.2
    plant = BacklashPlant(P, [0.0, 0.0, P.alpha, 0.0, P.alpha])
    for _ in range(30):
        x = plant.step(T_m, T_l, 20.0)
    w_inf = (T_m + T_l) / (P.b_m + P.b_l)
    assert plant.mode == "positive_contact" and plant.events == []
    assert abs(x[0] - w_inf) < 1e-9 * w_inf and abs(x[1] - w_inf) < 1e-9 * w_inf
    x_ss, T_ss = steady_state(P, w_inf, T_l)
    assert abs(T_ss - T_m) < 1e-12
    assert abs(plant.dtheta - (x_ss[2] - x_ss[3])) < 1e-12


def test_wrong_flank_is_refused_with_a_clear_error():
    with pytest.raises(ConfigError, match=r"flank \+1 cannot carry.*-0.02.*flank -1"):
        steady_state(P, -100.0, 0.0, flank=1)
    with pytest.raises(ConfigError, match=r"flank -1 cannot carry"):
        steady_state(P, 100.0, -9.0, flank=-1)


@pytest.mark.parametrize("kw, match", [
    (dict(speed=float("nan")), "speed"),
    (dict(speed=float("inf")), "speed"),
    (dict(speed="100"), "speed"),
    (dict(speed=100.0, load_torque=float("nan")), "load_torque"),
    (dict(speed=100.0, flank=0), "flank"),
    (dict(speed=100.0, flank=2), "flank"),
    (dict(speed=100.0, flank=True), "flank"),
])
def test_bad_arguments(kw, match):
    with pytest.raises(ConfigError, match=match):
        steady_state(P, **kw)


def test_zero_torque_picks_positive_flank_and_rests_there():
    x0, T_m = steady_state(P, 0.0, 0.0)
    assert x0[4] == P.alpha and T_m == 0.0
    plant = BacklashPlant(P, x0)
    assert plant.mode == "positive_contact" and plant.gear_torque == 0.0
    for _ in range(40):
        x = plant.step(0.0, 0.0, DT)
    assert np.array_equal(x, x0) and plant.events == [] and plant.mode == "positive_contact"


def test_at_rest_is_mid_gap_and_stays():
    x0, T_m = at_rest(P)
    assert np.array_equal(x0, np.zeros(5)) and T_m == 0.0
    plant = BacklashPlant(P, x0)
    for _ in range(40):
        x = plant.step(T_m, 0.0, DT)
    assert plant.mode == "backlash" and np.array_equal(x, np.zeros(5)) and plant.events == []

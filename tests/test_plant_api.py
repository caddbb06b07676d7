"""BacklashPlant API: argument checks, reset, initial mode from conditions (1)-(3), caches."""
import math

import numpy as np
import pytest

from backlash_plant import BacklashPlant, GearEvent, PlantParams
from backlash_plant.oracle import IvpPlant

P = PlantParams()
DT = 250e-6


@pytest.mark.parametrize("cls", [BacklashPlant, IvpPlant])
@pytest.mark.parametrize("arg, value", [("T_m", math.nan), ("T_m", math.inf), ("T_l", -math.inf),
                                        ("T_l", math.nan)])
def test_step_rejects_non_finite_torques(cls, arg, value):
    plant = cls()
    kw = {"T_m": 0.0, "T_l": 0.0, "dt": DT, arg: value}
    with pytest.raises(ValueError, match=arg + ".*finite"):
        plant.step(**kw)
    assert plant.t == 0.0 and np.all(plant.state == 0.0), "a refused step changes nothing"


@pytest.mark.parametrize("dt", [-DT, -0.0 - 1e-300, math.nan, math.inf])
def test_step_rejects_bad_dt(dt):
    plant = BacklashPlant()
    with pytest.raises(ValueError, match="dt.*>= 0"):
        plant.step(1.0, 0.0, dt)


@pytest.mark.parametrize("value", ["1.0", None, [1.0], True])
def test_step_rejects_non_numbers(value):
    plant = BacklashPlant()
    with pytest.raises(ValueError, match="T_m"):
        plant.step(value, 0.0, DT)


def test_step_accepts_numpy_scalars_and_zero_dt():
    plant = BacklashPlant()
    x = plant.step(np.float32(1.0), np.int64(0), np.float64(DT))
    assert x[0] > 0.0
    y = plant.step(5.0, 0.0, 0.0)
    assert np.array_equal(x, y) and plant.t == DT


@pytest.mark.parametrize("x0, match", [
    ([0.0] * 4, "5 finite numbers"),
    ([0.0] * 6, "5 finite numbers"),
    ([0.0, 0.0, math.nan, 0.0, 0.0], "5 finite numbers"),
    ([0.0, math.inf, 0.0, 0.0, 0.0], "5 finite numbers"),
    (["a", 0, 0, 0, 0], "5 finite numbers"),
    ([0.0, 0.0, 0.0, 0.0, 0.01], "th_b.*alpha"),
    ([0.0, 0.0, 0.0, 0.0, -0.0088], "th_b.*alpha"),
])
def test_reset_validates_x0(x0, match):
    with pytest.raises(ValueError, match=match):
        BacklashPlant(P, x0)
    plant = BacklashPlant(P)
    with pytest.raises(ValueError, match=match):
        plant.reset(x0)


def test_reset_clears_time_events_and_sets_state():
    plant = BacklashPlant(P, [20.0, 0.0, 0.0, 0.0, 0.0])
    for _ in range(20):
        plant.step(0.0, 0.0, DT)
    assert plant.events and plant.t > 0
    x0 = [1.0, 2.0, 3.0, 2.995, 0.001]
    plant.reset(x0)
    assert plant.t == 0.0 and plant.events == []
    assert np.allclose(plant.state, x0, rtol=0, atol=1e-15)
    assert abs(plant.dtheta - 0.005) < 1e-15
    assert plant.mode == "backlash" and plant.mode_code == 0


def test_initial_mode_follows_conditions_1_to_3():
    a = P.alpha
    r = P.c / P.b
    # on +alpha: contact if s >= 0, else backlash (condition 2); s = dw + r (dtheta - th_b)
    cases = [([0.0, 0.0, a + 1e-5, 0.0, a], "positive_contact"),
             ([0.0, 0.0, a - 1e-5, 0.0, a], "backlash"),
             ([0.0, 0.0, a, 0.0, a], "positive_contact"),       # s = 0: not condition (2)
             ([-1.0, 0.0, a + 0.5 / r, 0.0, a], "backlash"),    # s = -0.5
             ([0.0, 0.0, -a - 1e-5, 0.0, -a], "negative_contact"),
             ([0.0, 0.0, -a + 1e-5, 0.0, -a], "backlash"),     # condition (3)
             ([5.0, -5.0, 0.0, 0.0, 0.0], "backlash")]          # condition (1)
    for x0, mode in cases:
        for cls in (BacklashPlant, IvpPlant):
            assert cls(P, x0).mode == mode, (cls, x0)


def test_leaving_a_flank_from_reset_is_not_an_event():
    a = P.alpha
    plant = BacklashPlant(P, [-1.0, 0.0, a, 0.0, a])          # on +alpha, moving inwards
    for _ in range(4):
        plant.step(0.0, 0.0, DT)
    assert plant.events == [] and plant.state[4] < a


def test_state_is_a_copy_and_mode_names():
    plant = BacklashPlant()
    x = plant.state
    x[0] = 99.0
    assert plant.state[0] == 0.0
    assert plant.mode in ("backlash", "positive_contact", "negative_contact")
    assert plant.gear_torque == 0.0


def test_values_are_the_state_as_floats_bit_for_bit():
    # the nodes publish `values`; `backlash sim` records `state`: a lockstep run equals it only
    # if they are the same numbers (through impacts, contact and releases: both step paths)
    plant = BacklashPlant(P, [30.0, 0.0, 0.0, 0.0, 0.0])
    kinds = set()
    for k in range(4000):
        plant.step(5.0 if (k // 400) % 2 else -5.0, -1.0, DT)
        v, x = plant.values, plant.state
        assert all(type(f) is float for f in v)
        assert np.array_equal(np.array(v), x)
        kinds.update(e.kind for e in plant.events)
    assert kinds == {"impact", "release"}


def test_events_are_gear_events():
    plant = BacklashPlant(P, [30.0, 0.0, 0.0, 0.0, 0.0])
    for _ in range(10):
        plant.step(0.0, 0.0, DT)
    ev = plant.events[0]
    assert isinstance(ev, GearEvent)
    assert (ev.kind, ev.flank) == ("impact", 1)
    assert 0.0 < ev.time < 10 * DT and ev.relative_speed > 0.0


def test_step_length_cache_is_bounded():
    plant = BacklashPlant()
    for k in range(40):
        plant.step(0.1, 0.0, DT * (1 + k / 100))
    assert len(plant._steps) <= 16


def test_params_type_checked():
    with pytest.raises(TypeError, match="PlantParams"):
        BacklashPlant({"J_m": 1e-3})

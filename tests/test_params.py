"""PlantParams: Table 1 defaults, validation of every field, YAML round trip."""
import math

import pytest
import yaml

from backlash_plant import ConfigError, PlantParams

TABLE_1 = dict(J_m=1e-3, J_l=4e-3, b_m=1e-4, b_l=2e-4, c=2.0213e4, b=8.042e-1, alpha=8.7e-3)
POSITIVE = ["J_m", "J_l", "c", "b", "alpha"]      # > 0
NON_NEGATIVE = ["b_m", "b_l"]                     # >= 0


def test_defaults_are_table_1():
    assert PlantParams().to_dict() == TABLE_1


@pytest.mark.parametrize("field", POSITIVE)
@pytest.mark.parametrize("value", [0.0, -1e-3, 0])
def test_non_positive_refused(field, value):
    with pytest.raises(ConfigError, match=rf"PlantParams\.{field} = .*must be > 0"):
        PlantParams(**{field: value})


@pytest.mark.parametrize("field", NON_NEGATIVE)
def test_negative_friction_refused_zero_accepted(field):
    with pytest.raises(ConfigError, match=rf"PlantParams\.{field} = -1e-05: must be >= 0"):
        PlantParams(**{field: -1e-5})
    assert getattr(PlantParams(**{field: 0.0}), field) == 0.0


def test_gap_below_pi():
    with pytest.raises(ConfigError, match=r"PlantParams\.alpha = 3\.2: must be > 0 and < 3\.14159 rad"):
        PlantParams(alpha=3.2)


@pytest.mark.parametrize("field", POSITIVE + NON_NEGATIVE)
@pytest.mark.parametrize("value, why", [(math.nan, "finite"), (math.inf, "finite"), (-math.inf, "finite"),
                                        (True, "real number"), ("1e-3", "real number"),
                                        (None, "real number"), ([1.0], "real number")])
def test_non_numbers_refused_naming_field_and_range(field, value, why):
    with pytest.raises(ConfigError) as exc:
        PlantParams(**{field: value})
    msg = str(exc.value)
    assert f"PlantParams.{field}" in msg and why in msg
    assert (">= 0" if field in NON_NEGATIVE else "> 0") in msg, msg


def test_ints_are_accepted_as_floats():
    p = PlantParams(c=20000)
    assert p.c == 20000.0 and isinstance(p.c, float)


def test_unknown_key_refused():
    with pytest.raises(ConfigError, match=r"unknown field\(s\) 'Jm'; allowed: J_l, J_m"):
        PlantParams.from_dict({"Jm": 1e-3})
    with pytest.raises(TypeError):
        PlantParams(Jm=1e-3)


def test_frozen():
    p = PlantParams()
    with pytest.raises(Exception):
        p.J_m = 2.0


def test_yaml_round_trip(tmp_path):
    p = PlantParams(J_l=5e-3, c=1.5e4, b_m=0.0)
    f = tmp_path / "plant.yaml"
    f.write_text(yaml.safe_dump(p.to_dict()))
    assert PlantParams.from_yaml(f) == p
    g = tmp_path / "nested.yaml"
    g.write_text(yaml.safe_dump({"plant": p.to_dict()}))
    assert PlantParams.from_yaml(g) == p
    h = tmp_path / "partial.yaml"
    h.write_text("alpha: 0.01\n")
    assert PlantParams.from_yaml(h) == PlantParams(alpha=0.01)
    e = tmp_path / "empty.yaml"
    e.write_text("")
    assert PlantParams.from_yaml(e) == PlantParams()


@pytest.mark.parametrize("text, match", [
    ("J_m: abc\n", r"PlantParams\.J_m = 'abc': must be a real number > 0"),
    ("c: [1, 2]\n", r"PlantParams\.c = \[1, 2\]: must be a real number > 0"),
    ("b: -0.5\n", r"PlantParams\.b = -0\.5: must be > 0"),
    ("b_l: .nan\n", r"PlantParams\.b_l = nan: must be finite"),
    ("alpha: true\n", r"PlantParams\.alpha = True: must be a real number"),
    ("Jm: 0.001\n", r"unknown field\(s\) 'Jm'"),
    ("plant:\n  J_m: 0.001\n  foo: 1\n", r"unknown field\(s\) 'foo'"),
    ("- 1\n- 2\n", r"must hold a mapping"),
    ("J_m: [\n", r"not valid YAML"),
])
def test_bad_yaml_refused(tmp_path, text, match):
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=match):
        PlantParams.from_yaml(f)


def test_missing_yaml_file(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        PlantParams.from_yaml(tmp_path / "nope.yaml")


def test_yaml_exponent_without_a_decimal_point_is_a_number(tmp_path):
    # YAML 1.1 reads `1e-3` as a string; our loader reads it as the float users mean
    f = tmp_path / "p.yaml"
    f.write_text("J_m: 1e-3\nc: 2E+4\n")
    p = PlantParams.from_yaml(f)
    assert p.J_m == 1e-3 and p.c == 2e4

from fractions import Fraction

import pytest

import pi_mdp
from pi_mdp import Dimension, UnitError, dimension


def test_base_dimensions_of_derived_units():
    assert dimension("N*m") == Dimension({"mass": 1, "length": 2, "time": -2})
    assert dimension("N") == Dimension({"mass": 1, "length": 1, "time": -2})
    assert dimension("m/s^2") == Dimension({"length": 1, "time": -2})
    assert dimension("W/(m*K)") == Dimension(
        {"mass": 1, "length": 1, "time": -3, "temperature": -1}
    )
    assert dimension("ohm") == Dimension({"mass": 1, "length": 2, "time": -3, "current": -2})


def test_angles_and_pure_numbers_are_dimensionless():
    assert dimension("rad/s") == dimension("1/s")
    for unit in ("1", "dimensionless", "rad", "degree", "m/m"):
        assert dimension(unit).is_dimensionless, unit


def test_fractional_exponents_are_exact():
    assert dimension("m^0.5")["length"] == Fraction(1, 2)
    assert dimension("m^(1/3)")["length"] == Fraction(1, 3)
    # float residues of exponents that cancel are zeros, not dimensions
    cancelled = dimension("m^0.1*m^0.2/m^0.3")
    assert cancelled.is_dimensionless and cancelled == dimension("1")


def test_algebra():
    length, time = dimension("m"), dimension("s")
    assert length / time == dimension("m/s")
    assert (length / time) ** 2 == dimension("m^2/s^2")
    assert length * length**-1 == Dimension()


@pytest.mark.parametrize("bad", ["furlongz", "kg**", "", "m/"])
def test_unparsable_units_name_the_unit(bad):
    with pytest.raises(UnitError) as err:
        dimension(bad)
    assert repr(bad) in str(err.value) or "empty" in str(err.value)


def test_non_unit_objects_are_rejected():
    with pytest.raises(UnitError, match="not a unit"):
        dimension(3.5)


def test_public_names_are_the_objects_of_their_modules():
    import importlib

    buckingham_module = importlib.import_module("pi_mdp.buckingham")
    transform_module = importlib.import_module("pi_mdp.transform")
    units_module = importlib.import_module("pi_mdp.units")
    wrapper_module = importlib.import_module("pi_mdp.wrapper")

    assert pi_mdp.dimension is units_module.dimension
    assert pi_mdp.buckingham is buckingham_module.buckingham
    assert pi_mdp.UnitSpec is transform_module.UnitSpec
    assert pi_mdp.PiTransform is transform_module.PiTransform
    assert pi_mdp.PiMDPWrapper is wrapper_module.PiMDPWrapper
    # and they do what the package says: the pendulum torque's group is τ/(m g l)
    group = pi_mdp.buckingham({"torque": "N*m"}, {"m": "kg", "l": "m", "g": "m/s^2"})
    assert group.groups["torque"].exponents == {"m": -1, "l": -1, "g": -1}


CONTEXT = {"m": "kg", "l": "m", "g": "m/s^2"}


@pytest.mark.parametrize(
    ("unit", "fix"), [("Nm", "N*m"), ("Nms", "N*m*s"), ("kNm", "kN*m"), ("Nm/s", "N*m/s")]
)
def test_yarn_count_is_refused_with_the_product_it_was_meant_to_be(unit, fix):
    """pint reads "Nm" as number_meter, a textile yarn count of dimension [length]/[mass]."""
    assert dimension("Nm") == Dimension({"length": 1, "mass": -1})  # the parser itself is pint's
    with pytest.raises(pi_mdp.BuckinghamError) as err:
        pi_mdp.buckingham({"torque": unit}, CONTEXT)
    text = str(err.value)
    assert "'torque'" in text and repr(unit) in text and "yarn count" in text
    assert "[length] * [mass]^(-1)" in text and f"did you mean {fix!r}" in text


@pytest.mark.parametrize(
    ("unit", "factor"),
    [("deg", "57.2958"), ("deg/s", "57.2958"), ("rpm", "9.5493"), ("percent", "100")],
)
def test_units_that_are_pure_numbers_with_a_factor_are_refused(unit, factor):
    """Angles are dimensionless: 'deg' is the number π/180, which the toolkit (reading
    dimensions only, never converting values) would drop."""
    with pytest.raises(ValueError) as err:
        pi_mdp.UnitSpec(observation={"theta": unit}, action={"torque": "N*m"}, context=CONTEXT)
    text = str(err.value)
    assert "'theta'" in text and repr(unit) in text and f"{factor} times" in text


def test_coherent_and_dimensional_units_with_factors_are_accepted():
    basis = pi_mdp.buckingham(
        {"theta": "rad", "theta_dot": "rad/s", "x": "cm", "force": "hN", "t": "ms"}, CONTEXT
    )
    assert basis.groups["theta"].exponents == {}
    assert basis.groups["theta_dot"].exponents == {"l": Fraction(1, 2), "g": Fraction(-1, 2)}
    assert basis.groups["force"].exponents == {"m": -1, "g": -1}

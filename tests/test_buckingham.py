"""Π-groups of known systems, exact to the rational exponent."""

from fractions import Fraction as F

import pytest

from pi_mdp import BuckinghamError, buckingham

PENDULUM_VARS = {"cos_theta": "1", "sin_theta": "1", "theta_dot": "rad/s", "torque": "N*m"}
PENDULUM_CTX = {"m": "kg", "l": "m", "g": "m/s^2"}
CARTPOLE_VARS = {
    "x": "m",
    "cos_theta": "1",
    "sin_theta": "1",
    "x_dot": "m/s",
    "theta_dot": "rad/s",
    "force": "N",
}
CARTPOLE_CTX = {"pole_mass": "kg", "pole_length": "m", "cart_mass": "kg", "g": "m/s^2"}


def exps(basis, name):
    return dict(basis.groups[name].exponents)


def test_pendulum_groups_corrected():
    basis = buckingham(PENDULUM_VARS, PENDULUM_CTX)
    assert basis.repeating == ("m", "l", "g")
    assert exps(basis, "cos_theta") == {}
    # paper's Table 1 has θ̇·√(g/L): inverted. Dimensionally correct is θ̇·√(L/g).
    assert exps(basis, "theta_dot") == {"l": F(1, 2), "g": F(-1, 2)}
    # the torque is M L² T⁻²: u/(m g l), not u/(m g)
    assert exps(basis, "torque") == {"m": F(-1), "l": F(-1), "g": F(-1)}
    assert basis.context_groups == []
    assert str(basis.groups["theta_dot"]) == "theta_dot * l^(1/2) * g^(-1/2)"
    assert str(basis.groups["torque"]) == "torque * m^(-1) * l^(-1) * g^(-1)"
    assert basis.scale("torque", {"m": 1.0, "l": 1.0, "g": 10.0}) == pytest.approx(0.1)


def test_cartpole_groups_with_paper_repeating_set():
    basis = buckingham(CARTPOLE_VARS, CARTPOLE_CTX, repeating=["pole_mass", "pole_length", "g"])
    assert exps(basis, "x") == {"pole_length": F(-1)}
    assert exps(basis, "x_dot") == {"pole_length": F(-1, 2), "g": F(-1, 2)}
    assert exps(basis, "theta_dot") == {"pole_length": F(1, 2), "g": F(-1, 2)}
    assert exps(basis, "force") == {"pole_mass": F(-1), "g": F(-1)}
    (group,) = basis.context_groups
    assert dict(group.exponents) == {"cart_mass": F(1), "pole_mass": F(-1)}
    assert str(group) == "cart_mass * pole_mass^(-1)"


def test_cartpole_cart_mass_scaling():
    basis = buckingham(CARTPOLE_VARS, CARTPOLE_CTX, repeating=["cart_mass", "pole_length", "g"])
    assert exps(basis, "force") == {"cart_mass": F(-1), "g": F(-1)}
    assert dict(basis.context_groups[0].exponents) == {"pole_mass": F(1), "cart_mass": F(-1)}


def test_automatic_repeating_set_in_declaration_order():
    basis = buckingham(CARTPOLE_VARS, CARTPOLE_CTX)
    assert basis.repeating == ("pole_mass", "pole_length", "g")
    basis = buckingham(CARTPOLE_VARS, {"cart_mass": "kg", **CARTPOLE_CTX})
    assert basis.repeating == ("cart_mass", "pole_length", "g")


def test_rc_circuit():
    """Electric circuit: time in units of RC, charge in units of C·V0, current of V0/R."""
    basis = buckingham({"t": "s", "q": "C", "i": "A", "v": "V"}, {"R": "ohm", "C": "F", "V0": "V"})
    assert basis.repeating == ("R", "C", "V0")
    assert exps(basis, "t") == {"R": F(-1), "C": F(-1)}
    assert exps(basis, "q") == {"C": F(-1), "V0": F(-1)}
    assert exps(basis, "i") == {"R": F(1), "V0": F(-1)}
    assert exps(basis, "v") == {"V0": F(-1)}


def test_heat_conduction():
    """Fourier number t·α/L², and heat flux q·L/(k·ΔT): temperature as a base dimension."""
    basis = buckingham(
        {"t": "s", "T": "K", "q": "W/m^2"},
        {"L": "m", "alpha": "m^2/s", "k": "W/(m*K)", "dT": "K"},
    )
    assert exps(basis, "t") == {"L": F(-2), "alpha": F(1)}
    assert exps(basis, "T") == {"dT": F(-1)}
    assert exps(basis, "q") == {"L": F(1), "k": F(-1), "dT": F(-1)}
    assert basis.context_groups == []


def test_drag_with_reynolds_number_as_context_group():
    basis = buckingham(
        {"F": "N", "omega": "1/s"},
        {"rho": "kg/m^3", "v": "m/s", "D": "m", "mu": "Pa*s"},
    )
    assert exps(basis, "F") == {"rho": F(-1), "v": F(-2), "D": F(-2)}
    assert exps(basis, "omega") == {"v": F(-1), "D": F(1)}
    (re,) = basis.context_groups
    assert dict(re.exponents) == {"mu": F(1), "rho": F(-1), "v": F(-1), "D": F(-1)}


def test_fewer_independent_dimensions_than_base_dimensions():
    """Context {v, t}: length and time appear but only as L/T and T; still rank 2."""
    basis = buckingham({"x": "m"}, {"v": "m/s", "tau": "s", "u": "km/h"})
    assert basis.repeating == ("v", "tau")
    assert exps(basis, "x") == {"v": F(-1), "tau": F(-1)}
    assert len(basis.context_groups) == 1  # u / v (a unit conversion factor apart)


def test_variable_the_context_cannot_cancel_names_variable_and_dimension():
    with pytest.raises(BuckinghamError, match=r"'T'.*temperature"):
        buckingham({"T": "K"}, {"m": "kg", "l": "m"})
    with pytest.raises(BuckinghamError, match=r"'theta_dot'.*time"):
        buckingham({"theta_dot": "rad/s"}, {"m": "kg", "l": "m"})


def test_variable_in_span_of_bases_but_not_of_context():
    with pytest.raises(BuckinghamError, match=r"'x'.*no product of powers"):
        buckingham({"x": "m"}, {"v": "m/s"})


def test_dependent_repeating_set_is_named():
    with pytest.raises(
        BuckinghamError, match=r"dependent.*'cart_mass' has the dimension of pole_mass"
    ):
        buckingham(CARTPOLE_VARS, CARTPOLE_CTX, repeating=["pole_mass", "cart_mass", "g"])


def test_repeating_set_that_does_not_span():
    with pytest.raises(BuckinghamError, match=r"spans 2 of the context's 3"):
        buckingham(PENDULUM_VARS, PENDULUM_CTX, repeating=["m", "l"])


def test_repeating_errors():
    with pytest.raises(BuckinghamError, match=r"\['M'\] are not in the context"):
        buckingham(PENDULUM_VARS, PENDULUM_CTX, repeating=["M", "l", "g"])
    with pytest.raises(BuckinghamError, match="twice"):
        buckingham(PENDULUM_VARS, PENDULUM_CTX, repeating=["m", "m", "g"])
    with pytest.raises(BuckinghamError, match="string"):
        buckingham(PENDULUM_VARS, PENDULUM_CTX, repeating="mlg")


def test_unknown_unit_names_the_variable():
    with pytest.raises(BuckinghamError, match=r"variable 'torque'.*'Nm2x'"):
        buckingham({"torque": "Nm2x"}, PENDULUM_CTX)
    with pytest.raises(BuckinghamError, match=r"context variable 'g'"):
        buckingham({"x": "m"}, {"l": "m", "g": "meters per sec^^"})


def test_overlapping_names():
    with pytest.raises(BuckinghamError, match="both"):
        buckingham({"l": "m"}, {"l": "m"})


@pytest.mark.parametrize("value", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_context_values_in_fractional_or_negative_powers(value):
    basis = buckingham(PENDULUM_VARS, PENDULUM_CTX)
    with pytest.raises(ValueError, match=r"context value l="):
        basis.scale("theta_dot", {"m": 1.0, "l": value, "g": 10.0})


def test_str_of_basis_lists_every_group():
    text = str(buckingham(CARTPOLE_VARS, CARTPOLE_CTX))
    assert "Π(force) = force * pole_mass^(-1) * g^(-1)" in text
    assert "context group: cart_mass * pole_mass^(-1)" in text

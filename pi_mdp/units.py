"""Physical dimensions of units, parsed with pint.

A :class:`Dimension` is the vector of exponents of a unit over the base dimensions that pint
knows (``[mass]``, ``[length]``, ``[time]``, ``[temperature]``, ``[current]``, ...). Angles are
dimensionless, as pint treats them: ``dimension("rad/s") == dimension("1/s")``.

The toolkit reads only the *dimension* of a unit and never converts values. :func:`check_unit`,
which every declaration of units goes through (:func:`~pi_mdp.buckingham`,
:class:`~pi_mdp.UnitSpec`, :class:`~pi_mdp.PiMDPWrapper`), refuses two known traps of that
reading: pint's ``"Nm"`` is a textile yarn count (dimension ``[length]/[mass]``), not a
newton-metre, and an angle or ratio with a numeric factor (``"deg"``, ``"rpm"``,
``"percent"``) is a pure number whose factor would be silently dropped.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from fractions import Fraction
from functools import lru_cache
from typing import Any

import pint

__all__ = ["Dimension", "UnitError", "check_unit", "dimension", "unit_registry"]


class UnitError(ValueError):
    """A unit string that pint cannot parse, or a unit where a plain number was expected."""


@lru_cache(maxsize=1)
def unit_registry() -> pint.UnitRegistry:
    """The shared pint registry (built once: building one takes ~0.1 s)."""
    return pint.UnitRegistry()


def _to_fraction(value: float | int | Fraction) -> Fraction:
    # pint stores exponents as int or float (e.g. 0.5 for "m^0.5"); recover the exact rational.
    return Fraction(value).limit_denominator(10_000)


class Dimension(Mapping[str, Fraction]):
    """Exponents of a physical quantity over base dimensions, e.g. ``{"mass": 1, "length": 2}``.

    Zero exponents are dropped, so two dimensions are equal exactly when they are the same
    physical dimension. Supports ``*``, ``/`` and ``**`` like the quantities they describe.

    :param exponents: mapping from base-dimension name (without pint's brackets) to exponent.
    """

    __slots__ = ("_exponents",)

    def __init__(self, exponents: Mapping[str, Fraction | int | float] | None = None) -> None:
        items = {} if exponents is None else exponents
        # round to a Fraction first: m^0.1·m^0.2/m^0.3 leaves a float residue, not a zero
        exact = {name.strip("[]"): _to_fraction(exp) for name, exp in items.items()}
        self._exponents: dict[str, Fraction] = {k: v for k, v in exact.items() if v != 0}

    def __getitem__(self, key: str) -> Fraction:
        return self._exponents.get(key, Fraction(0))

    def __iter__(self) -> Iterator[str]:
        return iter(self._exponents)

    def __len__(self) -> int:
        return len(self._exponents)

    def __contains__(self, key: object) -> bool:
        return key in self._exponents

    def __eq__(self, other: object) -> bool:
        if isinstance(other, Dimension):
            return self._exponents == other._exponents
        return NotImplemented

    def __hash__(self) -> int:
        return hash(frozenset(self._exponents.items()))

    def __mul__(self, other: Dimension) -> Dimension:
        keys = set(self) | set(other)
        return Dimension({k: self[k] + other[k] for k in keys})

    def __truediv__(self, other: Dimension) -> Dimension:
        keys = set(self) | set(other)
        return Dimension({k: self[k] - other[k] for k in keys})

    def __pow__(self, power: int | Fraction) -> Dimension:
        return Dimension({k: v * Fraction(power) for k, v in self._exponents.items()})

    @property
    def is_dimensionless(self) -> bool:
        """Whether every exponent is zero."""
        return not self._exponents

    def __repr__(self) -> str:
        return f"Dimension({self})"

    def __str__(self) -> str:
        if not self._exponents:
            return "1"
        parts = []
        for name, exp in sorted(self._exponents.items()):
            parts.append(f"[{name}]" if exp == 1 else f"[{name}]^({exp})")
        return " * ".join(parts)


def dimension(unit: Any) -> Dimension:
    """Physical dimension of a unit.

    :param unit: a unit string pint can parse (``"N*m"``, ``"m/s^2"``, ``"rad"``, ``"1"``,
        ``"dimensionless"``), a pint unit or quantity, or a :class:`Dimension` (returned as is).
    :return: the exponents of the unit over pint's base dimensions.
    :raises UnitError: if the unit cannot be parsed or is not a unit.
    """
    if isinstance(unit, Dimension):
        return unit
    registry = unit_registry()
    if isinstance(unit, str):
        text = unit.strip()
        if text == "":
            raise UnitError("empty unit string: write '1' or 'dimensionless' for a pure number")
        try:
            parsed = registry.parse_expression(text)
        except Exception as exc:  # pint raises several types (UndefinedUnitError, SyntaxError...)
            raise UnitError(f"cannot parse unit {unit!r}: {exc}") from exc
        if not isinstance(parsed, registry.Quantity):
            # a bare number such as "1" or "2"
            return Dimension()
        unit = parsed
    dimensionality = getattr(unit, "dimensionality", None)
    if dimensionality is None:
        raise UnitError(f"not a unit: {unit!r} (of type {type(unit).__name__})")
    return Dimension(dict(dimensionality))


#: what people usually mean by units that pint reads as a textile yarn count (``number_meter``)
_YARN_COUNT_FIXES = {"Nm": "N*m", "Nms": "N*m*s", "kNm": "kN*m", "mNm": "mN*m", "MNm": "MN*m"}


def _suggest_product(unit: str) -> str:
    for wrong, right in sorted(_YARN_COUNT_FIXES.items(), key=lambda kv: -len(kv[0])):
        if wrong in unit:
            return unit.replace(wrong, right)
    return "N*m"


def check_unit(unit: Any) -> Dimension:
    """:func:`dimension` of a declared unit, refusing the known traps of pint's reading.

    * A yarn count: pint reads ``"Nm"`` (and ``"Nms"``, ``"kNm"``) as ``number_meter``, a
      textile unit of dimension ``[length]/[mass]``; a torque is ``"N*m"``.
    * A dimensionless unit with a factor: ``"deg"`` is the pure number π/180 to pint (angles
      are dimensionless), ``"rpm"`` is 2π/60 rad/s, ``"percent"`` 0.01. The toolkit reads only
      dimensions and never converts values, so the factor would be dropped without a word:
      Π of an angular speed in deg/s would be 180/π times the dimensionless group. Declare
      ``"rad"``, ``"rad/s"`` or ``"1"`` and give the env's values in those units (e.g.
      ``np.deg2rad``).

    Dimensional units with a factor (``"cm"``, ``"ms"``, ``"hN"``) are accepted: a Π-group
    of consistent units is then a constant multiple of the SI one, the same at every context.

    :param unit: anything :func:`dimension` accepts.
    :return: its dimension.
    :raises UnitError: if the unit cannot be parsed or is one of the traps above.
    """
    dim = dimension(unit)
    if not isinstance(unit, str):
        return dim
    registry = unit_registry()
    parsed = registry.parse_expression(unit.strip())
    if not isinstance(parsed, registry.Quantity):
        return dim
    for name, _power in parsed.unit_items():
        if name.endswith("number_meter"):
            yarn = dimension(name)
            raise UnitError(
                f"{unit!r} is read by pint as {name} (a textile yarn count, dimension {yarn}), "
                f"giving dimension {dim}; did you mean {_suggest_product(unit)!r}?"
            )
        base = registry.Quantity(1.0, name).to_base_units()
        base_units = dict(base.unit_items())
        factor = float(base.magnitude)
        pure = not base_units or "radian" in base_units
        if pure and abs(factor - 1.0) > 1e-12:
            angle = "radian" in base_units
            coherent = base.units if angle else "(dimensionless)"
            hint = (
                "declare the SI unit ('rad', 'rad/s', ...) and give the values in radians "
                "(e.g. np.deg2rad)"
                if angle
                else "declare '1' and give the values as plain fractions"
            )
            raise UnitError(
                f"{unit!r} holds {name}, {'an angle' if angle else 'a ratio'} that pint reads "
                f"as {factor:.6g} {coherent}, a pure number: the toolkit reads only dimensions "
                f"and never converts values, so that factor would be dropped and the Π value "
                f"would be {1.0 / factor:.6g} times the dimensionless group; {hint}"
            )
    return dim

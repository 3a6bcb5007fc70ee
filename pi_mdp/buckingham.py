"""The Buckingham-Π theorem with exact rational exponents.

For each variable ``x`` of dimension ``[x]`` and a context ``c = (c_1, ..., c_k)`` whose
dimensions span ``[x]``, :func:`buckingham` finds exponents ``e`` (exact
:class:`~fractions.Fraction`) such that ``x * prod_j c_j**e_j`` is dimensionless. The variable
keeps exponent 1, so the map ``x -> x * scale(c)`` is linear and invertible for a fixed context.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

from pi_mdp.units import Dimension, check_unit

__all__ = ["BuckinghamError", "PiBasis", "PiGroup", "buckingham", "check_context_value"]


class BuckinghamError(ValueError):
    """Raised when the Π-groups asked for do not exist (or the request is malformed)."""


def _format_exponent(exp: Fraction) -> str:
    return str(exp) if exp.denominator == 1 and exp >= 0 else f"({exp})"


@dataclass(frozen=True)
class PiGroup:
    """A dimensionless power law ``variable * prod_j c_j**exponents[c_j]``.

    :param name: the variable this group makes dimensionless (for a context group: the
        non-repeating context variable it is built on).
    :param exponents: exponents over context variable names (zero exponents omitted). For a
        context group the group's own context variable is included with exponent 1.
    :param is_context_group: whether the group is made of context variables alone.
    """

    name: str
    exponents: Mapping[str, Fraction]
    is_context_group: bool = False

    def exponent(self, context_name: str) -> Fraction:
        """Exponent of one context variable (0 when it does not appear)."""
        return self.exponents.get(context_name, Fraction(0))

    def scale(self, context: Mapping[str, float]) -> float:
        """``prod_j c_j**e_j``: for a variable group, the factor with ``x_pi = x * scale``; for
        a context group, the group's value.

        :param context: values of (at least) the context variables in ``exponents``.
        """
        result = 1.0
        for cname, exp in self.exponents.items():
            if cname not in context:
                raise KeyError(f"context value {cname!r} missing (needed by group {self.name!r})")
            result *= _power(context[cname], exp, cname)
        return result

    def __str__(self) -> str:
        parts = [] if self.is_context_group else [self.name]
        items = list(self.exponents.items())
        if self.is_context_group:
            # own variable first, for readability: "cart_mass * pole_mass^(-1)"
            items.sort(key=lambda kv: kv[0] != self.name)
        for cname, exp in items:
            parts.append(cname if exp == 1 else f"{cname}^{_format_exponent(exp)}")
        return " * ".join(parts) if parts else "1"


def check_context_value(name: str, value: float, exponent: Fraction) -> None:
    """Raise if ``value ** exponent`` is undefined or not finite for a physical context value.

    :param name: the context variable's name, for the message.
    :param value: its value.
    :param exponent: the power about to be taken.
    :raises ValueError: for NaN or infinite values, or non-positive values raised to a negative
        or fractional power.
    """
    if exponent == 0:
        return
    if not math.isfinite(value):
        raise ValueError(f"context value {name}={value!r} is not finite")
    if value <= 0 and (exponent < 0 or exponent.denominator != 1):
        raise ValueError(
            f"context value {name}={value!r} must be positive: it is raised to the power "
            f"{exponent} in a Π-group"
        )


def _power(value: float, exponent: Fraction, name: str) -> float:
    value = float(value)
    check_context_value(name, value, exponent)
    if exponent.denominator == 1:
        return float(value ** int(exponent))
    return float(value ** float(exponent))


# --------------------------------------------------------------------------- exact algebra


def _rref(rows: list[list[Fraction]]) -> tuple[list[list[Fraction]], list[int]]:
    """Reduced row echelon form over the rationals; returns (matrix, pivot columns)."""
    mat = [row[:] for row in rows]
    n_rows = len(mat)
    n_cols = len(mat[0]) if mat else 0
    pivots: list[int] = []
    r = 0
    for c in range(n_cols):
        pivot = next((i for i in range(r, n_rows) if mat[i][c] != 0), None)
        if pivot is None:
            continue
        mat[r], mat[pivot] = mat[pivot], mat[r]
        lead = mat[r][c]
        mat[r] = [v / lead for v in mat[r]]
        for i in range(n_rows):
            if i != r and mat[i][c] != 0:
                factor = mat[i][c]
                mat[i] = [a - factor * b for a, b in zip(mat[i], mat[r], strict=True)]
        pivots.append(c)
        r += 1
        if r == n_rows:
            break
    return mat, pivots


def _columns(dims: Sequence[Dimension], bases: Sequence[str]) -> list[list[Fraction]]:
    """Dimension matrix with one row per base dimension and one column per dimension."""
    return [[d[b] for d in dims] for b in bases]


def _rank(dims: Sequence[Dimension], bases: Sequence[str]) -> int:
    if not dims:
        return 0
    return len(_rref(_columns(dims, bases))[1])


def _solve(
    basis_dims: Sequence[Dimension], target: Dimension, bases: Sequence[str]
) -> list[Fraction] | None:
    """Exponents e with prod(basis^e) having dimension ``target``; None if there are none."""
    if not basis_dims:
        return [] if target.is_dimensionless else None
    aug = [[*row, target[b]] for row, b in zip(_columns(basis_dims, bases), bases, strict=True)]
    mat, pivots = _rref(aug)
    p = len(basis_dims)
    if p in pivots:
        return None
    solution = [Fraction(0)] * p
    for row_index, col in enumerate(pivots):
        solution[col] = mat[row_index][p]
    return solution


# --------------------------------------------------------------------------- the basis


@dataclass(frozen=True)
class PiBasis:
    """The result of :func:`buckingham`.

    :param variables: dimension of each variable made dimensionless.
    :param context: dimension of each context variable.
    :param repeating: the independent context variables used as the basis.
    :param groups: the Π-group of each variable, by name.
    :param context_groups: the dimensionless groups of the context alone (one per non-repeating
        context variable).
    """

    variables: Mapping[str, Dimension]
    context: Mapping[str, Dimension]
    repeating: tuple[str, ...]
    groups: Mapping[str, PiGroup]
    context_groups: list[PiGroup] = field(default_factory=list)

    def scale(self, name: str, context: Mapping[str, float]) -> float:
        """Factor ``k`` with ``name_pi = name * k`` at the given context values.

        :param name: a variable name.
        :param context: context values by name.
        """
        if name not in self.groups:
            raise KeyError(f"no Π-group for {name!r}; variables are {list(self.groups)}")
        return self.groups[name].scale(context)

    def __str__(self) -> str:
        lines = [f"repeating set: {', '.join(self.repeating) or '(none)'}"]
        lines += [f"  Π({name}) = {group}" for name, group in self.groups.items()]
        lines += [f"  context group: {group}" for group in self.context_groups]
        return "\n".join(lines)


def _parse_all(kind: str, units: Mapping[str, Any]) -> dict[str, Dimension]:
    if not isinstance(units, Mapping):
        raise BuckinghamError(f"{kind} must be a mapping from names to units, got {units!r}")
    parsed = {}
    for name, unit in units.items():
        if not isinstance(name, str) or not name:
            raise BuckinghamError(f"{kind} names must be non-empty strings, got {name!r}")
        try:
            parsed[name] = check_unit(unit)
        except ValueError as exc:
            raise BuckinghamError(f"{kind} {name!r}: {exc}") from exc
    return parsed


def _dependency_message(rep: Sequence[str], dims: Mapping[str, Dimension], bases: list[str]) -> str:
    for i, name in enumerate(rep):
        others = [r for r in rep[:i]]
        exps = _solve([dims[o] for o in others], dims[name], bases)
        if exps is not None:
            law = " * ".join(
                f"{o}^{_format_exponent(e)}" for o, e in zip(others, exps, strict=True) if e != 0
            )
            return f"{name!r} has the dimension of {law or '1 (it is dimensionless)'}"
    return "its dimensions are linearly dependent"


def buckingham(
    variables: Mapping[str, Any],
    context: Mapping[str, Any],
    repeating: Sequence[str] | None = None,
) -> PiBasis:
    """Π-groups that make each variable dimensionless with powers of the context.

    :param variables: variable names to units (strings pint parses, or :class:`Dimension`).
    :param context: context variable names to units, in declaration order.
    :param repeating: names of independent context variables to use as the basis. By default
        the first independent ones in declaration order are picked.
    :return: the groups of every variable and the context's own dimensionless groups.
    :raises BuckinghamError: for unparsable units, a dependent or non-spanning repeating set, or
        a variable whose dimension the context cannot cancel (the message names the variable and
        the missing base dimension).
    """
    var_dims = _parse_all("variable", variables)
    ctx_dims = _parse_all("context variable", context)
    overlap = set(var_dims) & set(ctx_dims)
    if overlap:
        raise BuckinghamError(f"names used both as variable and context: {sorted(overlap)}")
    bases = sorted({b for d in [*var_dims.values(), *ctx_dims.values()] for b in d})
    ctx_names = list(ctx_dims)
    full_rank = _rank([ctx_dims[n] for n in ctx_names], bases)

    if repeating is None:
        rep: list[str] = []
        for name in ctx_names:
            if _rank([ctx_dims[r] for r in [*rep, name]], bases) > len(rep):
                rep.append(name)
    else:
        if isinstance(repeating, str):
            raise BuckinghamError(
                f"repeating must be a sequence of names, got the string {repeating!r}"
            )
        rep = list(repeating)
        unknown = [r for r in rep if r not in ctx_dims]
        if unknown:
            raise BuckinghamError(
                f"repeating variable(s) {unknown} are not in the context {ctx_names}"
            )
        if len(set(rep)) != len(rep):
            raise BuckinghamError(f"repeating set {rep} names a variable twice")
        if _rank([ctx_dims[r] for r in rep], bases) < len(rep):
            raise BuckinghamError(
                f"repeating set {rep} is dependent: {_dependency_message(rep, ctx_dims, bases)}"
            )
        if len(rep) < full_rank:
            missing = [
                n
                for n in ctx_names
                if _solve([ctx_dims[r] for r in rep], ctx_dims[n], bases) is None
            ]
            raise BuckinghamError(
                f"repeating set {rep} spans {len(rep)} of the context's {full_rank} independent "
                f"dimensions: context variable(s) {missing} cannot be made dimensionless with it"
            )
    rep_dims = [ctx_dims[r] for r in rep]
    ctx_bases = {b for d in ctx_dims.values() for b in d}

    def group_for(name: str, dim: Dimension, is_context: bool) -> PiGroup:
        exps = _solve(rep_dims, dim**-1, bases)
        if exps is None:
            absent = sorted(set(dim) - ctx_bases)
            if absent:
                why = f"the context has no variable with base dimension {', '.join(absent)}"
            else:
                spanned = ", ".join(f"{r}: {ctx_dims[r]}" for r in rep) or "none"
                why = f"no product of powers of the repeating variables ({spanned}) has it"
            raise BuckinghamError(
                f"variable {name!r} of dimension {dim} cannot be made dimensionless by the "
                f"context {ctx_names}: {why}"
            )
        exponents = {r: e for r, e in zip(rep, exps, strict=True) if e != 0}
        if is_context:
            exponents = {name: Fraction(1), **exponents}
        return PiGroup(name=name, exponents=exponents, is_context_group=is_context)

    groups = {name: group_for(name, dim, False) for name, dim in var_dims.items()}
    context_groups = [group_for(n, ctx_dims[n], True) for n in ctx_names if n not in rep]
    return PiBasis(
        variables=var_dims,
        context=ctx_dims,
        repeating=tuple(rep),
        groups=groups,
        context_groups=context_groups,
    )

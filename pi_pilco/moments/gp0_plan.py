"""Index plans and constants shared by gp0's forward and backward passes
(:mod:`pi_pilco.moments.gp0_forward`, :mod:`pi_pilco.moments.gp0_backward`).

Gathers and scatters of the small per-output tensors are products with 0/1 matrices made once
per ``(E, D)``, so that each is one op.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import torch

__all__ = ["BLOCK", "LOG_TINY", "Plan", "cat1", "pair_index", "plan"]


@lru_cache(maxsize=32)
def pair_index(E: int, device: torch.device) -> tuple[torch.Tensor, ...]:
    """Index tensors for the ``P = E(E+1)/2`` pairs ``a <= b``, diagonal pairs first.

    :param E: number of outputs.
    :param device: device of the index tensors.
    :return: ``(ia, ib, pair_of, a_of, t_of)``: the pairs (pair ``p < E`` is ``(p, p)``), the
        ``(E, E)`` map from ``(a, b)`` to its pair, and for the ``E + 2P`` quadratic forms
        ``A_a T_k A_a^T`` of gp0's forward pass which ``A`` and which ``T`` they use.
    """
    diag = torch.arange(E, device=device)
    off = torch.triu_indices(E, E, offset=1, device=device)
    ia, ib = torch.cat([diag, off[0]]), torch.cat([diag, off[1]])
    P = ia.numel()
    pair_of = torch.empty(E, E, dtype=torch.long, device=device)
    idx = torch.arange(P, device=device)
    pair_of[ia, ib] = idx
    pair_of[ib, ia] = idx
    a_of = torch.cat([diag, ia, ib])
    t_of = torch.cat([diag, E + idx, E + idx])
    return ia, ib, pair_of, a_of, t_of


@dataclass(frozen=True)
class Plan:
    """Constants of gp0's forward and backward passes for given ``(E, D)``.

    Gathers and scatters of small tensors are products with 0/1 matrices (one op each). The
    ``G = E + 2P`` quadratic forms ``nu^T K_g nu`` are, in this order, those of the means
    (output ``a``, ``T_a``), of the pair rows (``a``, ``T_ab``) and of the pair columns (``b``,
    ``T_ab``); the ``J = G + P`` matrices ``W_j`` are the ``K_g`` and then the pairs' cross
    terms ``C_ab``: ``W_j = [j < G] diag(R_j) + (L_j R_j^T) * T_{t(j)}``, ``L = l_hot iLam``,
    ``R = r_hot iLam``.
    """

    P: int
    pair_of: torch.Tensor  # (E, E) -> pair
    s2_of: torch.Tensor  # (E + P, E): s2 = s2_of @ iLam
    ba_of: torch.Tensor  # (P, E): beta of each pair's first output = ba_of @ beta
    bb_of: torch.Tensor  # (P, E): ... of its second output
    w_t: torch.Tensor  # (J,) which T each W_j uses
    w_t_hot: torch.Tensor  # (E + P, J): scatter back to T
    l_hot: torch.Tensor  # (J, E), signed
    r_hot: torch.Tensor  # (J, E)
    ell_of: torch.Tensor  # (2J + E + P, E) = [l_hot; r_hot; s2_of]
    cst_of: torch.Tensor  # (G, 2E + P): constant term c = cst_of @ [log sf2, half_logdet]
    v_to_pair: torch.Tensor  # (E E, P): dV -> dEff
    eye: torch.Tensor  # (D, D)


@lru_cache(maxsize=32)
def plan(E: int, D: int, dtype: torch.dtype, device: torch.device) -> Plan:
    ia, ib, pair_of, a_of, t_of = pair_index(E, device)
    P = ia.numel()
    G = E + 2 * P

    def hot(index: torch.Tensor, size: int) -> torch.Tensor:
        out = torch.zeros(index.numel(), size, dtype=dtype, device=device)
        out[torch.arange(index.numel(), device=device), index] = 1.0
        return out

    a_hot = hot(a_of, E)
    s2_of = torch.cat([hot(torch.arange(E, device=device), E), hot(ia, E) + hot(ib, E)])
    w_t = torch.cat([t_of, E + torch.arange(P, device=device)])
    l_hot = torch.cat([-a_hot, hot(ia, E)])
    r_hot = torch.cat([a_hot, hot(ib, E)])
    cst_of = torch.cat([a_hot, torch.zeros(G, E + P, dtype=dtype, device=device)], 1)
    cst_of[: E + P, E:] -= torch.eye(E + P, dtype=dtype, device=device)
    return Plan(
        P=P,
        pair_of=pair_of,
        s2_of=s2_of,
        ba_of=hot(ia, E),
        bb_of=hot(ib, E),
        w_t=w_t,
        w_t_hot=hot(w_t, E + P).T.contiguous(),
        l_hot=l_hot,
        r_hot=r_hot,
        ell_of=torch.cat([l_hot, r_hot, s2_of]),
        cst_of=cst_of,
        v_to_pair=hot(pair_of.reshape(-1), P),
        eye=torch.eye(D, dtype=dtype, device=device),
    )


#: exp() is 30-100x slower for arguments below about -708 (subnormal or zero results) and such
#: terms are negligible next to any others, so exponents are floored here.
LOG_TINY = -700.0
#: elements of one block of rows of the (P, n, n) pair matrices: the blocks are made, used and
#: dropped while in cache (2 MiB), the whole (P, n, n) tensor never exists.
BLOCK = 1 << 18


def cat1(parts: list[torch.Tensor]) -> torch.Tensor:
    """``parts`` joined along dimension 1 (no copy for a single part)."""
    return torch.cat(parts, 1) if len(parts) > 1 else parts[0]

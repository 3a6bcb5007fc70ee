"""Moments of PILCO's sine-squashed policy ``u = u_mid + u_max sin(ũ(x))`` at a Gaussian state."""

from __future__ import annotations

import torch

from pi_pilco.moments.propagation import MomentFn
from pi_pilco.moments.sines import sin_moment_match

__all__ = ["squashed_moments"]


def squashed_moments(
    pre_squash: MomentFn,
    u_max: torch.Tensor,
    m: torch.Tensor,
    S: torch.Tensor,
    u_mid: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Moments of ``u = u_mid + u_max sin(ũ(x))`` for ``x ~ N(m, S)``.

    The cross term is chained as in ``conCat.m``: ``Cov[x, u] ~ Cov[x, ũ] S_ũ^{-1} Cov[ũ, u]``,
    i.e. ``S^{-1} Cov[x, u] = C_ũ @ C_sin``.

    :param pre_squash: moments ``(m, S) -> (M, V, S^{-1} Cov[x, ũ])`` of the unsquashed action
        (e.g. :func:`~pi_pilco.moments.gp0.gp_moment_match` of an RBF network).
    :param u_max: action amplitudes, shape ``(F,)``.
    :param m: state mean, shape ``(D,)``.
    :param S: state covariance, shape ``(D, D)``.
    :param u_mid: action offsets (the middle of the action box), shape ``(F,)``, or None (0).
    :return: ``(M_u, S_u, C_xu)`` with shapes ``(F,)``, ``(F, F)``, ``(D, F)``.
    """
    Mt, St, Ct = pre_squash(m, S)
    Mu, Su, Cs = sin_moment_match(u_max, Mt, St)
    return Mu if u_mid is None else u_mid + Mu, Su, Ct @ Cs

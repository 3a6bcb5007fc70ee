"""The batched GPyTorch model behind :class:`~pi_pilco.gp.GPDynamicsModel`: ``E``
independent exact GPs with ARD squared-exponential kernels and zero mean, optionally sparse
(SGPR) through shared inducing points with a fixed relative jitter."""

from __future__ import annotations

import gpytorch
import torch
from gpytorch.kernels import Kernel
from gpytorch.likelihoods import GaussianLikelihood as Likelihood
from linear_operator import to_dense
from torch import Tensor


class InducingKernel(gpytorch.kernels.InducingPointKernel):
    """SGPR kernel whose K_ZZ always carries ``rel_jitter`` × α² on its diagonal.

    GPyTorch adds its (absolute) jitter only after a failed Cholesky, so predictions would jump
    with conditioning and could not be reproduced outside GPyTorch; a fixed jitter can.
    """

    def __init__(self, base: Kernel, inducing: Tensor, lik: Likelihood, rel_jitter: float) -> None:
        super().__init__(base, inducing, lik)
        self.rel_jitter = rel_jitter

    @property
    def _inducing_mat(self) -> Tensor:
        # Not cached (unlike the parent): m x m is cheap and the inverse root is still cached.
        z = self.inducing_points
        kzz = to_dense(self.base_kernel(z, z))
        eye = torch.eye(z.shape[-2], dtype=z.dtype)
        return kzz + self.rel_jitter * self.base_kernel.outputscale[..., None, None] * eye


class BatchGP(gpytorch.models.ExactGP):
    """``E`` independent exact GPs (optionally SGPR via shared inducing points)."""

    def __init__(
        self, x: Tensor, y: Tensor, lik: Likelihood, inducing: Tensor | None, rel_jitter: float
    ) -> None:
        super().__init__(x, y, lik)
        batch = torch.Size([y.shape[0]])
        # ZeroMean: GPyTorch's usual ConstantMean would break the zero-mean moment matching.
        self.mean_module = gpytorch.means.ZeroMean(batch_shape=batch)
        base = gpytorch.kernels.ScaleKernel(
            gpytorch.kernels.RBFKernel(ard_num_dims=x.shape[-1], batch_shape=batch),
            batch_shape=batch,
        )
        self.base_kernel = base
        self.covar_module: Kernel = (
            base if inducing is None else InducingKernel(base, inducing, lik, rel_jitter)
        )

    def forward(self, x: Tensor) -> gpytorch.distributions.MultivariateNormal:
        return gpytorch.distributions.MultivariateNormal(self.mean_module(x), self.covar_module(x))


def linalg_settings() -> gpytorch.settings.max_cholesky_size:
    """Force Cholesky everywhere (GPyTorch uses CG/Lanczos above 800 points by default)."""
    return gpytorch.settings.max_cholesky_size(10**9)

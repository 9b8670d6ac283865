"""Deep evidential regression (Amini et al. 2020; seed paper supp. A.1, Eq. 9-11): pure torch.

Every scalar output ``y`` of a regression planner gets a Normal-Inverse-Gamma (NIG) prior with four
parameters: ``gamma`` (the mean, what the planner drives), ``upsilon > 0`` (the evidence for the
mean, "virtual observations"), ``alpha > 1`` and ``beta > 0`` (the inverse-gamma over the variance)::

    sigma^2 ~ InvGamma(alpha, beta),   mu ~ N(gamma, sigma^2 / upsilon),   y ~ N(mu, sigma^2)

Shapes: any ``(..., D)``; the functions are elementwise over it unless they say otherwise.
Moments (Amini Eq. 5): ``E[mu] = gamma``, ``E[sigma^2] = beta / (alpha - 1)`` (aleatoric),
``Var[mu] = beta / (upsilon (alpha - 1))`` (epistemic). The evidential *uncertainty* used for
failure identification and the fallback layer is the epistemic share of the predictive variance,
``Var[mu] / (Var[mu] + E[sigma^2]) = 1 / (1 + upsilon)``, in (0, 1) and free of the output's units,
so the paper's thresholds 0.1 ... 0.9 (supp. Table 8) apply to it unchanged; more evidence
(larger upsilon) means less uncertainty.
"""

from __future__ import annotations

import math

import torch
from torch.nn import functional as F

from navsafe.errors import NavsafeError

#: the smallest evidence / scale the heads can output (keeps the loss finite)
EPS = 1e-6
#: the regulariser's weight (lambda of Amini Eq. 9; their examples use 1e-2)
DEFAULT_REGULARISER = 0.01


def nig_from_raw(raw: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(..., 4)`` unconstrained head outputs -> ``gamma, upsilon, alpha, beta`` each ``(...)``:
    ``gamma`` as is, ``upsilon = softplus + eps``, ``alpha = softplus + 1 + eps``, ``beta = softplus + eps``."""
    if raw.shape[-1] != 4:
        raise NavsafeError(f"nig_from_raw: expected (..., 4), got {tuple(raw.shape)}")
    gamma = raw[..., 0]
    upsilon = F.softplus(raw[..., 1]) + EPS
    alpha = F.softplus(raw[..., 2]) + 1.0 + EPS
    beta = F.softplus(raw[..., 3]) + EPS
    return gamma, upsilon, alpha, beta


def nig_nll(y: torch.Tensor, gamma: torch.Tensor, upsilon: torch.Tensor, alpha: torch.Tensor,
            beta: torch.Tensor) -> torch.Tensor:
    """Negative log of the NIG marginal likelihood of ``y`` (a Student-t; Amini Eq. 8), elementwise:

    ``0.5 log(pi / upsilon) - alpha log(Omega) + (alpha + 0.5) log(upsilon (y - gamma)^2 + Omega)
    + log Gamma(alpha) - log Gamma(alpha + 0.5)`` with ``Omega = 2 beta (1 + upsilon)``.
    """
    omega = 2.0 * beta * (1.0 + upsilon)
    return (0.5 * torch.log(math.pi / upsilon) - alpha * torch.log(omega)
            + (alpha + 0.5) * torch.log(upsilon * (y - gamma) ** 2 + omega)
            + torch.lgamma(alpha) - torch.lgamma(alpha + 0.5))


def nig_regulariser(y: torch.Tensor, gamma: torch.Tensor, upsilon: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
    """Amini Eq. 9's evidence regulariser, elementwise: ``|y - gamma| (2 upsilon + alpha)`` (errors
    made with much evidence cost more)."""
    return (y - gamma).abs() * (2.0 * upsilon + alpha)


def evidential_loss(y: torch.Tensor, raw: torch.Tensor, coeff: float = DEFAULT_REGULARISER) -> tuple[torch.Tensor, dict[str, float]]:
    """The evidential loss over a batch: the mean over all elements of
    ``nig_nll + coeff * nig_regulariser``. ``y`` ``(..., D)``, ``raw`` ``(..., D, 4)``."""
    gamma, upsilon, alpha, beta = nig_from_raw(raw)
    nll = nig_nll(y, gamma, upsilon, alpha, beta).mean()
    reg = nig_regulariser(y, gamma, upsilon, alpha).mean()
    total = nll + coeff * reg
    return total, {"nll": float(nll.detach()), "regulariser": float(reg.detach()), "total": float(total.detach())}


def sample_nig(gamma: torch.Tensor, upsilon: torch.Tensor, alpha: torch.Tensor, beta: torch.Tensor, n: int,
               generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """``n`` draws of ``(sigma^2, mu)`` from the NIG (supp. Eq. 10): ``sigma^2 = beta / G`` with
    ``G ~ Gamma(alpha, 1)`` (an inverse gamma), then ``mu ~ N(gamma, sigma^2 / upsilon)``.
    Returns two ``(n, ...)`` tensors. No gradient flows through the draws."""
    with torch.no_grad():
        shape = (n, *gamma.shape)
        a = alpha.detach().expand(shape).to(torch.float64)
        g = torch._standard_gamma(a) if generator is None else _gamma_with(a, generator)
        sigma2 = beta.detach().to(torch.float64) / g.clamp_min(1e-300)
        z = torch.randn(shape, generator=generator, dtype=torch.float64, device=gamma.device)
        mu = gamma.detach().to(torch.float64) + z * torch.sqrt(sigma2 / upsilon.detach().to(torch.float64))
    return sigma2.to(gamma.dtype), mu.to(gamma.dtype)


def _gamma_with(alpha: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """Gamma(alpha, 1) draws from a seeded generator (Marsaglia-Tsang, alpha > 1 here; vectorised
    with a fixed number of rounds, the rare rejected draws fall back to the mean)."""
    d = alpha - 1.0 / 3.0
    c = 1.0 / torch.sqrt(9.0 * d)
    out = torch.full_like(alpha, float("nan"))
    for _ in range(8):
        x = torch.randn(alpha.shape, generator=generator, dtype=alpha.dtype, device=alpha.device)
        v = (1.0 + c * x) ** 3
        u = torch.rand(alpha.shape, generator=generator, dtype=alpha.dtype, device=alpha.device)
        ok = (v > 0) & (torch.log(u.clamp_min(1e-300)) < 0.5 * x ** 2 + d - d * v + d * torch.log(v.clamp_min(1e-300)))
        out = torch.where(torch.isnan(out) & ok, d * v, out)
    return torch.where(torch.isnan(out), alpha, out)


def moments(gamma: torch.Tensor, upsilon: torch.Tensor, alpha: torch.Tensor, beta: torch.Tensor) -> dict[str, torch.Tensor]:
    """``E[mu]``, ``E[sigma^2]`` (aleatoric) and ``Var[mu]`` (epistemic), elementwise."""
    aleatoric = beta / (alpha - 1.0)
    return {"mean": gamma, "aleatoric": aleatoric, "epistemic": aleatoric / upsilon}


def evidential_uncertainty(upsilon: torch.Tensor) -> torch.Tensor:
    """``(B,)`` from ``upsilon`` ``(B, D)``: the mean over the D outputs of ``1 / (1 + upsilon)``, the
    epistemic share of the predictive variance (see the module); in (0, 1), decreasing in the evidence."""
    return (1.0 / (1.0 + upsilon)).mean(dim=-1)


def student_t_log_likelihood(y: torch.Tensor, gamma: torch.Tensor, upsilon: torch.Tensor, alpha: torch.Tensor,
                             beta: torch.Tensor) -> torch.Tensor:
    """``-nig_nll``: the log of the NIG's predictive density (a Student-t with ``2 alpha`` degrees of
    freedom, location ``gamma``, scale^2 ``beta (1 + upsilon) / (upsilon alpha)``), elementwise."""
    return -nig_nll(y, gamma, upsilon, alpha, beta)

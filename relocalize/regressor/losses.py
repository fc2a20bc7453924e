"""Training losses on normalised targets t = (x̃, ỹ, cos θ, sin θ) (see heads.py)."""

from __future__ import annotations

import math

import torch
from torch import nn

from relocalize.regressor.heads import wrap


def posenet_terms(out4: torch.Tensor, target4: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean squared L2 error of the position part and of the (cos, sin) part, each a scalar."""
    pos = ((out4[:, :2] - target4[:, :2]) ** 2).sum(dim=1).mean()
    head = ((out4[:, 2:] - target4[:, 2:]) ** 2).sum(dim=1).mean()
    return pos, head


def posenet_loss(out4: torch.Tensor, target4: torch.Tensor, beta: float) -> torch.Tensor:
    """PoseNet's β-weighted L2: ‖x̂ − x‖² + β ‖q̂ − q‖² (q = (cos θ, sin θ))."""
    pos, head = posenet_terms(out4, target4)
    return pos + beta * head


def kendall_loss(out4: torch.Tensor, target4: torch.Tensor, log_variance: torch.Tensor) -> torch.Tensor:
    """Kendall & Cipolla (2017) learned homoscedastic weighting: L_x e^{−s_x} + s_x + L_q e^{−s_q} + s_q.

    Args:
        log_variance: (2,) learnable (s_x, s_q).
    """
    pos, head = posenet_terms(out4, target4)
    s_x, s_q = log_variance[0], log_variance[1]
    return pos * torch.exp(-s_x) + s_x + head * torch.exp(-s_q) + s_q


def pose_residual(out4: torch.Tensor, target4: torch.Tensor) -> torch.Tensor:
    """(B, 3) residual (x̃̂ − x̃, ỹ̂ − ỹ, wrap(θ̂ − θ)) in normalised position units and radians."""
    theta_hat = torch.atan2(out4[:, 3], out4[:, 2])
    theta = torch.atan2(target4[:, 3], target4[:, 2])
    return torch.cat([out4[:, :2] - target4[:, :2], wrap(theta_hat - theta).unsqueeze(1)], dim=1)


def gaussian_nll(residual: torch.Tensor, chol: torch.Tensor) -> torch.Tensor:
    """Mean negative log-likelihood of (B, 3) residuals under N(0, L Lᵀ), L (B, 3, 3) lower triangular."""
    z = torch.linalg.solve_triangular(chol, residual.unsqueeze(-1), upper=False).squeeze(-1)
    logdet = torch.log(torch.diagonal(chol, dim1=1, dim2=2)).sum(dim=1)
    return (0.5 * (z * z).sum(dim=1) + logdet + 1.5 * math.log(2 * math.pi)).mean()


def svgp_negative_elbo(
    mean: torch.Tensor,
    f_cov: torch.Tensor,
    noise: torch.Tensor,
    target4: torch.Tensor,
    kl: torch.Tensor,
    num_train: int,
) -> torch.Tensor:
    """Negative ELBO per training datum of the coregionalized SVGP with Gaussian per-task noise.

    E_q[log N(y | f, diag σ²)] = −½ Σ_t [((y_t − μ_t)² + Var f_t) / σ²_t + log 2πσ²_t], averaged over the
    batch, minus KL / N_train.

    Args:
        mean: (B, T) predictive mean of f; f_cov: (B, T, T) its covariance; noise: (T,) σ².
        kl: the KL of the inducing variables; num_train: training-set size.
    """
    var_f = torch.diagonal(f_cov, dim1=1, dim2=2)
    ell = -0.5 * (((target4 - mean) ** 2 + var_f) / noise + torch.log(2 * math.pi * noise)).sum(dim=1)
    return -ell.mean() + kl / num_train


def mixture_loss(
    logits: torch.Tensor,
    centres: torch.Tensor,
    heading_logits: torch.Tensor,
    target4: torch.Tensor,
    anchors: torch.Tensor,
    radius: torch.Tensor,
    label_smoothing: float = 0.1,
) -> torch.Tensor:
    """The ``mixture`` head's loss: cross-entropy of the nearest anchor + the squared offset error of that
    anchor's place (in anchor radii) + cross-entropy of the heading bin (with label smoothing, so that
    neighbouring bins keep some probability for the refined heading).

    Args:
        logits: (B, K) anchor scores; centres: (B, K, 2) normalised places; heading_logits: (B, H).
        target4: (B, 4) normalised targets (x̃, ỹ, cos θ, sin θ); anchors: (K, 2) normalised.
        radius: () the anchors' offset scale (normalised units).
    """
    xy = target4[:, :2]
    nearest = torch.cdist(xy, anchors).argmin(dim=1)
    place = nn.functional.cross_entropy(logits, nearest)
    picked = centres[torch.arange(xy.shape[0], device=xy.device), nearest]
    offset = (((picked - xy) / radius) ** 2).sum(dim=1).mean()
    h = heading_logits.shape[1]
    theta = torch.atan2(target4[:, 3], target4[:, 2])
    bins = ((theta + math.pi) / (2 * math.pi) * h).floor().long().clamp_(0, h - 1)
    heading = nn.functional.cross_entropy(heading_logits, bins, label_smoothing=label_smoothing)
    return place + offset + heading

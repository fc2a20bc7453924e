"""Losses against independent formulas."""

from __future__ import annotations

import math

import numpy as np
import torch
from scipy import stats

from relocalize.regressor.losses import (
    gaussian_nll,
    kendall_loss,
    pose_residual,
    posenet_loss,
    svgp_negative_elbo,
)


def test_gaussian_nll_matches_scipy() -> None:
    gen = torch.Generator().manual_seed(0)
    A = torch.randn(5, 3, 3, generator=gen, dtype=torch.float64)
    cov = A @ A.transpose(1, 2) + 0.1 * torch.eye(3, dtype=torch.float64)
    L = torch.linalg.cholesky(cov)
    r = torch.randn(5, 3, generator=gen, dtype=torch.float64)
    expected = -np.mean(
        [stats.multivariate_normal(np.zeros(3), cov[i].numpy()).logpdf(r[i].numpy()) for i in range(5)]
    )
    assert abs(float(gaussian_nll(r, L)) - expected) < 1e-9


def test_posenet_and_kendall() -> None:
    out = torch.tensor([[1.0, 2.0, 1.0, 0.0]])
    target = torch.tensor([[0.0, 0.0, 0.0, 1.0]])
    assert float(posenet_loss(out, target, beta=10.0)) == 5.0 + 10.0 * 2.0
    assert float(kendall_loss(out, target, torch.zeros(2))) == 7.0
    s = torch.tensor([math.log(5.0), math.log(2.0)])
    assert abs(float(kendall_loss(out, target, s)) - (1.0 + s[0] + 1.0 + s[1])) < 1e-6


def test_pose_residual_wraps_heading() -> None:
    out = torch.tensor([[0.0, 0.0, math.cos(3.1), math.sin(3.1)]])
    target = torch.tensor([[0.0, 0.0, math.cos(-3.1), math.sin(-3.1)]])
    r = pose_residual(out, target)
    assert abs(float(r[0, 2]) - (6.2 - 2 * math.pi)) < 1e-5


def test_svgp_elbo_reduces_to_gaussian_loglik() -> None:
    mean = torch.tensor([[0.1, -0.2, 0.9, 0.1]], dtype=torch.float64)
    target = torch.tensor([[0.0, 0.0, 1.0, 0.0]], dtype=torch.float64)
    noise = torch.tensor([0.1, 0.2, 0.3, 0.4], dtype=torch.float64)
    zero = torch.zeros(1, 4, 4, dtype=torch.float64)
    loglik = stats.norm(mean[0].numpy(), np.sqrt(noise.numpy())).logpdf(target[0].numpy()).sum()
    got = svgp_negative_elbo(mean, zero, noise, target, torch.tensor(3.0, dtype=torch.float64), num_train=10)
    assert abs(float(got) - (-loglik + 0.3)) < 1e-9
    # Latent variance lowers the ELBO by ½ Σ Var f / σ².
    var = torch.diag(torch.tensor([0.1, 0.1, 0.0, 0.0], dtype=torch.float64)).unsqueeze(0)
    got_var = svgp_negative_elbo(mean, var, noise, target, torch.tensor(3.0, dtype=torch.float64), 10)
    assert abs(float(got_var - got) - 0.5 * (0.1 / 0.1 + 0.1 / 0.2)) < 1e-9

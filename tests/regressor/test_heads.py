"""The heads' maths: Jacobian to θ, circular sample statistics, the coregionalization prior, MC modes."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from relocalize.errors import ModelError
from relocalize.regressor.backbones import build_backbone
from relocalize.regressor.config import ModelConfig, RegressorConfig
from relocalize.regressor.heads import (
    CoregionalizedSVGP,
    PoseRegressor,
    output_jacobian,
    outputs_to_pose,
    sample_distribution,
)

from .conftest import tiny_config


def test_output_jacobian_matches_finite_differences() -> None:
    torch.manual_seed(0)
    out = torch.randn(5, 4, dtype=torch.float64)
    pos_mean, scale = torch.tensor([3.0, -2.0], dtype=torch.float64), torch.tensor(7.5, dtype=torch.float64)
    J = output_jacobian(out, scale)
    eps = 1e-6
    for k in range(4):
        d = torch.zeros(4, dtype=torch.float64)
        d[k] = eps
        num = (outputs_to_pose(out + d, pos_mean, scale) - outputs_to_pose(out - d, pos_mean, scale)) / (
            2 * eps
        )
        torch.testing.assert_close(J[:, :, k], num, atol=1e-6, rtol=1e-6)


def test_sample_distribution_wraps_heading() -> None:
    gen = torch.Generator().manual_seed(1)
    n = 4000
    theta = np.pi + 0.1 * torch.randn(n, 1, generator=gen, dtype=torch.float64)
    theta = torch.atan2(torch.sin(theta), torch.cos(theta))  # samples straddle ±π
    xy = torch.randn(n, 1, 2, generator=gen, dtype=torch.float64) * torch.tensor(
        [2.0, 0.5], dtype=torch.float64
    )
    mean, cov = sample_distribution(torch.cat([xy, theta.unsqueeze(-1)], dim=-1))
    assert abs(abs(float(mean[0, 2])) - np.pi) < 0.01
    np.testing.assert_allclose(np.diag(cov[0].numpy()), [4.0, 0.25, 0.01], rtol=0.1)


def test_coregionalized_prior_is_b_kronecker_rbf() -> None:
    torch.manual_seed(2)
    gp = CoregionalizedSVGP(input_dim=3, num_tasks=4, rank=2, num_inducing=10)
    gp.eval()
    with torch.no_grad():
        gp.W.copy_(torch.tensor([[1.0, 0.0], [0.5, 0.3], [0.0, -0.8], [0.2, 0.2]]))
        mean, cov = gp(torch.randn(6, 3))
    kappa = torch.nn.functional.softplus(gp.raw_kappa)
    B = gp.W @ gp.W.T + torch.diag(kappa)
    # With q(u) (nearly) equal to the prior, the predictive is the prior: zero mean, B · k(x, x) = B.
    torch.testing.assert_close(mean, gp.bias.expand(6, 4), atol=2e-2, rtol=0)  # q(u) mean init ~1e-3
    torch.testing.assert_close(cov, B.expand(6, 4, 4), atol=1e-3, rtol=1e-3)
    assert abs(float(B[0, 1])) > 0.1  # outputs are correlated


def _model(head: str, **model: object) -> PoseRegressor:
    cfg = tiny_config(head)
    cfg = RegressorConfig(
        input=cfg.input, model=ModelConfig(**{**cfg.model.__dict__, **model}), train=cfg.train
    )
    torch.manual_seed(3)
    return PoseRegressor(cfg, num_inducing=8).eval()


def test_mc_dropout_modes_agree_without_dropout_and_spread_with_it() -> None:
    x = torch.randn(3, 3, 16, 64)
    model = _model("mc-dropout", dropout=0.0)
    m_full, c_full = model.distribution(x, "full")
    m_eff, c_eff = model.distribution(x, "efficient")
    torch.testing.assert_close(m_full, m_eff, atol=1e-5, rtol=1e-5)
    assert float(c_full.abs().max()) < 1e-8 and float(c_eff.abs().max()) < 1e-8
    model = _model("mc-dropout", dropout=0.3)
    calls = {"stem": 0}
    model.backbone.stem.register_forward_hook(lambda *_: calls.__setitem__("stem", calls["stem"] + 1))
    _, cov = model.distribution(x, "efficient")
    assert calls["stem"] == 1  # the trunk ran once for all samples
    assert float(torch.linalg.eigvalsh(cov).min()) > 0
    assert not any(m.force for m in model.modules() if hasattr(m, "force"))  # switched back off


def test_heteroscedastic_covariance_is_scaled_cholesky() -> None:
    model = _model("heteroscedastic")
    model.pos_scale.fill_(10.0)
    x = torch.randn(4, 3, 16, 64)
    _, cov = model.distribution(x)
    L = model(x)["chol"]
    S = torch.diag(torch.tensor([10.0, 10.0, 1.0]))
    torch.testing.assert_close(cov, S @ L @ L.transpose(1, 2) @ S)
    assert float(torch.linalg.eigvalsh(cov).min()) > 0


def test_heteroscedastic_warm_up_factor_trains_only_the_covariance_rows() -> None:
    model = _model("heteroscedastic").train()
    out = model(torch.randn(4, 3, 16, 64))
    chol = model.cholesky_on_detached(out["features"])
    torch.testing.assert_close(chol, out["chol"])
    chol.sum().backward()
    assert model.out.weight.grad is not None
    assert float(model.out.weight.grad[:4].abs().max()) == 0.0  # the mean's rows
    assert float(model.out.weight.grad[4:].abs().max()) > 0.0
    assert all(p.grad is None for p in model.backbone.parameters())
    half = model.cholesky_on_detached(out["features"].detach().half())  # an autocast forward's features
    assert half.dtype == torch.float32


def test_mixture_mean_is_the_top_mode_and_covariance_its_spread() -> None:
    model = _model("mixture")  # 16 anchors, 24 heading bins
    model.pos_scale.fill_(10.0)
    model.pos_mean.copy_(torch.tensor([100.0, -50.0]))
    model.anchors.copy_(torch.stack([torch.arange(16.0), torch.zeros(16)], dim=1))
    model.anchor_radius.fill_(0.5)
    k, h = 16, 24
    raw = torch.full((1, 3 * k + h + 2), -30.0)
    raw[0, 3 * k :] = -30.0
    raw[0, 3] = math.log(0.7)  # anchor 3 (0.7) and anchor 9 (0.3): two places
    raw[0, 9] = math.log(0.3)
    raw[0, k : 3 * k] = 0.0  # no offsets
    raw[0, k + 2 * 3] = 0.2  # anchor 3 moved +0.1 along x (radius 0.5)
    bins = model.bin_centres()
    raw[0, 3 * k + 0] = 5.0  # the first bin (−π + half a bin) and its neighbour across ±π
    raw[0, 3 * k + h - 1] = 5.0
    raw[0, -2:] = 0.0  # no von Mises term
    out = model._mixture_outputs(raw)
    mean, cov = model._mixture_distribution(out)
    torch.testing.assert_close(mean[0, :2], torch.tensor([100.0 + 31.0, -50.0]))  # (3.1, 0) × 10 + μ
    assert abs(abs(float(mean[0, 2])) - math.pi) < 1e-4  # the circular mean of the two bins, across ±π
    assert float(bins[0]) < -3.0 and float(bins[-1]) > 3.0
    # spread: 0.3 × (9 − 3.1)² along x (normalised) plus the floor radius²/4, times the scale²
    expected_xx = (0.3 * 5.9**2 + 0.25 * 0.25) * 100.0
    assert float(cov[0, 0, 0]) == pytest.approx(expected_xx, rel=1e-3)
    assert float(cov[0, 1, 1]) == pytest.approx(0.25 * 0.25 * 100.0, rel=1e-3)
    assert float(cov[0, 0, 2]) == 0.0
    assert 0.0 < float(cov[0, 2, 2]) < (2 * math.pi / h) ** 2  # two neighbouring bins: a tight heading


@pytest.mark.parametrize("radius_m, expected_x", [(5.0, 3.1), (0.0, 9.0)])
def test_mixture_place_is_the_neighbourhood_with_the_most_probability(
    radius_m: float, expected_x: float
) -> None:
    # anchor 9 alone holds 0.4; anchors 3 and 4 (moved to 3.2), 2 m apart, hold 0.3 each: the place with
    # the most probability within 5 m is theirs, refined to their weighted mean (3.1); radius 0: anchor 9.
    model = _model("mixture", mixture_mode_radius_m=radius_m)
    model.pos_scale.fill_(10.0)
    model.anchors.copy_(torch.stack([torch.arange(16.0), torch.zeros(16)], dim=1))
    model.anchor_radius.fill_(0.5)
    k, h = 16, 24
    raw = torch.full((1, 3 * k + h + 2), -30.0)
    raw[0, [3, 4, 9]] = torch.log(torch.tensor([0.3, 0.3, 0.4]))
    raw[0, k : 3 * k] = 0.0
    raw[0, k + 2 * 4] = -1.6  # anchor 4 moved −0.8 along x (radius 0.5): to 3.2
    mean, _ = model._mixture_distribution(model._mixture_outputs(raw))
    assert float(mean[0, 0]) == pytest.approx(10.0 * expected_x, abs=1e-4)  # pos_mean 0, scale 10
    assert float(mean[0, 1]) == pytest.approx(0.0, abs=1e-5)


def test_place_anchors_are_seeded_cluster_centres() -> None:
    from relocalize.regressor.train import place_anchors

    rng = np.random.default_rng(0)
    blobs = np.array([[0.0, 0.0], [5.0, 0.0], [0.0, 5.0]])
    xy = np.concatenate([c + 0.1 * rng.standard_normal((200, 2)) for c in blobs])
    a, r = place_anchors(xy, 3, seed=1)
    b, _ = place_anchors(xy, 3, seed=1)
    np.testing.assert_array_equal(a, b)
    assert np.abs(np.sort(a, axis=0) - np.sort(blobs, axis=0)).max() < 0.05
    assert r == pytest.approx(0.1 * np.sqrt(2), rel=0.15)  # RMS distance to the centre of a 2-D blob
    many, _ = place_anchors(xy[:5], 8, seed=0)  # fewer points than anchors: all kept, the rest repeated
    assert many.shape == (8, 2)


def test_calibration_scales_blocks() -> None:
    model = _model("fixed")
    model.calibration.copy_(torch.tensor([4.0, 9.0]))
    cov = torch.ones(1, 3, 3)
    out = model.calibrate_covariance(cov)[0]
    torch.testing.assert_close(out, torch.tensor([[4.0, 4.0, 6.0], [4.0, 4.0, 6.0], [6.0, 6.0, 9.0]]))


def test_torchvision_backbone_needs_torchvision() -> None:
    try:
        import torchvision  # noqa: F401
    except Exception:
        with pytest.raises(ModelError, match="torchvision"):
            build_backbone(ModelConfig(backbone="resnet18"))
    else:
        pytest.skip("torchvision is installed here; covered by the vision tests")
    with pytest.raises(ModelError, match="pretrained"):
        build_backbone(ModelConfig(backbone="small", pretrained_weights="w.pth"))

"""Ensembles: the combined distribution against hand computations, checkpoints and the CLI's refusals."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from relocalize.errors import ModelError
from relocalize.regressor.checkpoint import load_model, load_predictor
from relocalize.regressor.datasets import PoseImageSet
from relocalize.regressor.ensemble import EnsembleRegressor
from relocalize.regressor.ensemble_build import build_ensemble
from relocalize.regressor.heads import PoseRegressor
from relocalize.regressor.predict import predict_resized
from relocalize.regressor.preprocess import load_resized
from relocalize.regressor.train import train_model

from .conftest import make_set, tiny_config

X = torch.randn(3, 3, 16, 64)


def _member(head: str, seed: int) -> PoseRegressor:
    torch.manual_seed(seed)
    model = PoseRegressor(tiny_config(head), num_inducing=8).eval()
    model.pos_scale.fill_(10.0)
    model.pos_mean.copy_(torch.tensor([100.0, -50.0]))
    return model


def _constant(model: PoseRegressor, raw: torch.Tensor) -> PoseRegressor:
    """The network's output layer made constant: every image gives the raw outputs ``raw``."""
    with torch.no_grad():
        model.out.weight.zero_()
        model.out.bias.copy_(raw)
    return model


def test_gaussian_members_are_moment_matched() -> None:
    a, b = _member("heteroscedastic", 1), _member("heteroscedastic", 2)
    (ma, ca), (mb, cb) = a.distribution(X), b.distribution(X)
    mean, cov = EnsembleRegressor([a, b]).distribution(X)
    for i in range(X.shape[0]):
        xy = 0.5 * (ma[i, :2] + mb[i, :2])
        theta = math.atan2(
            0.5 * (math.sin(ma[i, 2]) + math.sin(mb[i, 2])), 0.5 * (math.cos(ma[i, 2]) + math.cos(mb[i, 2]))
        )
        torch.testing.assert_close(mean[i, :2], xy)
        assert float(mean[i, 2]) == pytest.approx(theta, abs=1e-5)
        spread = torch.zeros(3, 3)
        for m in (ma[i], mb[i]):
            d = m - torch.tensor([*xy.tolist(), theta])
            d[2] = math.atan2(math.sin(d[2]), math.cos(d[2]))
            spread += 0.5 * torch.outer(d, d)
        torch.testing.assert_close(cov[i], 0.5 * (ca[i] + cb[i]) + spread, rtol=1e-4, atol=1e-5)
    one_mean, one_cov = EnsembleRegressor([a]).distribution(X)
    torch.testing.assert_close(one_mean, ma)
    torch.testing.assert_close(one_cov, ca)


def _mixture_raw(probabilities: dict[int, float], k: int = 16, h: int = 24) -> torch.Tensor:
    raw = torch.full((3 * k + h + 2,), -30.0)
    for anchor, p in probabilities.items():
        raw[anchor] = math.log(p)
    raw[k : 3 * k] = 0.0  # no offsets
    raw[3 * k + 5] = 8.0  # one heading bin
    raw[-2:] = 0.0
    return raw


def _mixture_member(probabilities: dict[int, float], seed: int) -> PoseRegressor:
    model = _member("mixture", seed)  # 16 anchors, 24 heading bins
    model.anchors.copy_(torch.stack([torch.arange(16.0), torch.zeros(16)], dim=1))
    model.anchor_radius.fill_(0.05)
    return _constant(model, _mixture_raw(probabilities))


def test_mixture_members_pool_their_anchors() -> None:
    # member A: all on anchor 3; member B: half on anchor 3, half on anchor 12 (90 m away at scale 10)
    a = _mixture_member({3: 1.0}, 1)
    b = _mixture_member({3: 0.5, 12: 0.5}, 2)
    mean, cov = EnsembleRegressor([a, b]).distribution(X)
    torch.testing.assert_close(mean[:, :2], torch.tensor([[130.0, -50.0]] * 3), rtol=0, atol=1e-3)
    floor = 0.25 * (0.05 * 10.0) ** 2
    # the pooled mixture: 0.75 at the mode, 0.25 ninety metres along x
    assert float(cov[0, 0, 0]) == pytest.approx(0.25 * 90.0**2 + floor, rel=1e-4)
    assert float(cov[0, 1, 1]) == pytest.approx(floor, rel=1e-4)
    # two identical members: the ensemble is the member
    torch.testing.assert_close(EnsembleRegressor([b, b]).distribution(X)[1], b.distribution(X)[1])
    torch.testing.assert_close(EnsembleRegressor([a, a]).distribution(X)[0], a.distribution(X)[0])


def test_members_must_match() -> None:
    with pytest.raises(ModelError, match="head"):
        EnsembleRegressor([_member("heteroscedastic", 1), _member("fixed", 1)])
    other = _member("fixed", 2)
    other.image_std.fill_(0.5)
    with pytest.raises(ModelError, match="normalises"):
        EnsembleRegressor([_member("fixed", 1), other])


def test_built_ensemble_round_trips_and_is_calibrated(tmp_path: Path, toy_train: PoseImageSet) -> None:
    torch.set_num_threads(1)
    val = make_set(96, seed=7, name="toy-val-ensemble")
    paths = []
    for seed in (0, 1):
        path = tmp_path / f"m{seed}.pt"
        # with validation frames given, every member normalises by the same training frames
        train_model(toy_train, val, tiny_config("heteroscedastic", epochs=4, seed=seed), path, progress=False)
        paths.append(path)
    out = tmp_path / "ensemble.pt"
    fitted = build_ensemble(paths, val, out, device="cpu")
    scales = (fitted["position"], fitted["heading"])
    assert all(0.0 < s < 1e6 for s in scales)
    model, config = load_predictor(out)
    assert isinstance(model, EnsembleRegressor) and len(model.members) == 2
    assert config.model.head == "heteroscedastic"
    torch.testing.assert_close(model.calibration, torch.tensor(scales, dtype=torch.float32))
    # the loaded ensemble predicts what the members say together
    members = [load_model(p)[0] for p in paths]
    images = load_resized(val.loader, len(val), config.input)
    cpu = torch.device("cpu")
    got = predict_resized(model, images, config.input, device=cpu, calibrated=False)
    want = predict_resized(EnsembleRegressor(members), images, config.input, device=cpu, calibrated=False)
    np.testing.assert_allclose(got[0], want[0], atol=1e-5)
    np.testing.assert_allclose(got[1], want[1], rtol=1e-4, atol=1e-6)
    # the median statistic: the validation median NEES of each part is its chi-square median
    from scipy import stats

    from relocalize.regressor.calibrate import nees_parts, pose_errors

    mean, cov = predict_resized(model, images, config.input, device=cpu, calibrated=True)
    parts = nees_parts(pose_errors(mean, val.pose), cov)
    assert np.median(parts["position"]) == pytest.approx(stats.chi2.ppf(0.5, 2), rel=1e-3)
    with pytest.raises(ModelError, match="ensemble checkpoint"):
        load_model(out)
    with pytest.raises(ModelError, match="already an ensemble"):
        build_ensemble([out], val, tmp_path / "again.pt", device="cpu")


def test_mode_radius_can_be_changed_for_an_evaluation() -> None:
    from relocalize.errors import ConfigError
    from relocalize.regressor.evaluate import set_mode_radius

    # anchors 10 m apart: 3 and 4 hold 0.3 each, 9 holds 0.4
    single = _mixture_member({3: 0.3, 4: 0.3, 9: 0.4}, 1)
    ensemble = EnsembleRegressor([single, _mixture_member({3: 0.3, 4: 0.3, 9: 0.4}, 2)])
    for model in (single, ensemble):
        set_mode_radius(model, 15.0)  # 3 and 4 together outweigh 9
        assert float(model.distribution(X)[0][0, 0]) == pytest.approx(135.0, abs=1e-3)
        set_mode_radius(model, 0.0)  # the single most probable anchor
        assert float(model.distribution(X)[0][0, 0]) == pytest.approx(190.0, abs=1e-3)
    with pytest.raises(ConfigError, match="heteroscedastic"):
        set_mode_radius(_member("heteroscedastic", 1), 5.0)

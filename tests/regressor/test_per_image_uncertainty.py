"""Per-image uncertainty on a toy world whose position noise grows with one input feature.

The images are the tiny world's (conftest ``render``: the blob's column encodes x); the training,
validation and test poses are the true ones plus Gaussian noise of σ = NOISE_M · (0.05 + 0.5 u) metres
per axis, u = x / 20 m ∈ [0, 1]. A head that models the noise ranks the held-out images by their true σ;
every head that claims a per-image covariance gives the images different ones.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest
import torch
from numpy.typing import NDArray
from scipy import stats

from relocalize.regressor.checkpoint import load_model
from relocalize.regressor.datasets import PoseImageSet
from relocalize.regressor.predict import predict_frames
from relocalize.regressor.train import train_model

from .conftest import image_set, random_frames, tiny_config

#: σ of the position noise at u = 1, metres: large beside the tiny network's own error (about 1 m).
NOISE_M = 6.0


def noise_sigma(x: NDArray[np.float64]) -> NDArray[np.float64]:
    """Position noise σ (m, per axis) of a frame at true x (m)."""
    return NOISE_M * (0.05 + 0.5 * x / 20.0)


@dataclass(frozen=True)
class NoisySet:
    data: PoseImageSet  # images of the true poses, poses with the noise
    sigma: NDArray[np.float64]  # (N,) the noise σ of each frame


def noisy_set(n: int, seed: int, name: str) -> NoisySet:
    rng = np.random.default_rng(seed)
    pose, images = random_frames(n, rng)
    sigma = noise_sigma(pose[:, 0])
    noisy = pose.copy()
    noisy[:, :2] += sigma[:, None] * rng.standard_normal((n, 2))
    return NoisySet(image_set(name, images, noisy), sigma)


@pytest.fixture(scope="module")
def noisy_train() -> NoisySet:
    return noisy_set(640, seed=11, name="noisy-train")


@pytest.fixture(scope="module")
def noisy_val() -> NoisySet:
    return noisy_set(96, seed=12, name="noisy-val")


@pytest.fixture(scope="module")
def noisy_test() -> NoisySet:
    return noisy_set(200, seed=13, name="noisy-test")


@dataclass(frozen=True)
class Case:
    """How a head is trained here and what it must show on the held-out frames."""

    head: str
    train: dict[str, object]
    model: dict[str, object]
    min_spearman: float | None  # Spearman(predicted σ, true σ); None: not claimed (reason in CASES)
    min_spread: float  # std / mean of the position covariance's trace over the frames


CASES = {
    # The network regresses its own Cholesky factor by the Gaussian NLL: it learns σ(u) itself. Without
    # dropout's noise on the features the short training ranks the frames as well as it can.
    "heteroscedastic": Case("heteroscedastic", {"epochs": 16}, {"dropout": 0.0}, 0.8, 0.1),
    # Early stopping validates the mean only, so the weights it keeps can be a warm-up epoch's (the mean
    # trained by L2 alone): their covariance must follow the noise too, less closely, as a linear map of
    # features the L2 shaped for the mean, learnt beside a mean still moving.
    "heteroscedastic-warm-up": Case(
        "heteroscedastic", {"epochs": 12, "heteroscedastic_warmup_epochs": 12}, {"dropout": 0.0}, 0.6, 0.1
    ),
    # The place classifier learns the spread of the noisy labels over its 16 anchors, but its spread is
    # quantised by them (anchors ~3.5 m apart, a within-place floor of r²/4), which blurs the low-noise ranks.
    "mixture": Case("mixture", {"epochs": 24}, {}, 0.6, 0.1),
    # The dropout samples spread by the network's own (epistemic) uncertainty, which label noise does not
    # shape: no rank correlation with σ is claimed, only a covariance of each image's own.
    "mc-dropout": Case("mc-dropout", {"epochs": 12}, {}, None, 0.1),
    # The GP's per-image part is its latent variance (epistemic, small beside the learned per-output
    # noise, which is one for all images): no rank correlation is claimed, only that it varies.
    "svgp": Case("svgp", {"epochs": 12}, {}, None, 1e-3),
}


def predicted_position_sigma(case: Case, train: NoisySet, val: NoisySet, test: NoisySet, path: Path,
                             seed: int = 0) -> NDArray[np.float64]:  # fmt: skip
    """Train ``case`` (seeded) and return the held-out frames' calibrated position σ (m per axis)."""
    config = tiny_config(case.head, seed=seed, **case.train)
    config = replace(config, model=replace(config.model, **case.model))  # type: ignore[arg-type]
    train_model(train.data, val.data, config, path, progress=False)
    model, config = load_model(path)
    _, cov = predict_frames(model, test.data.loader, len(test.data), config.input, device=torch.device("cpu"))
    return np.sqrt(np.trace(cov[:, :2, :2], axis1=1, axis2=2) / 2)


@pytest.mark.parametrize("name", list(CASES))
def test_predicted_sigma_varies_with_the_image(
    name: str, noisy_train: NoisySet, noisy_val: NoisySet, noisy_test: NoisySet, tmp_path: Path
) -> None:
    case = CASES[name]
    sigma = predicted_position_sigma(case, noisy_train, noisy_val, noisy_test, tmp_path / "model.pt")
    trace = 2 * sigma**2
    rho = float(stats.spearmanr(sigma, noisy_test.sigma).statistic)
    spread = float(np.std(trace) / np.mean(trace))
    seen = f"{name}: σ {sigma.min():.3g}..{sigma.max():.3g} m, spread {spread:.3g}, Spearman {rho:.3f}"
    assert spread >= case.min_spread, seen
    if case.min_spearman is not None:
        assert rho >= case.min_spearman, seen

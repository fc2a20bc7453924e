"""Tiny in-memory worlds for the regressor tests: images that carry a learnable pose signal."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
import torch
from numpy.typing import NDArray

from relocalize.regressor.config import InputConfig, ModelConfig, RegressorConfig, TrainConfig
from relocalize.regressor.datasets import PoseImageSet

HEIGHT, WIDTH = 16, 64


def render(pose: NDArray[np.float64], rng: np.random.Generator) -> NDArray[np.uint8]:
    """(N, 3) poses in a 20 m × 10 m area → (N, 16, 64, 3) images: a blob whose column encodes x, whose
    row encodes y, and whose red/green intensities encode cos θ / sin θ, plus noise."""
    n = pose.shape[0]
    rows, cols = np.mgrid[0:HEIGHT, 0:WIDTH]
    out = np.empty((n, HEIGHT, WIDTH, 3), dtype=np.uint8)
    for i, (x, y, th) in enumerate(pose):
        c = 4 + (WIDTH - 8) * x / 20.0
        r = 2 + (HEIGHT - 4) * y / 10.0
        blob = np.exp(-((cols - c) ** 2 + (rows - r) ** 2) / (2 * 2.0**2))
        img = np.stack([blob * (0.5 + 0.5 * np.cos(th)), blob * (0.5 + 0.5 * np.sin(th)), blob], axis=-1)
        img = img + 0.05 * rng.standard_normal(img.shape)
        out[i] = np.clip(img * 255, 0, 255).astype(np.uint8)
    return out


def random_frames(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """n random poses in the tiny world (x ∈ [0, 20] m, y ∈ [0, 10] m, any heading) and their images."""
    pose = np.column_stack([rng.uniform(0, 20, n), rng.uniform(0, 10, n), rng.uniform(-np.pi, np.pi, n)])
    return pose, render(pose, rng)


def image_set(name: str, images: np.ndarray, pose: np.ndarray) -> PoseImageSet:
    """A set of the given images and poses at 10 Hz."""
    n = len(pose)
    return PoseImageSet(
        name=name,
        loader=lambda i: images[i],
        pose=pose,
        utime=np.arange(n, dtype=np.int64) * 100_000 + 1_000_000,
    )


def make_set(n: int, seed: int, name: str = "toy") -> PoseImageSet:
    pose, images = random_frames(n, np.random.default_rng(seed))
    return image_set(name, images, pose)


def tiny_config(head: str, **train: object) -> RegressorConfig:
    """A configuration that trains in a few seconds on 2 cores."""
    t = {"epochs": 12, "batch_size": 32, "lr": 3e-3, "device": "cpu", "patience": 20, **train}
    return RegressorConfig(
        # The toy images encode heading in absolute colour, which per-image normalisation would remove.
        input=InputConfig(
            resize_short=HEIGHT, crop_height=HEIGHT, crop_width=WIDTH, per_image_normalisation=False
        ),
        model=ModelConfig(
            head=head,
            width=8,
            feature_dim=64,
            mc_samples=10,
            gp_feature_dim=8,
            gp_min_inducing=8,
            mixture_anchors=16,
            heading_bins=24,
        ),  # type: ignore[arg-type]
        train=TrainConfig(**t),  # type: ignore[arg-type]
    )


@pytest.fixture(scope="session")
def toy_train() -> PoseImageSet:
    return make_set(320, seed=1, name="toy-train")


@pytest.fixture(scope="session")
def toy_val() -> PoseImageSet:
    return make_set(96, seed=2, name="toy-val")


@pytest.fixture(scope="package", autouse=True)
def _repeatable_torch() -> Iterator[None]:
    """Results that must repeat (checkpoint round trips, resumed runs, the trained fixtures) come from
    deterministic kernels on one intra-op thread: another thread count splits the reductions
    differently, and training follows the last-bit differences to other weights (another seed, in
    effect). Set before the package's module fixtures train, restored after its last test."""
    threads, deterministic = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(1)
    torch.use_deterministic_algorithms(True)
    yield
    torch.use_deterministic_algorithms(deterministic)
    torch.set_num_threads(threads)


@pytest.fixture(autouse=True)
def _one_thread() -> Iterator[None]:
    """Tiny tensors: one intra-op thread is fastest (OpenMP synchronisation dominates on shared cores)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)

"""PoseNet preprocessing: resize, crops and normalisation."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from relocalize.errors import ConfigError
from relocalize.regressor.config import InputConfig
from relocalize.regressor.preprocess import (
    channel_stats,
    crop_offsets,
    load_resized,
    photometric_jitter,
    resize_short_side,
    to_network_input,
)


def test_resize_short_side_keeps_the_aspect() -> None:
    img = np.zeros((1232, 1616, 3), np.uint8)
    assert resize_short_side(img, 256).shape == (256, 336, 3)
    assert resize_short_side(np.zeros((64, 256, 3), np.uint8), 64).shape == (64, 256, 3)


def test_load_resized_refuses_a_crop_that_does_not_fit() -> None:
    frames = np.zeros((3, 40, 60, 3), np.uint8)
    with pytest.raises(ConfigError, match="crop"):
        load_resized(lambda i: frames[i], 3, InputConfig(resize_short=40, crop_height=40, crop_width=80))
    out = load_resized(lambda i: frames[i], 3, InputConfig(resize_short=20, crop_height=16, crop_width=16))
    assert out.shape == (3, 20, 30, 3)


def test_crops_and_normalisation() -> None:
    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, (4, 10, 20, 3)).astype(np.uint8)
    mean, std = channel_stats(images)
    mt, st = torch.tensor(mean, dtype=torch.float32), torch.tensor(std, dtype=torch.float32)
    x = to_network_input(torch.from_numpy(images), mt, st, (6, 12))
    assert x.shape == (4, 3, 6, 12)
    expected = (images[:, 2:8, 4:16].astype(np.float64) / 255 - mean) / std
    np.testing.assert_allclose(x.permute(0, 2, 3, 1).numpy(), expected, atol=1e-5)
    offsets = crop_offsets(4, (10, 20), (6, 12), random=True, generator=np.random.default_rng(1))
    assert offsets.min() >= 0 and np.all(offsets <= [4, 8])
    xr = to_network_input(torch.from_numpy(images), mt, st, (6, 12), offsets)
    r, c = offsets[2]
    np.testing.assert_allclose(
        xr[2].permute(1, 2, 0).numpy(), (images[2, r : r + 6, c : c + 12] / 255 - mean) / std, atol=1e-5
    )
    jitter = photometric_jitter(4, 0.2, np.random.default_rng(2), torch.device("cpu"))
    assert jitter is not None and float(jitter[0].min()) >= 0.8 and float(jitter[0].max()) <= 1.2
    assert photometric_jitter(4, 0.0, np.random.default_rng(2), torch.device("cpu")) is None
    # Per-image normalisation removes a global gain and offset of each channel.
    darker = (images.astype(np.float64) * 0.6 + 10).astype(np.uint8)
    a = to_network_input(torch.from_numpy(images), mt, st, (6, 12), per_image=True)
    b = to_network_input(torch.from_numpy(darker), mt, st, (6, 12), per_image=True)
    torch.testing.assert_close(a, b, atol=0.05, rtol=0)
    torch.testing.assert_close(a.mean(dim=(2, 3)), torch.zeros(4, 3), atol=1e-5, rtol=0)

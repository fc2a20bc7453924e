"""PoseNet preprocessing: resize the short side, crop (random in training, centred at test), normalise.

Frames are resized once on load and kept as uint8; cropping and normalisation happen per batch in torch.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import cv2
import numpy as np
import torch
from numpy.typing import NDArray

from relocalize.errors import ConfigError, DataError
from relocalize.regressor.config import InputConfig

logger = logging.getLogger(__name__)


def resize_short_side(image: NDArray[np.uint8], short: int) -> NDArray[np.uint8]:
    """(H, W, 3) uint8 → uint8 image whose shorter side is ``short`` pixels (aspect kept)."""
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise DataError(f"expected an (H, W, 3) uint8 image, got {image.dtype} {image.shape}")
    h, w = image.shape[:2]
    if min(h, w) == short:
        return image
    scale = short / min(h, w)
    size = (max(short, round(w * scale)), max(short, round(h * scale)))
    interp = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
    return np.asarray(cv2.resize(image, size, interpolation=interp), dtype=np.uint8)


def load_resized(
    loader: Callable[[int], NDArray[np.uint8]], n: int, config: InputConfig
) -> NDArray[np.uint8]:
    """Load frames 0..n−1, resize each to the configured short side, stack as (n, H', W', 3) uint8.

    All frames must have the same size after resizing (one camera, one dataset).
    """
    out: NDArray[np.uint8] | None = None
    for i in range(n):
        img = resize_short_side(loader(i), config.resize_short)
        if config.grayscale:
            img = np.repeat(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)[:, :, None], 3, axis=2)
        if out is None:
            h, w = img.shape[:2]
            if h < config.crop_height or w < config.crop_width:
                raise ConfigError(
                    f"input.crop {config.crop_height}×{config.crop_width} does not fit the resized frame "
                    f"{h}×{w} (input.resize_short = {config.resize_short})"
                )
            out = np.empty((n, h, w, 3), dtype=np.uint8)
        if img.shape != out.shape[1:]:
            raise DataError(f"frame {i} resized to {img.shape}, expected {out.shape[1:]} like frame 0")
        out[i] = img
    if out is None:
        raise DataError("no frames to load")
    return out


def channel_stats(images: NDArray[np.uint8]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Per-channel mean and std of (N, H, W, 3) uint8 images, in [0, 1] units, each (3,)."""
    x = images.reshape(-1, 3)
    step = max(1, x.shape[0] // 2_000_000)
    sample = x[::step].astype(np.float64) / 255.0
    return sample.mean(axis=0), np.maximum(sample.std(axis=0), 1e-3)


def crop_offsets(
    n: int,
    size: tuple[int, int],
    crop: tuple[int, int],
    *,
    random: bool,
    generator: np.random.Generator | None,
) -> NDArray[np.int64]:
    """(n, 2) top-left (row, col) crop offsets: uniform when ``random``, else centred."""
    span = np.array([size[0] - crop[0], size[1] - crop[1]], dtype=np.int64)
    if random:
        if generator is None:
            raise DataError("random crops need a generator")
        return (generator.random((n, 2)) * (span + 1)).astype(np.int64).clip(0, span)
    return np.tile(span // 2, (n, 1))


def to_network_input(
    images: torch.Tensor,
    mean: torch.Tensor,
    std: torch.Tensor,
    crop: tuple[int, int],
    offsets: NDArray[np.int64] | None = None,
    photometric: tuple[torch.Tensor, torch.Tensor] | None = None,
    per_image: bool = False,
    local_contrast_px: int = 0,
) -> torch.Tensor:
    """uint8 (B, H, W, 3) frames → float32 (B, 3, h, w) normalised network input.

    Args:
        images: resized frames, uint8, channels last.
        mean, std: (3,) per-channel statistics in [0, 1] units.
        crop: (h, w) output size.
        offsets: (B, 2) top-left crop corners; centred when None.
        photometric: per-image, per-channel (gain, offset), each (B, 3), applied in [0, 1] units before
            normalising.
        per_image: then standardise each image by its own per-channel mean and std.
        local_contrast_px: local contrast normalisation window (0: none), before ``per_image``.
    """
    _, h, w, _ = images.shape
    ch, cw = crop
    if offsets is None:
        r0, c0 = (h - ch) // 2, (w - cw) // 2
        x = images[:, r0 : r0 + ch, c0 : c0 + cw]
    elif np.all(offsets == offsets[0]):
        r0, c0 = int(offsets[0, 0]), int(offsets[0, 1])
        x = images[:, r0 : r0 + ch, c0 : c0 + cw]
    else:
        x = torch.stack([images[i, r : r + ch, c : c + cw] for i, (r, c) in enumerate(offsets.tolist())])
    x = x.permute(0, 3, 1, 2).to(torch.float32).div_(255.0)
    if photometric is not None:
        gain, offset = photometric
        x = (x * gain.view(-1, 3, 1, 1) + offset.view(-1, 3, 1, 1)).clamp_(0.0, 1.0)
    x = (x - mean.view(1, 3, 1, 1)) / std.view(1, 3, 1, 1)
    if local_contrast_px > 0:
        k = local_contrast_px | 1
        pool = torch.nn.functional.avg_pool2d
        mu = pool(x, k, stride=1, padding=k // 2, count_include_pad=False)
        var = pool(x * x, k, stride=1, padding=k // 2, count_include_pad=False) - mu * mu
        x = (x - mu) / torch.sqrt(var.clamp_min(0.0) + 1e-2)
    if per_image:
        m = x.mean(dim=(2, 3), keepdim=True)
        s = x.std(dim=(2, 3), keepdim=True).clamp_min(1e-3)
        x = (x - m) / s
    return x


def photometric_jitter(
    n: int, amount: float, generator: np.random.Generator, device: torch.device, colour: float = 0.0
) -> tuple[torch.Tensor, torch.Tensor] | None:
    """Per-image gain 1 ± amount (times a per-channel 1 ± colour) and offset ± amount/2, each (n, 3);
    None when both amounts are 0."""
    if amount <= 0 and colour <= 0:
        return None
    gain = (1.0 + amount * (2 * generator.random((n, 1)) - 1)) * (
        1.0 + colour * (2 * generator.random((n, 3)) - 1)
    )
    offset = np.repeat(0.5 * amount * (2 * generator.random((n, 1)) - 1), 3, axis=1)
    return (
        torch.as_tensor(gain, dtype=torch.float32, device=device),
        torch.as_tensor(offset, dtype=torch.float32, device=device),
    )

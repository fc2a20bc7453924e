"""Does the synthetic camera carry place information? Nearest-neighbour localisation on raw pixels.

A frame's descriptor is the frame in grey, area-downsampled to 16 × 64, patch-normalised (each 4 × 4
patch to zero mean and unit contrast, as SeqSLAM does) and scaled to unit norm. A test frame is localised
at the pose of the training frame with the most similar descriptor. This is the simplest image-based
localiser there is: if it finds the place, a learned regressor can too; where it fails (featureless
field, look-alike blocks) a regressor is expected to fail as well.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from relocalize.types import Session, interpolate_poses

FloatArray = NDArray[np.float64]

DESCRIPTOR_SHAPE: tuple[int, int] = (16, 64)


def image_descriptors(frames: NDArray[np.uint8], patch: int = 4) -> NDArray[np.float32]:
    """Descriptors of (N, H, W, 3) uint8 frames (H, W multiples of 16, 64); (N, 1024) float32."""
    f = np.asarray(frames, dtype=np.float32).mean(axis=-1)
    n, h, w = f.shape
    dh, dw = DESCRIPTOR_SHAPE
    if h % dh or w % dw:
        raise ValueError(f"frames of {h}×{w} do not downsample to {dh}×{dw}")
    g = f.reshape(n, dh, h // dh, dw, w // dw).mean(axis=(2, 4))
    p = g.reshape(n, dh // patch, patch, dw // patch, patch)
    p = (p - p.mean(axis=(2, 4), keepdims=True)) / (p.std(axis=(2, 4), keepdims=True) + 2.0)
    d = p.reshape(n, -1)
    d = d - d.mean(axis=1, keepdims=True)
    return (d / (np.linalg.norm(d, axis=1, keepdims=True) + 1e-6)).astype(np.float32)


def session_descriptors(
    session: Session, camera: int = 5, chunk: int = 256
) -> tuple[NDArray[np.float32], FloatArray]:
    """Descriptors of all frames of one camera of a session (N, 1024), and the true poses at their times
    (N, 3); frames are loaded ``chunk`` at a time, so a long session never sits in memory whole."""
    if session.groundtruth is None:
        raise ValueError(f"session {session.name} has no ground truth")
    stream = session.images[camera]
    parts = [
        image_descriptors(np.stack([stream.load(i) for i in range(lo, min(lo + chunk, len(stream)))]))
        for lo in range(0, len(stream), chunk)
    ]
    out = (
        np.concatenate(parts)
        if parts
        else np.zeros((0, DESCRIPTOR_SHAPE[0] * DESCRIPTOR_SHAPE[1]), np.float32)
    )
    return out, interpolate_poses(session.groundtruth, stream.utime)


def nearest_neighbour_poses(
    train_descriptors: NDArray[np.float32], train_poses: FloatArray, test_descriptors: NDArray[np.float32]
) -> FloatArray:
    """(M, 3) pose of the most similar training frame for each test descriptor (cosine similarity)."""
    out = np.empty((test_descriptors.shape[0], 3))
    for lo in range(0, test_descriptors.shape[0], 1024):
        sim = test_descriptors[lo : lo + 1024] @ train_descriptors.T
        out[lo : lo + 1024] = train_poses[np.argmax(sim, axis=1)]
    return out

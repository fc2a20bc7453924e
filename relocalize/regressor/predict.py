"""Prediction: frames → mean (x, y, θ) and calibrated world-axes covariance; sessions → Measurements.

Above the checkpoint layer (it loads a trained model or ensemble) and below the workflows that train,
calibrate and combine models (:mod:`relocalize.regressor.train`, :mod:`relocalize.regressor.calibrate_model`,
:mod:`relocalize.regressor.ensemble_build`), which use it.
"""

from __future__ import annotations

import hashlib
import json
import logging
import re
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import torch
from numpy.typing import NDArray

from relocalize.errors import ConfigError, MissingInputError
from relocalize.io.atomic import write_text_atomic
from relocalize.io.csvfiles import read_measurements, write_measurements
from relocalize.progress import progress_bar
from relocalize.regressor.checkpoint import load_predictor, read_config
from relocalize.regressor.config import InputConfig, McMode
from relocalize.regressor.device import select_device, use_amp
from relocalize.regressor.ensemble import Predictor
from relocalize.regressor.heads import MIXTURE_MAX_MODES, MIXTURE_MIN_MODE_WEIGHT
from relocalize.regressor.preprocess import load_resized, to_network_input
from relocalize.types import MAX_MEASUREMENT_MODES, FloatArray, MeasurementModes, Measurements, Session

#: Padded modes of N frames: weight (N, M) (0: no mode), pose (N, M, 3), covariance (N, M, 3, 3).
ModeArrays = tuple[FloatArray, FloatArray, FloatArray]
#: The version of the ``--model`` cache's entries: 2 stores the modes file beside the measurements.
CACHE_FORMAT = 2

logger = logging.getLogger(__name__)


def _network_batches(
    model: Predictor,
    images: NDArray[np.uint8],
    input_config: InputConfig,
    device: torch.device,
    batch_size: int,
) -> Iterator[torch.Tensor]:
    """Frames already resized → the network's normalised, centre-cropped input, ``batch_size`` at a time
    (with progress on stderr under the command line's progress scope, relocalize.progress)."""
    crop = (input_config.crop_height, input_config.crop_width)
    mean_c = model.image_mean.to(device)
    std_c = model.image_std.to(device)
    bar = progress_bar(total=int(images.shape[0]), desc="network", unit="image", leave=False)
    try:
        for start in range(0, images.shape[0], batch_size):
            batch = torch.from_numpy(images[start : start + batch_size]).to(device)
            yield to_network_input(
                batch,
                mean_c,
                std_c,
                crop,
                per_image=input_config.per_image_normalisation,
                local_contrast_px=input_config.local_contrast_px,
            )
            bar.update(int(batch.shape[0]))
    finally:
        bar.close()


def predict_resized(
    model: Predictor,
    images: NDArray[np.uint8],
    input_config: InputConfig,
    *,
    device: torch.device,
    batch_size: int = 128,
    calibrated: bool = True,
    mc_mode: McMode | None = None,
    amp: bool = True,
) -> tuple[FloatArray, FloatArray]:
    """Distribution for frames already resized to the configured short side.

    Args:
        images: (N, H', W', 3) uint8, upright.

    Returns:
        mean (N, 3) world (x, y, θ) and covariance (N, 3, 3) world axes (calibrated unless told not to).
    """
    mean, cov, _ = predict_resized_modes(
        model, images, input_config, device=device, batch_size=batch_size, calibrated=calibrated,
        mc_mode=mc_mode, amp=amp, max_modes=0,
    )  # fmt: skip
    return mean, cov


def _symmetric(cov: FloatArray) -> FloatArray:
    return 0.5 * (cov + np.swapaxes(cov, -1, -2))


def predict_resized_modes(
    model: Predictor,
    images: NDArray[np.uint8],
    input_config: InputConfig,
    *,
    device: torch.device,
    batch_size: int = 128,
    calibrated: bool = True,
    mc_mode: McMode | None = None,
    amp: bool = True,
    max_modes: int = MIXTURE_MAX_MODES,
    min_mode_weight: float = MIXTURE_MIN_MODE_WEIGHT,
) -> tuple[FloatArray, FloatArray, ModeArrays | None]:
    """:func:`predict_resized` and, for a ``mixture`` model or ensemble, its top ``max_modes`` modes
    (:func:`relocalize.regressor.heads.mixture_modes`; their covariances calibrated as the mean's);
    None for a Gaussian head or ``max_modes`` 0."""
    model.eval()
    model.to(device)
    means, covs, modes = [], [], []
    with torch.no_grad():
        for x in _network_batches(model, images, input_config, device, batch_size):
            with torch.autocast(device_type=device.type, enabled=use_amp(device, amp)):
                if max_modes > 0:
                    mean, cov, found = model.distribution_and_modes(
                        x, mc_mode, max_modes=max_modes, min_weight=min_mode_weight
                    )
                else:
                    (mean, cov), found = model.distribution(x, mc_mode), None
            mean, cov = mean.float(), cov.float()
            if calibrated:
                cov = model.calibrate_covariance(cov)
            means.append(mean.cpu().numpy().astype(np.float64))
            covs.append(cov.cpu().numpy().astype(np.float64))
            if found is not None:
                weight, pose, mode_cov = found
                b, m = weight.shape
                if calibrated:
                    mode_cov = model.calibrate_covariance(mode_cov.reshape(b * m, 3, 3)).reshape(b, m, 3, 3)
                modes.append(tuple(t.double().cpu().numpy() for t in (weight, pose, mode_cov)))
    mean_all, cov_all = np.concatenate(means), _symmetric(np.concatenate(covs))
    if not modes:
        return mean_all, cov_all, None
    w, p, c = (np.concatenate([chunk[i] for chunk in modes]) for i in range(3))
    return mean_all, cov_all, (w, p, _symmetric(c))


def modes_table(modes: ModeArrays, name: str = "measurement modes") -> MeasurementModes:
    """Padded modes (weight 0: no mode; the modes of a frame first, most probable first) as the
    :class:`~relocalize.types.MeasurementModes` of the frames' measurements."""
    weight, pose, cov = modes
    row, col = np.nonzero(weight > 0)
    return MeasurementModes(row, col, weight[row, col], pose[row, col], cov[row, col], name=name)


def mixture_parts_resized(
    model: Predictor,
    images: NDArray[np.uint8],
    input_config: InputConfig,
    *,
    device: torch.device,
    batch_size: int = 128,
) -> dict[str, FloatArray]:
    """A ``mixture`` model's (or ensemble's) uncalibrated mixture for frames already resized:
    ``place_logp`` (N, K), ``centres`` (N, K, 2) world metres, ``heading_logp`` (N, H), ``bins`` (H,)
    and ``floor_m2`` (the keys of :meth:`~relocalize.regressor.heads.PoseRegressor.mixture_parts`)."""
    model.eval()
    model.to(device)
    chunks: dict[str, list[FloatArray]] = {"place_logp": [], "centres": [], "heading_logp": []}
    floor = 0.0
    with torch.no_grad():
        for x in _network_batches(model, images, input_config, device, batch_size):
            parts = model.mixture_parts(x)
            for key, values in chunks.items():
                values.append(parts[key].float().cpu().numpy().astype(np.float64))
            floor = float(parts["floor_m2"])
    out = {key: np.concatenate(values) for key, values in chunks.items()}
    out["bins"] = model.bin_centres().cpu().numpy().astype(np.float64)
    out["floor_m2"] = np.asarray(floor)
    return out


def predict_frames(
    model: Predictor,
    loader: Callable[[int], NDArray[np.uint8]],
    n: int,
    input_config: InputConfig,
    *,
    device: torch.device,
    batch_size: int = 128,
    calibrated: bool = True,
    chunk: int = 1024,
) -> tuple[FloatArray, FloatArray]:
    """Like :func:`predict_resized` for a lazy loader of n upright frames, loaded ``chunk`` at a time."""
    mean, cov, _ = predict_frames_modes(
        model, loader, n, input_config, device=device, batch_size=batch_size, calibrated=calibrated,
        chunk=chunk, max_modes=0,
    )  # fmt: skip
    return mean, cov


def predict_frames_modes(
    model: Predictor,
    loader: Callable[[int], NDArray[np.uint8]],
    n: int,
    input_config: InputConfig,
    *,
    device: torch.device,
    batch_size: int = 128,
    calibrated: bool = True,
    chunk: int = 1024,
    max_modes: int = MIXTURE_MAX_MODES,
    min_mode_weight: float = MIXTURE_MIN_MODE_WEIGHT,
) -> tuple[FloatArray, FloatArray, ModeArrays | None]:
    """Like :func:`predict_resized_modes` for a lazy loader of n upright frames, ``chunk`` at a time."""
    parts: list[tuple[FloatArray, FloatArray, ModeArrays | None]] = []
    for start in range(0, n, chunk):
        count = min(chunk, n - start)
        images = load_resized(lambda i, s=start: loader(s + i), count, input_config)  # type: ignore[misc]
        part = predict_resized_modes(
            model, images, input_config, device=device, batch_size=batch_size, calibrated=calibrated,
            max_modes=max_modes, min_mode_weight=min_mode_weight,
        )  # fmt: skip
        parts.append(part)
    if not parts:
        return np.zeros((0, 3)), np.zeros((0, 3, 3)), None
    mean, cov = np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
    found = [p[2] for p in parts if p[2] is not None]
    if len(found) != len(parts):
        return mean, cov, None
    w, p, c = (np.concatenate([f[i] for f in found]) for i in range(3))
    return mean, cov, (w, p, c)


def predict_session(
    session: Session,
    checkpoint_path: str | Path,
    *,
    batch_size: int = 128,
    device: str = "auto",
    camera: int | None = None,
    calibrated: bool = True,
    max_modes: int = MIXTURE_MAX_MODES,
) -> Measurements:
    """Regressor measurements for every frame of one camera of ``session``.

    Args:
        session: an NCLT-layout session (ground truth not needed).
        checkpoint_path: a finished checkpoint of :func:`relocalize.regressor.train.train_model`.
        camera: the camera to use; default the one the model was trained on.
        max_modes: a ``mixture`` model's modes per frame (at most 8; default
            :data:`~relocalize.regressor.heads.MIXTURE_MAX_MODES`, 4: fused by the back end's max-mixture
            factor, which on the trained head's unseen sessions halves the fused error against the
            single Gaussian, docs/results.md; 0: none, the moment-matched Gaussian only).

    Returns:
        Measurements (utime of each frame, pose (x, y, θ) in the session's world frame, covariance in
        world axes, calibrated); a ``mixture`` model's also carry their top modes (``modes``: each
        frame's most probable first, every one after the first of weight ≥ 1 %), a Gaussian head's
        none (each measurement its own single mode).
    """
    dev = select_device(device)
    model, config = load_predictor(checkpoint_path)
    cam = config.input.camera if camera is None else camera
    if cam not in session.images:
        raise MissingInputError(
            f"session {session.name}: no images of camera {cam}; have {sorted(session.images)}"
        )
    stream = session.images[cam]
    if not 0 <= max_modes <= MAX_MEASUREMENT_MODES:
        raise ConfigError(f"max_modes must be 0 … {MAX_MEASUREMENT_MODES}, got {max_modes}")
    mean, cov, modes = predict_frames_modes(
        model, stream.load, len(stream), config.input, device=dev, batch_size=batch_size,
        calibrated=calibrated, max_modes=max_modes,
    )  # fmt: skip
    logger.info("predicted %d frames of session %s camera %d", len(stream), session.name, cam)
    name = f"regressor {config.model.head}"
    table = None if modes is None else modes_table(modes, name=f"{name} modes")
    return Measurements(stream.utime.copy(), mean, cov, name=name, modes=table)


def _file_digest(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def cached_predict_session(
    session: Session,
    checkpoint_path: str | Path,
    *,
    cache_dir: str | Path | None = None,
    batch_size: int = 128,
    device: str = "auto",
    camera: int | None = None,
    max_modes: int = MIXTURE_MAX_MODES,
) -> Measurements:
    """:func:`predict_session`, cached: the measurements of one (checkpoint, session, camera) are written
    once to ``cache_dir`` (default ``<checkpoint>.cache/``) and read back by later calls.

    The cache entry is ``<session>_cam<k>.csv`` (a measurements CSV; a ``mixture`` model's modes in
    ``<session>_cam<k>.modes.csv`` beside it) with a ``.json`` key: the entry format
    (:data:`CACHE_FORMAT`), the checkpoint's SHA-256, the session, camera and frame count, a digest of the
    frame times and the modes' settings, and the number of mode rows written. An entry whose key differs
    (the checkpoint retrained, other frames, an entry of a format without modes) or whose modes file does
    not hold those rows is predicted again and replaced.
    """
    ckpt = Path(checkpoint_path)
    if not ckpt.is_file():
        raise MissingInputError(f"{ckpt}: checkpoint not found")
    folder = Path(cache_dir) if cache_dir is not None else ckpt.with_name(ckpt.name + ".cache")
    config = read_config(ckpt)
    if camera is None:
        camera = config.input.camera
    if camera not in session.images:
        raise MissingInputError(
            f"session {session.name}: no images of camera {camera}; have {sorted(session.images)}"
        )
    utime = np.ascontiguousarray(session.images[camera].utime, dtype=np.int64)
    key = {
        "format": CACHE_FORMAT,
        "max_modes": int(max_modes),
        "min_mode_weight": MIXTURE_MIN_MODE_WEIGHT,
        "checkpoint_sha256": _file_digest(ckpt),
        "session": session.name,
        "camera": int(camera),
        "frames": int(utime.size),
        "utime_sha256": hashlib.sha256(utime.tobytes()).hexdigest(),
    }
    stem = re.sub(r"[^A-Za-z0-9._-]", "_", f"{session.name}_cam{camera}")
    entry, meta = folder / f"{stem}.csv", folder / f"{stem}.json"
    if entry.is_file() and meta.is_file():
        try:
            stored = json.loads(meta.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            stored = None
        rows = stored.pop("mode_rows", None) if isinstance(stored, dict) else None
        found = read_measurements(entry).measurements if stored == key else None
        if found is not None and (0 if found.modes is None else len(found.modes)) == rows:
            logger.info("measurements of %s camera %d read from the cache %s", session.name, camera, entry)
            name = f"regressor {config.model.head}"  # as predict_session names them
            modes = found.modes
            if modes is not None:
                modes = MeasurementModes(modes.row, modes.mode, modes.weight, modes.pose,
                                         modes.covariance, name=f"{name} modes")  # fmt: skip
            return Measurements(found.utime, found.pose, found.covariance, name=name, modes=modes)
    measurements = predict_session(
        session, ckpt, batch_size=batch_size, device=device, camera=camera, max_modes=max_modes
    )
    folder.mkdir(parents=True, exist_ok=True)
    write_measurements(entry, measurements)
    rows = 0 if measurements.modes is None else len(measurements.modes)
    write_text_atomic(meta, json.dumps({**key, "mode_rows": rows}, indent=2, sort_keys=True) + "\n")
    logger.info("measurements of %s camera %d cached in %s", session.name, camera, entry)
    return measurements

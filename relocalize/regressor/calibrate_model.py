"""Calibrating a trained model: fit a predictor's covariance calibration on validation frames and store
it in the model (:func:`fit_predictor_calibration`, which training and ensemble building end with), and
refit the calibration of a finished checkpoint (:func:`recalibrate`, ``relocalize calibrate``).

The statistics themselves (scales matching median NEES, a mixture's likelihood temperatures) are
:mod:`relocalize.regressor.calibrate`'s, on arrays; this module runs the model to get those arrays and
writes the result into it and its checkpoint.
"""

from __future__ import annotations

import logging
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from numpy.typing import NDArray

from relocalize.errors import ModelError
from relocalize.regressor.calibrate import (
    fit_calibration,
    fit_mixture_likelihood,
    pose_errors,
    resolve_statistic,
)
from relocalize.regressor.checkpoint import (
    config_to_json,
    load_checkpoint,
    predictor_from_checkpoint,
    save_checkpoint,
    state_copy,
)
from relocalize.regressor.config import InputConfig
from relocalize.regressor.datasets import PoseImageSet
from relocalize.regressor.device import select_device
from relocalize.regressor.ensemble import Predictor
from relocalize.regressor.predict import mixture_parts_resized, predict_resized
from relocalize.regressor.preprocess import load_resized
from relocalize.types import FloatArray

logger = logging.getLogger(__name__)


def fit_predictor_calibration(
    model: Predictor,
    images: NDArray[np.uint8],
    pose: FloatArray,
    input_config: InputConfig,
    statistic: str,
    *,
    device: torch.device,
    batch_size: int = 128,
    where: str = "validation frames",
) -> dict[str, float]:
    """Fit and store ``model``'s calibration on validation frames (already resized) with true ``pose``;
    a ModelError naming ``where`` if a fitted value is not finite.

    ``statistic`` is ``train.calibration`` (``auto`` resolved by
    :func:`~relocalize.regressor.calibrate.resolve_statistic`): ``median`` / ``winsorized`` fit the
    position and heading scales; ``likelihood`` (mixture heads) fits the mixture's temperatures and
    within-place variance and leaves the scales at 1.

    Returns:
        ``position`` and ``heading`` scales, and for ``likelihood`` ``place_temperature``,
        ``heading_temperature`` and ``within_place_factor``.
    """
    statistic = resolve_statistic(statistic, model.head)
    model.calibration.fill_(1.0)
    result: dict[str, float] = {}
    if statistic == "likelihood":
        parts = mixture_parts_resized(model, images, input_config, device=device, batch_size=batch_size)
        t_place, t_heading, factor = fit_mixture_likelihood(
            parts["place_logp"], parts["centres"], parts["heading_logp"], parts["bins"], pose,
            float(parts["floor_m2"]),
        )  # fmt: skip
        model.mixture_calibration.copy_(torch.tensor([t_place, t_heading, factor], dtype=torch.float32))
        result.update(place_temperature=t_place, heading_temperature=t_heading, within_place_factor=factor)
        scales = (1.0, 1.0)
    else:
        if model.head == "mixture":
            model.mixture_calibration.fill_(1.0)
        mean, cov = predict_resized(
            model, images, input_config, device=device, batch_size=batch_size, calibrated=False
        )
        scales = fit_calibration(pose_errors(mean, pose), cov, statistic)
        model.calibration.copy_(torch.as_tensor(scales, dtype=torch.float32))
    result.update(position=scales[0], heading=scales[1])
    if not all(math.isfinite(v) for v in result.values()):
        raise ModelError(f"calibration of {model.head} model on {where} gave {result}")
    return result


def recalibrate(
    checkpoint_path: str | Path,
    val_data: PoseImageSet,
    out_path: str | Path,
    *,
    statistic: str | None = None,
    device: str = "auto",
) -> dict[str, float]:
    """A copy of a finished checkpoint (one model or an ensemble) with its calibration fitted anew on
    ``val_data`` — e.g. on more held-out sessions than training had — the weights unchanged.

    Args:
        statistic: ``train.calibration``'s choices; default the checkpoint's own. The one used is stored
            in the copy's configuration.

    Returns:
        What :func:`fit_predictor_calibration` fitted.
    """
    data = load_checkpoint(checkpoint_path)
    model, config = predictor_from_checkpoint(data, checkpoint_path)
    chosen = resolve_statistic(statistic or config.train.calibration, config.model.head)
    train_cfg = replace(config.train, calibration=chosen)  # type: ignore[arg-type]
    new_config = replace(config, train=train_cfg)
    dev = select_device(device)
    images = load_resized(val_data.loader, len(val_data), config.input)
    fitted = fit_predictor_calibration(
        model, images, val_data.pose, config.input, chosen, device=dev,
        where=f"{checkpoint_path} on {val_data.name}",
    )  # fmt: skip
    payload = {**data, "config_json": config_to_json(new_config)}
    if data.get("members"):
        payload["calibration"] = model.calibration.detach().cpu().clone()
        payload["mixture_calibration"] = model.mixture_calibration.detach().cpu().clone()
    else:
        payload["model_state"] = state_copy(model)
    save_checkpoint(out_path, payload)
    logger.info("%s recalibrated (%s) on %d frames of %s → %s", checkpoint_path, chosen, len(val_data),
                val_data.name, out_path)  # fmt: skip
    return fitted

"""Building an ensemble: trained checkpoints of one head and input → one ensemble checkpoint, with its own
calibration fitted on a validation split (``relocalize ensemble``).

The network that combines the members is :class:`relocalize.regressor.ensemble.EnsembleRegressor`; the
checkpoint layout is :mod:`relocalize.regressor.checkpoint`'s.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from relocalize.errors import ModelError
from relocalize.regressor.calibrate_model import fit_predictor_calibration
from relocalize.regressor.checkpoint import (
    check_compatible,
    ensemble_payload,
    load_checkpoint,
    member_entry,
    save_checkpoint,
    single_model,
)
from relocalize.regressor.config import RegressorConfig
from relocalize.regressor.datasets import PoseImageSet
from relocalize.regressor.device import select_device
from relocalize.regressor.ensemble import EnsembleRegressor
from relocalize.regressor.heads import PoseRegressor
from relocalize.regressor.preprocess import load_resized

logger = logging.getLogger(__name__)


def build_ensemble(
    member_paths: Sequence[str | Path],
    val_data: PoseImageSet,
    out_path: str | Path,
    *,
    statistic: str | None = None,
    device: str = "auto",
) -> dict[str, float]:
    """Combine trained checkpoints into one ensemble checkpoint, calibrated on ``val_data``.

    Args:
        member_paths: finished checkpoints of the same head and input size.
        val_data: frames for the calibration (not used by any member's training).
        statistic: ``median``, ``winsorized``, ``likelihood`` (mixture members) or ``auto``; default the
            first member's ``train.calibration``.

    Returns:
        What :func:`~relocalize.regressor.calibrate_model.fit_predictor_calibration` fitted (``position``
        and ``heading`` scales; a mixture's temperatures).
    """
    if not member_paths:
        raise ModelError("ensemble: no member checkpoints given")
    entries: list[dict[str, Any]] = []
    models: list[PoseRegressor] = []
    configs: list[RegressorConfig] = []
    for path in member_paths:
        data = load_checkpoint(path)
        if data.get("members"):
            raise ModelError(f"{path}: is already an ensemble; give its members instead")
        model, config = single_model(data, path)
        if configs:
            check_compatible(config, configs[0], str(path))
        entries.append(member_entry(data, config))
        models.append(model)
        configs.append(config)
    ensemble = EnsembleRegressor(models)
    dev = select_device(device)
    images = load_resized(val_data.loader, len(val_data), configs[0].input)
    fitted = fit_predictor_calibration(
        ensemble, images, val_data.pose, configs[0].input, statistic or configs[0].train.calibration,
        device=dev, where=f"ensemble on {val_data.name}",
    )  # fmt: skip
    save_checkpoint(out_path, ensemble_payload(ensemble, entries, configs[0]))
    logger.info(
        "ensemble of %d %s models written to %s, calibration %s",
        len(models), configs[0].model.head, out_path, fitted,
    )  # fmt: skip
    return fitted

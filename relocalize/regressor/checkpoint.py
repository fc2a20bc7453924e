"""Checkpoints: plain dicts of tensors, strings and numbers, loadable with ``weights_only=True``.

Layout (``format == "relocalize-regressor"``, ``version == 1``):
    config_json     the resolved :class:`RegressorConfig` as JSON
    num_inducing    inducing points of the GP head (0 for the other heads)
    model_state     the best model so far: weights plus buffers (normalisation, fixed covariance,
                    calibration scales)
    complete        True once training finished and the calibration is stored
    epoch, best_epoch, best_score, bad_epochs, history_json
    last_state, optimizer   the latest weights and optimiser state, for ``--resume``

An ensemble (:class:`~relocalize.regressor.ensemble.EnsembleRegressor`) has the same layout with an empty
``model_state`` and ``num_inducing`` 0, its first member's ``config_json``, and
    members         a list of the members' ``config_json`` / ``num_inducing`` / ``model_state``
    calibration, mixture_calibration   the ensemble's own calibration

This module reads and writes both; it builds the networks (:mod:`relocalize.regressor.heads`,
:mod:`relocalize.regressor.ensemble`) and is imported by prediction and the workflows above it, never the
other way. Writes are atomic (temporary file + rename).
"""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import torch

from relocalize.config import from_dict, to_dict
from relocalize.errors import ConfigError, ModelError
from relocalize.io.atomic import write_bytes_atomic
from relocalize.regressor.config import RegressorConfig
from relocalize.regressor.ensemble import EnsembleRegressor, Predictor
from relocalize.regressor.heads import PoseRegressor

FORMAT = "relocalize-regressor"
VERSION = 1


def config_to_json(config: RegressorConfig) -> str:
    return json.dumps(to_dict(config), sort_keys=True)


def config_from_json(text: str, where: str = "checkpoint") -> RegressorConfig:
    try:
        return from_dict(RegressorConfig, json.loads(text))
    except (ValueError, ConfigError) as e:
        raise ModelError(f"{where}: stored configuration is unusable: {e}") from None


def save_checkpoint(path: str | Path, payload: dict[str, Any]) -> None:
    """Serialise ``payload`` with torch.save and write it atomically to ``path``."""
    buffer = io.BytesIO()
    torch.save({"format": FORMAT, "version": VERSION, **payload}, buffer)
    write_bytes_atomic(path, buffer.getvalue())


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read a checkpoint without unpickling arbitrary objects; ModelError if it is not one of ours."""
    p = Path(path)
    if not p.is_file():
        raise ModelError(f"{p}: checkpoint not found")
    try:
        data = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as e:
        raise ModelError(f"{p}: not a readable checkpoint ({type(e).__name__}: {e})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ModelError(f"{p}: not a relocalize regressor checkpoint")
    if data.get("version") != VERSION:
        raise ModelError(f"{p}: checkpoint version {data.get('version')!r}, this code reads {VERSION}")
    for key in ("config_json", "model_state", "num_inducing"):
        if key not in data:
            raise ModelError(f"{p}: checkpoint lacks {key!r}")
    return data


def read_config(path: str | Path) -> RegressorConfig:
    """The configuration stored in a checkpoint."""
    return config_from_json(load_checkpoint(path)["config_json"], str(path))


def check_compatible(stored: RegressorConfig, wanted: RegressorConfig, where: str) -> None:
    """Refuse a checkpoint made for another head, backbone or input size."""
    checks = [
        ("head", stored.model.head, wanted.model.head),
        ("backbone", stored.model.backbone, wanted.model.backbone),
        (
            "input size",
            (stored.input.crop_height, stored.input.crop_width),
            (wanted.input.crop_height, wanted.input.crop_width),
        ),
        ("resize_short", stored.input.resize_short, wanted.input.resize_short),
    ]
    for what, have, want in checks:
        if have != want:
            raise ModelError(f"{where}: checkpoint was made for {what} {have!r}, not {want!r}")


def state_copy(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    """``model``'s weights and buffers detached and copied to the CPU: what ``model_state`` holds."""
    return {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}


def model_from_checkpoint(
    data: dict[str, Any], *, where: str = "checkpoint", state_key: str = "model_state"
) -> tuple[PoseRegressor, RegressorConfig]:
    """Rebuild the network of a loaded checkpoint (on the CPU, eval mode)."""
    config = config_from_json(data["config_json"], where)
    model = PoseRegressor(config, num_inducing=max(1, int(data["num_inducing"])))
    state = data[state_key]
    if config.model.head == "mixture" and isinstance(state, dict) and "mixture_calibration" not in state:
        # written before the likelihood calibration existed: the network's own mixture
        state = {**state, "mixture_calibration": torch.ones(3)}
    try:
        model.load_state_dict(state)
    except (RuntimeError, KeyError) as e:
        raise ModelError(f"{where}: weights do not fit the stored configuration ({e})") from None
    model.eval()
    return model, config


def member_entry(data: dict[str, Any], config: RegressorConfig) -> dict[str, Any]:
    """One entry of an ensemble's ``members``: a single model's checkpoint ``data`` (with its
    ``config``) reduced to what the ensemble keeps."""
    return {"config_json": config_to_json(config), "num_inducing": int(data["num_inducing"]),
            "model_state": data["model_state"]}  # fmt: skip


def ensemble_payload(
    ensemble: EnsembleRegressor, members: list[dict[str, Any]], config: RegressorConfig
) -> dict[str, Any]:
    """The checkpoint of ``ensemble`` (for :func:`save_checkpoint`): its ``members`` entries
    (:func:`member_entry`), the first member's ``config`` and the ensemble's calibration."""
    return {"config_json": config_to_json(config), "num_inducing": 0, "model_state": {}, "complete": True,
            "members": members, "calibration": ensemble.calibration.detach().cpu().clone(),
            "mixture_calibration": ensemble.mixture_calibration.detach().cpu().clone()}  # fmt: skip


def ensemble_from_checkpoint(data: dict[str, Any], where: str) -> tuple[EnsembleRegressor, RegressorConfig]:
    """Rebuild an ensemble from a loaded checkpoint dict (on the CPU, eval mode)."""
    members, configs = [], []
    for i, member in enumerate(data["members"]):
        if not isinstance(member, dict):
            raise ModelError(f"{where}: ensemble member {i} is not a checkpoint entry")
        model, config = model_from_checkpoint(member, where=f"{where} (member {i})")
        members.append(model)
        configs.append(config)
    ensemble = EnsembleRegressor(members)
    ensemble.calibration.copy_(torch.as_tensor(data["calibration"], dtype=torch.float32))
    if "mixture_calibration" in data:
        ensemble.mixture_calibration.copy_(torch.as_tensor(data["mixture_calibration"], dtype=torch.float32))
    ensemble.eval()
    return ensemble, configs[0]


def load_model(
    path: str | Path, *, expect: RegressorConfig | None = None, require_complete: bool = True
) -> tuple[PoseRegressor, RegressorConfig]:
    """A trained regressor from ``path``; ``expect`` refuses a different head or input size."""
    return single_model(load_checkpoint(path), path, expect=expect, require_complete=require_complete)


def single_model(
    data: dict[str, Any],
    path: str | Path,
    *,
    expect: RegressorConfig | None = None,
    require_complete: bool = True,
) -> tuple[PoseRegressor, RegressorConfig]:
    """The regressor of a checkpoint already read from ``path`` (:func:`load_model`'s checks)."""
    if data.get("members"):
        raise ModelError(
            f"{path}: an ensemble checkpoint (relocalize ensemble); it predicts (predict, "
            "evaluate-regressor, replay --model) but does not train"
        )
    if require_complete and not data.get("complete", False):
        raise ModelError(f"{path}: training did not finish (no calibration stored); resume it first")
    model, config = model_from_checkpoint(data, where=str(path))
    if expect is not None:
        check_compatible(config, expect, str(path))
    return model, config


def load_predictor(
    path: str | Path, *, expect: RegressorConfig | None = None
) -> tuple[Predictor, RegressorConfig]:
    """A trained regressor or ensemble from ``path`` (the configuration of its first member)."""
    return predictor_from_checkpoint(load_checkpoint(path), path, expect=expect)


def predictor_from_checkpoint(
    data: dict[str, Any], path: str | Path, *, expect: RegressorConfig | None = None
) -> tuple[Predictor, RegressorConfig]:
    """The regressor or ensemble of a checkpoint already read from ``path`` (:func:`load_predictor`)."""
    if not data.get("members"):
        return single_model(data, path, expect=expect)
    model, config = ensemble_from_checkpoint(data, str(path))
    if expect is not None:
        check_compatible(config, expect, str(path))
    return model, config

"""Training: seeded, resumable, early-stopped on a validation split, checkpointed each epoch.

:func:`train_model` is the whole chain: load and resize frames → normalisation statistics → network
(GP inducing points from training features) → epochs of Adam (separate learning rates for CNN and GP)
with a checkpoint after each → best weights → fixed covariance (``fixed`` head) and calibration fitted
on the validation split → final checkpoint.
"""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from relocalize.errors import DataError, ModelError
from relocalize.progress import progress_bar
from relocalize.regressor.calibrate import pose_errors, resolve_statistic
from relocalize.regressor.calibrate_model import fit_predictor_calibration
from relocalize.regressor.checkpoint import (
    check_compatible,
    config_from_json,
    config_to_json,
    load_checkpoint,
    model_from_checkpoint,
    save_checkpoint,
    state_copy,
)
from relocalize.regressor.config import RegressorConfig
from relocalize.regressor.datasets import PoseImageSet
from relocalize.regressor.device import select_device, use_amp
from relocalize.regressor.heads import PoseRegressor
from relocalize.regressor.losses import (
    gaussian_nll,
    kendall_loss,
    mixture_loss,
    pose_residual,
    posenet_loss,
    svgp_negative_elbo,
)
from relocalize.regressor.predict import predict_resized
from relocalize.regressor.preprocess import (
    channel_stats,
    crop_offsets,
    load_resized,
    photometric_jitter,
    to_network_input,
)
from relocalize.types import FloatArray

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrainResult:
    """What a training run produced.

    Attributes:
        checkpoint: the final checkpoint file.
        epochs_run: epochs trained in total (including those before a resume).
        best_epoch: 0-based epoch whose weights were kept.
        history: per-epoch training loss, validation median errors (m, deg) and seconds.
        calibration: (position, heading) covariance scales fitted on the validation split.
        mixture_calibration: a ``mixture`` head's likelihood calibration (place temperature, heading
            temperature, within-place variance factor); None for the scale statistics.
        seconds: wall time of this call.
    """

    checkpoint: Path
    epochs_run: int
    best_epoch: int
    history: list[dict[str, float]] = field(default_factory=list)
    calibration: tuple[float, float] = (1.0, 1.0)
    seconds: float = 0.0
    mixture_calibration: tuple[float, float, float] | None = None


@dataclass(frozen=True, eq=False)
class LoadedSplit:
    """Resized frames and poses held in memory: images (N, H', W', 3) uint8, pose (N, 3)."""

    images: NDArray[np.uint8]
    pose: FloatArray


def holdout_split(
    n: int, fraction: float, *, block: int = 25, seed: int = 0
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Split 0..n−1 into (train, held-out) indices by whole blocks of consecutive frames, so neighbouring
    (nearly identical) frames do not straddle the split."""
    blocks = np.arange(n) // block
    nb = int(blocks[-1]) + 1 if n else 0
    k = max(1, round(fraction * nb)) if nb > 1 else 0
    rng = np.random.default_rng(seed)
    held_blocks = rng.choice(nb, size=k, replace=False) if k else np.zeros(0, np.int64)
    held = np.isin(blocks, held_blocks)
    return np.flatnonzero(~held), np.flatnonzero(held)


def load_split(data: PoseImageSet, config: RegressorConfig) -> LoadedSplit:
    """All frames of ``data`` resized to the configured short side."""
    if len(data) == 0:
        raise DataError(f"{data.name}: no frames")
    return LoadedSplit(load_resized(data.loader, len(data), config.input), data.pose.copy())


def num_inducing_points(n_train: int, config: RegressorConfig) -> int:
    m = config.model
    if m.head != "svgp":
        return 0
    wanted = round(m.gp_inducing_fraction * n_train)
    return int(np.clip(wanted, m.gp_min_inducing, min(m.gp_max_inducing, n_train)))


def place_anchors(xy: FloatArray, k: int, seed: int, iterations: int = 20) -> tuple[FloatArray, float]:
    """k-means centres (k, 2) of the training positions ``xy`` (N, 2) and their offset scale: the RMS
    distance of a training position to its nearest centre (at least 1e-3). Seeded; k is capped at N (the
    checkpoint keeps the configured count: surplus centres repeat the last one)."""
    rng = np.random.default_rng(seed)
    n = xy.shape[0]
    m = min(k, n)
    centres = xy[rng.choice(n, size=m, replace=False)].copy()
    for _ in range(iterations):
        label = ((xy[:, None, :] - centres[None]) ** 2).sum(-1).argmin(axis=1)
        for j in range(m):
            members = xy[label == j]
            if members.shape[0]:
                centres[j] = members.mean(axis=0)
    d2 = ((xy[:, None, :] - centres[None]) ** 2).sum(-1).min(axis=1)
    radius = float(max(np.sqrt(d2.mean()), 1e-3))
    if m < k:
        centres = np.concatenate([centres, np.repeat(centres[-1:], k - m, axis=0)])
    return centres, radius


def _init_model(
    train: LoadedSplit, config: RegressorConfig, num_inducing: int, device: torch.device
) -> PoseRegressor:
    model = PoseRegressor(config, num_inducing=max(1, num_inducing))
    mean, std = channel_stats(train.images)
    model.image_mean.copy_(torch.as_tensor(mean, dtype=torch.float32))
    model.image_std.copy_(torch.as_tensor(std, dtype=torch.float32))
    xy = train.pose[:, :2]
    model.pos_mean.copy_(torch.as_tensor(xy.mean(axis=0), dtype=torch.float32))
    model.pos_scale.fill_(float(max(xy.std(axis=0).max(), 1e-3)))
    if config.model.head == "mixture":
        anchors, radius = place_anchors(
            (xy - xy.mean(axis=0)) / float(model.pos_scale), config.model.mixture_anchors, config.train.seed
        )
        model.anchors.copy_(torch.as_tensor(anchors, dtype=torch.float32))
        model.anchor_radius.fill_(radius)
    model.to(device)
    _init_inducing(model, train, config, num_inducing, device)
    return model


def _init_inducing(
    model: PoseRegressor, train: LoadedSplit, config: RegressorConfig, num_inducing: int, device: torch.device
) -> None:
    """GP inducing points = the features of a random ``num_inducing`` training frames (GPoseNet)."""
    if model.gp is None:
        return
    rng = np.random.default_rng(config.train.seed)
    idx = np.sort(rng.choice(train.images.shape[0], size=num_inducing, replace=False))
    crop = (config.input.crop_height, config.input.crop_width)
    model.eval()
    with torch.no_grad():
        x = to_network_input(
            torch.from_numpy(train.images[idx]).to(device),
            model.image_mean,
            model.image_std,
            crop,
            per_image=config.input.per_image_normalisation,
            local_contrast_px=config.input.local_contrast_px,
        )
        z = model.gp_input(model.features(x)).float()
    model.gp.init_inducing(z)


def _optimizer(model: PoseRegressor, config: RegressorConfig) -> torch.optim.Optimizer:
    t = config.train
    gp_params = list(model.gp.parameters()) if model.gp is not None else []
    gp_ids = {id(p) for p in gp_params}
    cnn = [p for p in model.parameters() if id(p) not in gp_ids]
    groups: list[dict[str, Any]] = [{"params": cnn, "lr": t.lr, "weight_decay": t.weight_decay}]
    if gp_params:
        groups.append({"params": gp_params, "lr": t.lr_gp, "weight_decay": 0.0})
    return torch.optim.Adam(groups)


def _loss(
    model: PoseRegressor,
    out: dict[str, torch.Tensor],
    target: torch.Tensor,
    config: RegressorConfig,
    epoch: int,
    num_train: int,
) -> torch.Tensor:
    t = config.train
    if config.model.head == "mixture":
        return mixture_loss(
            out["logits"], out["centres"], out["heading_logits"], target, model.anchors, model.anchor_radius
        )
    out4 = out["out4"].float()
    if t.loss == "kendall":
        base = kendall_loss(out4, target, model.log_task_variance)
    else:
        base = posenet_loss(out4, target, t.beta)
    head = config.model.head
    if head == "heteroscedastic":
        residual = pose_residual(out4, target)
        if epoch < t.heteroscedastic_warmup_epochs:
            # The backbone and the mean learn by L2 alone; the covariance rows of the output layer learn
            # the NLL of the mean's residual on the features, both detached. Left out of the loss, those
            # rows would get weight decay as their only gradient, which Adam's normalised steps shrink to
            # ~0 within a few hundred steps: one covariance for every image, and it is what early
            # stopping (which validates the mean) keeps when a warm-up epoch validates best.
            chol = model.cholesky_on_detached(out["features"]).float()
            return base + gaussian_nll(residual.detach(), chol)
        return gaussian_nll(residual, out["chol"].float()) + t.heteroscedastic_l2_weight * base
    if head == "svgp":
        assert model.gp is not None
        elbo = svgp_negative_elbo(
            out["gp_mean"], out["gp_cov"], model.gp.noise(), target, model.gp.kl(), num_train
        )
        return elbo + t.gp_l2_weight * base
    return base


def _set_learning_rates(optimizer: torch.optim.Optimizer, config: RegressorConfig, epoch: int) -> None:
    """Cosine annealing from the configured rates to 2 % of them at the last epoch."""
    t = config.train
    factor = 1.0
    if t.lr_schedule == "cosine" and t.epochs > 1:
        factor = 0.02 + 0.98 * 0.5 * (1.0 + math.cos(math.pi * epoch / (t.epochs - 1)))
    for group, base in zip(optimizer.param_groups, (t.lr, t.lr_gp), strict=False):
        group["lr"] = base * factor


def _train_epoch(
    model: PoseRegressor,
    data: LoadedSplit,
    optimizer: torch.optim.Optimizer,
    scaler: torch.amp.GradScaler,
    config: RegressorConfig,
    epoch: int,
    device: torch.device,
    progress: bool,
) -> float:
    t = config.train
    rng = np.random.default_rng([t.seed, epoch])
    torch.manual_seed(t.seed * 100_003 + epoch)
    n = data.images.shape[0]
    order = rng.permutation(n)
    crop = (config.input.crop_height, config.input.crop_width)
    size = data.images.shape[1:3]
    amp = use_amp(device, t.amp)
    _set_learning_rates(optimizer, config, epoch)
    model.train()
    total, count = 0.0, 0
    batches = range(0, n, t.batch_size)
    bar = progress_bar(total=len(batches), desc=f"epoch {epoch + 1}/{t.epochs}", unit="batch", leave=False,
                       enabled=progress)  # fmt: skip
    for start in batches:
        bar.update(1)
        idx = np.sort(order[start : start + t.batch_size])
        if idx.size < 2:
            continue
        offsets = crop_offsets(idx.size, (size[0], size[1]), crop, random=True, generator=rng)
        images = torch.from_numpy(data.images[idx]).to(device)
        jitter = photometric_jitter(
            idx.size, config.input.brightness_jitter, rng, device, config.input.colour_jitter
        )
        x = to_network_input(
            images,
            model.image_mean,
            model.image_std,
            crop,
            offsets,
            jitter,
            per_image=config.input.per_image_normalisation,
            local_contrast_px=config.input.local_contrast_px,
        )
        target = model.targets(torch.as_tensor(data.pose[idx], dtype=torch.float32, device=device))
        with torch.autocast(device_type=device.type, enabled=amp):
            out = model(x)
        loss = _loss(model, out, target, config, epoch, n)
        if not torch.isfinite(loss):
            raise ModelError(f"training diverged at epoch {epoch + 1} (loss {float(loss)}); lower train.lr")
        optimizer.zero_grad(set_to_none=True)
        scaler.scale(loss).backward()  # type: ignore[no-untyped-call]
        scaler.step(optimizer)
        scaler.update()
        total += float(loss.detach()) * idx.size
        count += idx.size
        bar.set_postfix_str(f"loss={total / max(count, 1):.4f}")
    bar.close()
    return total / max(count, 1)


def _validate(
    model: PoseRegressor, val: LoadedSplit, config: RegressorConfig, device: torch.device
) -> tuple[float, float, float]:
    """Validation score and median errors (m, deg) of the deterministic mean (dropout off)."""
    mc_mode = config.model.mc_mode
    mean, _ = (
        predict_resized(model, val.images, config.input, device=device, calibrated=False, mc_mode=mc_mode)
        if config.model.head != "mc-dropout"
        else _deterministic(model, val, config, device)
    )
    err = pose_errors(mean, val.pose)
    pos = float(np.median(np.linalg.norm(err[:, :2], axis=1)))
    head = float(np.median(np.abs(err[:, 2])))
    score = pos / float(model.pos_scale) + head
    return score, pos, float(np.degrees(head))


def _deterministic(
    model: PoseRegressor, val: LoadedSplit, config: RegressorConfig, device: torch.device
) -> tuple[FloatArray, FloatArray]:
    """Means with dropout off, as the ``fixed`` head computes them (cheap MC-dropout validation)."""
    head = model.head
    model.head = "fixed"
    try:
        return predict_resized(model, val.images, config.input, device=device, calibrated=False)
    finally:
        model.head = head


def _finish(
    model: PoseRegressor, val: LoadedSplit, config: RegressorConfig, device: torch.device
) -> dict[str, float]:
    """Fixed covariance (``fixed`` head) and calibration from the validation split
    (:func:`~relocalize.regressor.calibrate_model.fit_predictor_calibration`'s result)."""
    if config.model.head == "fixed":
        mean, _ = predict_resized(model, val.images, config.input, device=device, calibrated=False)
        err = pose_errors(mean, val.pose)
        cov = np.cov(err.T) + np.diag([1e-6, 1e-6, 1e-8])
        model.fixed_covariance.copy_(torch.as_tensor(cov, dtype=torch.float32))
    fitted = fit_predictor_calibration(
        model, val.images, val.pose, config.input, config.train.calibration, device=device
    )
    if "place_temperature" in fitted:
        logger.info(
            "mixture calibration: place temperature %.3g, heading temperature %.3g, within-place "
            "variance × %.3g", fitted["place_temperature"], fitted["heading_temperature"],
            fitted["within_place_factor"],
        )  # fmt: skip
    return fitted


def train_model(
    train_data: PoseImageSet,
    val_data: PoseImageSet | None,
    config: RegressorConfig,
    out_path: str | Path,
    *,
    resume: bool = False,
    progress: bool = True,
) -> TrainResult:
    """Train a regressor and write its checkpoint to ``out_path`` (rewritten atomically each epoch).

    Args:
        train_data: training frames with ground-truth poses.
        val_data: validation frames (other sessions); None holds out ``train.holdout_fraction`` of the
            training frames in blocks.
        config: the resolved configuration (saved in the checkpoint).
        resume: continue from ``out_path`` if it exists (it must be for the same head and input size).
    """
    started = time.perf_counter()
    resolve_statistic(config.train.calibration, config.model.head)  # refused now, not after training
    out = Path(out_path)
    t = config.train
    device = select_device(t.device)
    torch.manual_seed(t.seed)
    train = load_split(train_data, config)
    if val_data is None:
        tr_idx, va_idx = holdout_split(len(train_data), t.holdout_fraction, seed=t.seed)
        if va_idx.size < 2:
            raise DataError(
                f"{train_data.name}: too few frames ({len(train_data)}) to hold out a validation split"
            )
        val = LoadedSplit(train.images[va_idx], train.pose[va_idx])
        train = LoadedSplit(train.images[tr_idx], train.pose[tr_idx])
    else:
        val = load_split(val_data, config)
    n_ind = num_inducing_points(train.images.shape[0], config)
    history: list[dict[str, float]] = []
    start_epoch, best_epoch, best_score, bad = 0, -1, float("inf"), 0
    best_state: dict[str, torch.Tensor] | None = None
    model = _init_model(train, config, n_ind, device)
    optimizer = _optimizer(model, config)
    if resume and out.is_file():
        data = load_checkpoint(out)
        stored, _ = model_from_checkpoint(data, where=str(out))
        check_compatible(_config_of(data, out), config, str(out))
        if int(data["num_inducing"]) != n_ind:
            raise ModelError(
                f"{out}: checkpoint has {data['num_inducing']} inducing points, this data needs {n_ind}"
            )
        model.load_state_dict(data.get("last_state", data["model_state"]))
        if "optimizer" in data:
            optimizer.load_state_dict(data["optimizer"])
        best_state = data["model_state"]
        start_epoch = int(data.get("epoch", -1)) + 1
        best_epoch, best_score = int(data.get("best_epoch", -1)), float(data.get("best_score", float("inf")))
        bad = int(data.get("bad_epochs", 0))
        history = json.loads(data.get("history_json", "[]"))
        logger.info("resuming %s at epoch %d", out, start_epoch + 1)
        del stored
    scaler = torch.amp.GradScaler(device.type, enabled=use_amp(device, t.amp))
    for epoch in range(start_epoch, t.epochs):
        if bad >= t.patience:
            break
        t0 = time.perf_counter()
        loss = _train_epoch(model, train, optimizer, scaler, config, epoch, device, progress)
        if epoch == 0 and model.gp is not None:
            # The features of an untrained CNN are nearly constant; re-seat the inducing points on the
            # features after one epoch, when they already separate the training images.
            _init_inducing(model, train, config, n_ind, device)
        score, pos, head = _validate(model, val, config, device)
        if score < best_score:
            best_score, best_epoch, bad, best_state = score, epoch, 0, state_copy(model)
        else:
            bad += 1
        history.append(
            {
                "epoch": epoch,
                "loss": loss,
                "val_median_position_m": pos,
                "val_median_heading_deg": head,
                "seconds": time.perf_counter() - t0,
            }
        )
        logger.info("epoch %d: loss %.4f, validation median %.2f m %.2f°", epoch + 1, loss, pos, head)
        current = state_copy(model)
        save_checkpoint(
            out,
            _payload(
                config,
                n_ind,
                best_state or current,
                current,
                optimizer,
                epoch,
                best_epoch,
                best_score,
                bad,
                history,
                complete=False,
            ),
        )
    last_state = state_copy(model)
    if best_state is None:
        best_state = last_state
    model.load_state_dict(best_state)
    fitted = _finish(model, val, config, device)
    scales = (fitted["position"], fitted["heading"])
    mixture = (
        (fitted["place_temperature"], fitted["heading_temperature"], fitted["within_place_factor"])
        if "place_temperature" in fitted
        else None
    )
    final = state_copy(model)
    save_checkpoint(
        out,
        _payload(
            config,
            n_ind,
            final,
            last_state,
            optimizer,
            len(history) - 1,
            best_epoch,
            best_score,
            bad,
            history,
            complete=True,
        ),
    )
    logger.info("wrote %s (best epoch %d, calibration %.3g / %.3g)", out, best_epoch + 1, *scales)
    return TrainResult(out, len(history), best_epoch, history, scales, time.perf_counter() - started, mixture)


def _config_of(data: dict[str, Any], where: Path) -> RegressorConfig:
    return config_from_json(data["config_json"], str(where))


def _payload(
    config: RegressorConfig,
    n_ind: int,
    best: dict[str, torch.Tensor],
    last: dict[str, torch.Tensor],
    optimizer: torch.optim.Optimizer,
    epoch: int,
    best_epoch: int,
    best_score: float,
    bad: int,
    history: list[dict[str, float]],
    *,
    complete: bool,
) -> dict[str, Any]:
    return {
        "config_json": config_to_json(config),
        "num_inducing": n_ind,
        "model_state": best,
        "last_state": last,
        "optimizer": optimizer.state_dict(),
        "epoch": epoch,
        "best_epoch": best_epoch,
        "best_score": best_score,
        "bad_epochs": bad,
        "history_json": json.dumps(history),
        "complete": complete,
    }


def derive_head(
    checkpoint_path: str | Path,
    head: str,
    val_data: PoseImageSet,
    out_path: str | Path,
    *,
    overrides: dict[str, Any] | None = None,
) -> tuple[float, float]:
    """A new checkpoint with another inference head on the same trained weights, calibrated on ``val_data``.

    ``fixed`` and ``mc-dropout`` are trained identically (PoseNet's L2 with dropout active in training),
    so one training serves both: Bayesian PoseNet is a PoseNet sampled with its dropout kept on.

    Args:
        checkpoint_path: a finished ``fixed`` or ``mc-dropout`` checkpoint.
        head: ``fixed`` or ``mc-dropout``.
        overrides: ``model`` fields to change (e.g. ``{"mc_samples": 40}``).

    Returns:
        The calibration scales (position, heading) fitted on ``val_data``.
    """
    data = load_checkpoint(checkpoint_path)
    source, config = model_from_checkpoint(data, where=str(checkpoint_path))
    pair = {"fixed", "mc-dropout"}
    if config.model.head not in pair or head not in pair:
        raise ModelError(f"{checkpoint_path}: only fixed ↔ mc-dropout share their training, not {head!r}")
    model_cfg = replace(config.model, head=head, **(overrides or {}))  # type: ignore[arg-type]
    new_config = replace(config, model=model_cfg)
    device = select_device(config.train.device)
    model = PoseRegressor(new_config, num_inducing=1)
    model.load_state_dict(source.state_dict())
    model.to(device)
    fitted = _finish(model, load_split(val_data, new_config), new_config, device)
    scales = (fitted["position"], fitted["heading"])
    history = json.loads(data.get("history_json", "[]"))
    save_checkpoint(
        out_path,
        {
            "config_json": config_to_json(new_config),
            "num_inducing": 0,
            "model_state": state_copy(model),
            "epoch": int(data.get("epoch", 0)),
            "best_epoch": int(data.get("best_epoch", 0)),
            "best_score": float(data.get("best_score", float("nan"))),
            "bad_epochs": 0,
            "history_json": json.dumps(history),
            "complete": True,
        },
    )
    return scales

"""Evaluation of a trained regressor on frames with ground truth.

Reports GPoseNet Table 1's form (median and mean position / heading error), NEES/ANEES and χ²-region
coverage before and after calibration, the per-image uncertainty (trace of the position covariance, m²)
with a Gamma fit and each image's percentile in it (Bayesian PoseNet's "Z-score"), the rank correlation
between uncertainty and error, and the time per image of the head's predictive distribution.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from scipy import stats

from relocalize.errors import ConfigError
from relocalize.regressor.calibrate import apply_calibration, consistency, pose_errors
from relocalize.regressor.checkpoint import load_predictor
from relocalize.regressor.config import InputConfig, McMode
from relocalize.regressor.datasets import PoseImageSet
from relocalize.regressor.device import select_device
from relocalize.regressor.ensemble import Predictor
from relocalize.regressor.heads import PoseRegressor
from relocalize.regressor.predict import predict_resized
from relocalize.regressor.preprocess import load_resized
from relocalize.types import FloatArray

logger = logging.getLogger(__name__)


def error_summary(error: FloatArray) -> dict[str, float]:
    """Median and mean position error (m) and absolute heading error (deg) of (N, 3) errors."""
    pos = np.linalg.norm(error[:, :2], axis=1)
    head = np.degrees(np.abs(error[:, 2]))
    return {
        "position_error_median_m": float(np.median(pos)),
        "position_error_mean_m": float(np.mean(pos)),
        "heading_error_median_deg": float(np.median(head)),
        "heading_error_mean_deg": float(np.mean(head)),
    }


def uncertainty_summary(error: FloatArray, covariance: FloatArray) -> dict[str, float]:
    """Uncertainty = trace of the position covariance (m²); Gamma fit (shape k, scale) with its per-image
    percentiles, and Spearman correlations between predicted σ and actual error."""
    trace = np.trace(covariance[:, :2, :2], axis1=1, axis2=2)
    pos_err = np.linalg.norm(error[:, :2], axis=1)
    out: dict[str, float] = {
        "uncertainty_trace_median_m2": float(np.median(trace)),
        "uncertainty_trace_mean_m2": float(np.mean(trace)),
    }
    if np.ptp(trace) > 1e-12 * max(float(np.max(trace)), 1e-30):
        k, _, scale = stats.gamma.fit(trace, floc=0.0)
        percentile = stats.gamma.cdf(trace, k, loc=0.0, scale=scale)
        out.update(
            gamma_shape=float(k),
            gamma_scale=float(scale),
            zscore_percentile_median=float(np.median(percentile)),
            zscore_percentile_p95=float(np.quantile(percentile, 0.95)),
        )
        out["spearman_position_sigma_vs_error"] = float(stats.spearmanr(np.sqrt(trace), pos_err).statistic)
        out["spearman_heading_sigma_vs_error"] = float(
            stats.spearmanr(np.sqrt(covariance[:, 2, 2]), np.abs(error[:, 2])).statistic
        )
    else:
        out["gamma_shape"] = float("nan")
    return out


def time_distribution(
    model: Predictor,
    images: NDArray[np.uint8],
    input_config: InputConfig,
    device: torch.device,
    *,
    batch_size: int = 64,
    mc_mode: McMode | None = None,
    repeats: int = 1,
    clock: Callable[[], float] = time.perf_counter,
) -> float:
    """Seconds per image of the head's predictive distribution on preloaded frames (best of ``repeats``).

    ``clock`` is wall time by default; ``time.process_time`` gives the CPU time this process used, which
    a shared machine's other load does not inflate."""
    predict_resized(
        model,
        images[: min(8, len(images))],
        input_config,
        device=device,
        batch_size=batch_size,
        mc_mode=mc_mode,
    )
    best = float("inf")
    for _ in range(repeats):
        if device.type == "cuda":
            torch.cuda.synchronize()
        t0 = clock()
        predict_resized(model, images, input_config, device=device, batch_size=batch_size, mc_mode=mc_mode)
        if device.type == "cuda":
            torch.cuda.synchronize()
        best = min(best, (clock() - t0) / images.shape[0])
    return best


def set_mode_radius(model: Predictor, radius_m: float) -> None:
    """Use ``radius_m`` as the ``mixture`` head's mode radius (every member of an ensemble)."""
    nets = [m for m in model.modules() if isinstance(m, PoseRegressor)]
    if not nets or nets[0].head != "mixture":
        head = nets[0].head if nets else type(model).__name__
        raise ConfigError(f"the mixture mode radius applies to a mixture model, not a {head!r} one")
    for net in nets:
        net.mode_radius_m = float(radius_m)


def evaluate_model(
    checkpoint_path: str | Path,
    data: PoseImageSet,
    *,
    batch_size: int = 64,
    device: str = "auto",
    timing_frames: int = 256,
    mixture_mode_radius_m: float | None = None,
) -> dict[str, Any]:
    """Errors, consistency before/after calibration, uncertainty statistics and timing on ``data``.

    Args:
        mixture_mode_radius_m: evaluate a ``mixture`` model (or ensemble) with this
            ``model.mixture_mode_radius_m`` instead of its stored one (0: the most probable anchor).

    Returns:
        A JSON-serialisable dict (keys documented in docs/regressor.md).
    """
    dev = select_device(device)
    model, config = load_predictor(checkpoint_path)
    if mixture_mode_radius_m is not None:
        set_mode_radius(model, mixture_mode_radius_m)
    images = load_resized(data.loader, len(data), config.input)
    mean, raw_cov = predict_resized(
        model, images, config.input, device=dev, batch_size=batch_size, calibrated=False
    )
    scales = (float(model.calibration[0]), float(model.calibration[1]))
    cov = apply_calibration(raw_cov, scales)
    err = pose_errors(mean, data.pose)
    # "uncalibrated": the network's own distribution, without the scales or a mixture's temperatures
    raw_err = err
    extra: dict[str, Any] = {}
    if config.model.head == "mixture":
        stored = model.mixture_calibration.clone()
        t_place, t_heading, factor = (float(v) for v in stored)
        extra["mixture_calibration"] = {
            "place_temperature": t_place, "heading_temperature": t_heading, "within_place_factor": factor,
        }  # fmt: skip
        model.mixture_calibration.fill_(1.0)
        try:
            raw_mean, raw_cov = predict_resized(
                model, images, config.input, device=dev, batch_size=batch_size, calibrated=False
            )
        finally:
            model.mixture_calibration.copy_(stored)
        raw_err = pose_errors(raw_mean, data.pose)
    report: dict[str, Any] = {
        "checkpoint": str(checkpoint_path),
        "data": data.name,
        "frames": len(data),
        "head": config.model.head,
        "backbone": config.model.backbone,
        "calibration_scales": {"position": scales[0], "heading": scales[1]},
        **extra,
        **error_summary(err),
        "uncalibrated": consistency(raw_err, raw_cov),
        "calibrated": consistency(err, cov),
        **uncertainty_summary(err, cov),
    }
    timing = images[:timing_frames]
    if config.model.head == "mc-dropout":
        for mode in ("full", "efficient"):
            report[f"seconds_per_image_{mode}"] = time_distribution(
                model, timing, config.input, dev, batch_size=batch_size, mc_mode=mode
            )
    report["seconds_per_image"] = time_distribution(model, timing, config.input, dev, batch_size=batch_size)
    logger.info(
        "evaluated %s on %s: median %.2f m, %.2f°",
        checkpoint_path,
        data.name,
        report["position_error_median_m"],
        report["heading_error_median_deg"],
    )
    return report


def format_report(report: dict[str, Any]) -> str:
    """A few readable lines of an :func:`evaluate_model` report."""
    cal, unc = report["calibrated"], report["uncalibrated"]
    lines = [
        f"{report['head']} / {report['backbone']} on {report['data']} ({report['frames']} frames)",
        f"  position error median {report['position_error_median_m']:.2f} m, "
        f"mean {report['position_error_mean_m']:.2f} m",
        f"  heading error  median {report['heading_error_median_deg']:.2f} deg, "
        f"mean {report['heading_error_mean_deg']:.2f} deg",
        f"  ANEES (3 dof) uncalibrated {unc['pose_nees_mean']:.2f}, calibrated {cal['pose_nees_mean']:.2f} "
        f"(median {cal['pose_nees_median']:.2f}; chi2 median 2.37)",
        f"  coverage 68/95/99 %: {cal['pose_coverage_68']:.2f} / {cal['pose_coverage_95']:.2f} / "
        f"{cal['pose_coverage_99']:.2f}",
        f"  time per image {report['seconds_per_image'] * 1e3:.2f} ms",
    ]
    if "mixture_calibration" in report:
        m, sc = report["mixture_calibration"], report["calibration_scales"]
        lines.insert(
            4,
            f"  calibration: place temperature {m['place_temperature']:.3g}, heading temperature "
            f"{m['heading_temperature']:.3g}, within-place variance x {m['within_place_factor']:.3g}, "
            f"scales {sc['position']:.3g} / {sc['heading']:.3g}",
        )
    if "spearman_position_sigma_vs_error" in report:
        lines.append(
            f"  Spearman(sigma, error) position {report['spearman_position_sigma_vs_error']:.2f}, "
            f"heading {report['spearman_heading_sigma_vs_error']:.2f}"
        )
    return "\n".join(lines)

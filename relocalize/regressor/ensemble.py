"""Ensembles of trained regressors (deep ensembles, Lakshminarayanan et al. 2017): one predictive
distribution from several checkpoints of the same head and input, e.g. trained with different seeds.

Members that agree make a tight distribution; members that disagree — the usual sign of an image unlike
the training images — make a wide one, which a single network's softmax or covariance does not show.

- ``mixture`` members: the ensemble is the mixture of their mixtures (every member's anchors, each
  with its probability / M; the heading bins averaged). Its mean is the place with the most probability
  within ``model.mixture_mode_radius_m`` (:func:`relocalize.regressor.heads.place_mode`), its covariance
  the spread of the whole mixture around it plus the members' mean within-anchor floor, as for one
  mixture head; its top modes are the pooled mixture's (:func:`relocalize.regressor.heads.mixture_modes`).
- the other heads: the members' Gaussians as an equal-weight mixture, moment-matched — mean of the
  means (circular for θ), covariance = mean of the covariances + the spread of the means.

The ensemble has its own calibration, fitted on a validation split like a single model's: scales, or for
``mixture`` members the pooled mixture's temperatures; the members' own are not used. This module is the
network only; :func:`relocalize.regressor.ensemble_build.build_ensemble` builds and calibrates one from
member checkpoints, and :mod:`relocalize.regressor.checkpoint` writes and reads it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

from relocalize.errors import ModelError
from relocalize.regressor.config import McMode
from relocalize.regressor.heads import (
    MIXTURE_MAX_MODES,
    MIXTURE_MIN_MODE_WEIGHT,
    Modes,
    PoseRegressor,
    mixture_gaussian,
    mixture_summary,
    scale_covariance,
    wrap,
)


class EnsembleRegressor(nn.Module):
    """Several :class:`PoseRegressor` of one head and input as one model with the same prediction
    interface (``distribution``, ``calibrate_covariance``, the image normalisation buffers)."""

    image_mean: torch.Tensor
    image_std: torch.Tensor
    calibration: torch.Tensor
    mixture_calibration: torch.Tensor

    def __init__(self, members: Sequence[PoseRegressor]) -> None:
        super().__init__()
        if not members:
            raise ModelError("an ensemble needs at least one member")
        first = members[0]
        for i, m in enumerate(members[1:], start=1):
            if m.head != first.head:
                raise ModelError(f"ensemble member {i} has head {m.head!r}, member 0 {first.head!r}")
            same_mean = torch.allclose(m.image_mean, first.image_mean)
            if not (same_mean and torch.allclose(m.image_std, first.image_std)):
                raise ModelError(
                    f"ensemble member {i} normalises its images differently from member 0: train the members "
                    "on the same training and validation sessions"
                )
            if m.head == "mixture" and m.heading_bins != first.heading_bins:
                raise ModelError(f"ensemble member {i} has {m.heading_bins} heading bins, member 0 "
                                 f"{first.heading_bins}")  # fmt: skip
        self.members = nn.ModuleList(members)
        self.head = first.head
        self.register_buffer("image_mean", first.image_mean.clone())
        self.register_buffer("image_std", first.image_std.clone())
        self.register_buffer("calibration", torch.ones(2))
        self.register_buffer("mixture_calibration", torch.ones(3))

    def _members(self) -> list[PoseRegressor]:
        return [m for m in self.members if isinstance(m, PoseRegressor)]

    @torch.no_grad()
    def distribution(
        self, x: torch.Tensor, mc_mode: McMode | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, 3, h, w) → mean (B, 3) world (x, y, θ) and **uncalibrated** covariance (B, 3, 3)."""
        if self.head == "mixture":
            return self._mixture_distribution(x)
        parts = [m.distribution(x, mc_mode) for m in self._members()]
        means = torch.stack([p[0] for p in parts])  # (M, B, 3)
        covs = torch.stack([p[1] for p in parts])  # (M, B, 3, 3)
        theta = torch.atan2(torch.sin(means[..., 2]).mean(0), torch.cos(means[..., 2]).mean(0))
        mean = torch.cat([means[..., :2].mean(0), theta[:, None]], dim=1)
        d = means - mean[None]
        d[..., 2] = wrap(d[..., 2])
        spread = torch.einsum("mbi,mbj->bij", d, d) / means.shape[0]
        return mean, covs.mean(0) + spread

    @torch.no_grad()
    def distribution_and_modes(
        self,
        x: torch.Tensor,
        mc_mode: McMode | None = None,
        *,
        max_modes: int = MIXTURE_MAX_MODES,
        min_weight: float = MIXTURE_MIN_MODE_WEIGHT,
    ) -> tuple[torch.Tensor, torch.Tensor, Modes | None]:
        """:meth:`distribution` and, for ``mixture`` members, the top modes of the pooled mixture with the
        ensemble's calibration (:func:`~relocalize.regressor.heads.mixture_modes`); None otherwise."""
        if self.head != "mixture":
            mean, cov = self.distribution(x, mc_mode)
            return mean, cov, None
        return mixture_summary(
            self.mixture_parts(x), self.bin_centres(), self._members()[0].mode_radius_m,
            self.mixture_calibration, max_modes=max_modes, min_weight=min_weight,
        )  # fmt: skip

    def mixture_parts(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """``mixture`` members → one mixture (:meth:`PoseRegressor.mixture_parts`' keys): every
        member's places with its probabilities / M, the heading bins' probabilities averaged, the
        members' mean within-place variance; the members' own ``mixture_calibration`` is not used."""
        members = self._members()
        parts = [m.mixture_parts(x) for m in members]
        n = len(members)
        heading_p = torch.stack([torch.softmax(p["heading_logp"], dim=1) for p in parts]).mean(0)
        return {
            "place_logp": torch.cat([p["place_logp"] for p in parts], dim=1) - math.log(n),
            "centres": torch.cat([p["centres"] for p in parts], dim=1),
            "heading_logp": torch.log(heading_p.clamp_min(1e-30)),
            "floor_m2": torch.stack([p["floor_m2"] for p in parts]).mean(),
        }

    def bin_centres(self) -> torch.Tensor:
        """(H,) the ``mixture`` members' heading bins."""
        return self._members()[0].bin_centres()

    def _mixture_distribution(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        parts = self.mixture_parts(x)
        return mixture_gaussian(
            parts["place_logp"], parts["centres"], parts["heading_logp"], self.bin_centres(),
            self._members()[0].mode_radius_m, parts["floor_m2"], self.mixture_calibration,
        )  # fmt: skip

    def calibrate_covariance(self, cov: torch.Tensor) -> torch.Tensor:
        """Apply the ensemble's scales (position block × a, heading × b, cross terms × √(ab))."""
        return scale_covariance(cov, self.calibration)


#: What prediction takes: one network, or an ensemble of them.
Predictor = PoseRegressor | EnsembleRegressor

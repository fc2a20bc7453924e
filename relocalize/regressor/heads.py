"""The pose network (backbone + head) and its five uncertainty heads.

The network regresses the normalised target t = ((x − μₓ)/s, (y − μ_y)/s, cos θ, sin θ): one isotropic
position scale ``s`` (metres), heading as a wrap-safe unit vector. Every head turns its output into a
mean (x, y, θ) and a covariance in **world axes** (x, y, θ order, m² / m·rad / rad²):

- ``fixed``: one covariance for every image, from residuals on a held-out split (PoseNet++);
- ``mc-dropout``: N dropout samples, sample mean (circular for θ) and sample covariance (Bayesian PoseNet);
- ``svgp``: sparse variational GPs on the CNN features with a coregionalization kernel
  B = W Wᵀ + diag(κ) ⊗ RBF (GPoseNet), whose mean function is the CNN's linear regression; the 4-D
  predictive covariance is carried to θ by the Jacobian of θ = atan2(sin, cos);
- ``heteroscedastic``: the network predicts a full 3×3 Cholesky factor (Gaussian NLL);
- ``mixture``: classification over K place anchors (k-means centres of the training positions), each
  with its own regressed offset, and over heading bins (anchor-point relocalization, as in Saha et al.
  2018, and a discrete heading): the mean is the most probable place and heading, the covariance the
  spread of the whole predicted distribution around it. Regressing one mean with L2 averages the modes
  of an ambiguous image (a street seen in one direction or the other, two look-alike places) into a pose
  between them that fits neither; a classifier keeps the modes apart and its spread says how ambiguous
  the image is. Its top modes (:func:`mixture_modes`: a place × a heading cluster, each weighted) go to
  the back end with the Gaussian summary, as the measurements' modes.
"""

from __future__ import annotations

import math
from typing import Any

import gpytorch
import torch
from torch import nn

from relocalize.regressor.backbones import build_backbone, set_mc_dropout
from relocalize.regressor.config import McMode, RegressorConfig

# MC-dropout replicas are processed in chunks of at most this many images, to bound memory.
MC_CHUNK_IMAGES = 640


def wrap(theta: torch.Tensor) -> torch.Tensor:
    """Angles wrapped to (−π, π]."""
    return torch.atan2(torch.sin(theta), torch.cos(theta))


def outputs_to_pose(out: torch.Tensor, pos_mean: torch.Tensor, pos_scale: torch.Tensor) -> torch.Tensor:
    """(..., 4) normalised outputs → (..., 3) world poses (x, y, θ), metres and radians."""
    xy = out[..., :2] * pos_scale + pos_mean
    theta = torch.atan2(out[..., 3], out[..., 2])
    return torch.cat([xy, theta.unsqueeze(-1)], dim=-1)


def output_jacobian(out: torch.Tensor, pos_scale: torch.Tensor) -> torch.Tensor:
    """(B, 4) outputs → (B, 3, 4) Jacobian of (x, y, θ) with respect to the normalised outputs.

    θ = atan2(s, c): ∂θ/∂c = −s/(c² + s²), ∂θ/∂s = c/(c² + s²).
    """
    b = out.shape[0]
    c, s = out[:, 2], out[:, 3]
    r2 = (c * c + s * s).clamp_min(1e-6)
    J = torch.zeros(b, 3, 4, dtype=out.dtype, device=out.device)
    J[:, 0, 0] = pos_scale
    J[:, 1, 1] = pos_scale
    J[:, 2, 2] = -s / r2
    J[:, 2, 3] = c / r2
    return J


def sample_distribution(poses: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(S, B, 3) pose samples → mean (B, 3) (circular mean for θ) and covariance (B, 3, 3)."""
    s = poses.shape[0]
    theta = poses[..., 2]
    mean_theta = torch.atan2(torch.sin(theta).mean(0), torch.cos(theta).mean(0))
    mean_xy = poses[..., :2].mean(0)
    mean = torch.cat([mean_xy, mean_theta.unsqueeze(-1)], dim=-1)
    d = torch.cat([poses[..., :2] - mean_xy, wrap(theta - mean_theta).unsqueeze(-1)], dim=-1)
    cov = torch.einsum("sbi,sbj->bij", d, d) / max(s - 1, 1)
    return mean, cov


def place_mode(p: torch.Tensor, centres: torch.Tensor, radius: float | torch.Tensor) -> torch.Tensor:
    """(B, K) probabilities of (B, K, 2) places → (B, 2) the place whose neighbourhood of ``radius`` (the
    places' unit) holds the most probability, refined to the probability-weighted mean of the places in
    it; ``radius`` ≤ 0: the most probable place."""
    rows = torch.arange(p.shape[0], device=p.device)
    if float(radius) <= 0:
        return centres[rows, p.argmax(dim=1)]
    near = (torch.cdist(centres, centres) <= radius).to(p.dtype)  # (B, K, K)
    top = torch.einsum("bkj,bj->bk", near, p).argmax(dim=1)
    w = p * near[rows, top]
    return (w[:, :, None] * centres).sum(dim=1) / w.sum(dim=1, keepdim=True)


def mixture_covariance(
    p: torch.Tensor,
    centres: torch.Tensor,
    xy: torch.Tensor,
    floor: float | torch.Tensor,
    heading_variance: torch.Tensor,
) -> torch.Tensor:
    """(B, 3, 3) covariance of a place mixture: the position block is the probability-weighted spread of
    the (B, K, 2) places around the predicted place ``xy`` (B, 2) plus ``floor`` per axis (a within-place
    variance), the heading variance (B,) on the diagonal, no position–heading correlation."""
    d = centres - xy[:, None, :]
    cov = torch.zeros(p.shape[0], 3, 3, dtype=p.dtype, device=p.device)
    cov[:, :2, :2] = torch.einsum("bk,bki,bkj->bij", p, d, d) + floor * torch.eye(2, device=p.device)
    cov[:, 2, 2] = heading_variance
    return cov


def heading_moments(heading_logits: torch.Tensor, bins: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, H) scores of the (H,) heading bins → heading (B,) at the most probable bin, refined by the
    circular mean over it and its two neighbours, and the variance (B,) of the whole distribution around
    it (plus the bin's own width²/12)."""
    h = bins.shape[0]
    q = torch.softmax(heading_logits.float(), dim=1)
    top = q.argmax(dim=1)
    near = torch.stack([(top + d) % h for d in (-1, 0, 1)], dim=1)
    w = q.gather(1, near)
    theta = torch.atan2((w * torch.sin(bins[near])).sum(1), (w * torch.cos(bins[near])).sum(1))
    d = wrap(bins[None, :] - theta[:, None])
    var = (q * d * d).sum(1) + (2 * math.pi / h) ** 2 / 12.0
    return theta, var


def mixture_gaussian(
    place_logp: torch.Tensor,
    centres: torch.Tensor,
    heading_logp: torch.Tensor,
    bins: torch.Tensor,
    radius_m: float,
    floor_m2: float | torch.Tensor,
    mixture_calibration: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """A place-and-heading mixture → its Gaussian summary: mean (B, 3) world (x, y, θ) at the place
    with the most probability within ``radius_m`` (:func:`place_mode`) and the most probable heading,
    covariance (B, 3, 3) the mixture's second moment about that mean (:func:`mixture_covariance`).

    Args:
        place_logp: (B, K) log-probabilities of the (B, K, 2) world ``centres``.
        heading_logp: (B, H) log-probabilities of the (H,) heading ``bins``.
        floor_m2: the within-place variance per axis before calibration.
        mixture_calibration: (3,) place temperature, heading temperature and within-place variance
            factor (ones: the network's own mixture;
            :func:`relocalize.regressor.calibrate.fit_mixture_likelihood`).
    """
    t_place, t_heading, floor_factor = mixture_calibration.to(place_logp.device).unbind()
    p = torch.softmax(place_logp.float() / t_place, dim=1)
    xy = place_mode(p, centres, radius_m)
    theta, variance = heading_moments(heading_logp.float() / t_heading, bins)
    cov = mixture_covariance(p, centres, xy, floor_m2 * floor_factor, variance)
    return torch.cat([xy, theta[:, None]], dim=1), cov


#: Most modes a mixture head emits per image (relocalize.types.MAX_MEASUREMENT_MODES is 8), and the
#: smallest weight of a mode after the first: the back end evaluates every mode of every measurement,
#: and a mode below 1 % moves its max-mixture choice less than the null component does.
MIXTURE_MAX_MODES = 4
MIXTURE_MIN_MODE_WEIGHT = 0.01


def place_clusters(
    p: torch.Tensor, centres: torch.Tensor, radius: float | torch.Tensor, count: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The ``count`` most probable places of a (B, K) place mixture over (B, K, 2) ``centres``, taken
    greedily: the neighbourhood of ``radius`` holding the most of the probability not yet taken
    (:func:`place_mode`'s choice for the first), its anchors merged and removed, and again.

    Returns:
        weight (B, count) each place's probability, decreasing (0 once none is left); xy (B, count, 2)
        the probability-weighted mean of its anchors; spread (B, count, 2, 2) their weighted second
        moment about it (0 for a single anchor).
    """
    rows = torch.arange(p.shape[0], device=p.device)
    k = p.shape[1]
    if float(radius) <= 0:
        near = torch.eye(k, dtype=p.dtype, device=p.device).expand(p.shape[0], k, k)
    else:
        near = (torch.cdist(centres, centres) <= radius).to(p.dtype)
    left = p.clone()
    weights, means, spreads = [], [], []
    for _ in range(count):
        top = torch.einsum("bkj,bj->bk", near, left).argmax(dim=1)
        member = left * near[rows, top]
        w = member.sum(dim=1)
        xy = (member[:, :, None] * centres).sum(dim=1) / w.clamp_min(1e-300)[:, None]
        d = centres - xy[:, None, :]
        spread = torch.einsum("bk,bki,bkj->bij", member, d, d) / w.clamp_min(1e-300)[:, None, None]
        left = left * (1 - near[rows, top])
        weights.append(w)
        means.append(xy)
        spreads.append(spread)
    return torch.stack(weights, 1), torch.stack(means, 1), torch.stack(spreads, 1)


def heading_clusters(
    q: torch.Tensor, bins: torch.Tensor, count: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The ``count`` most probable heading clusters of (B, H) bin probabilities over the (H,) ``bins``:
    a cluster is the basin of a peak (every bin whose uphill walk to its higher neighbour ends there;
    a flat top is one peak).

    Returns:
        weight (B, count) each cluster's probability, decreasing (0 past the last peak); theta
        (B, count) its circular mean; variance (B, count) its spread about it plus a bin's width²/12.
    """
    h = bins.shape[0]
    idx = torch.arange(h, device=q.device)
    # (3, H): a tie goes to the next bin, so a flat top (a peak between two bins) is one basin
    around = torch.stack([(idx + 1) % h, idx, (idx - 1) % h])
    peak = around[q[:, around].argmax(dim=1), idx]  # (B, H) one uphill step
    for _ in range(h.bit_length() + 1):  # pointer jumping: the end of every walk
        peak = peak.gather(1, peak)
    mass = torch.zeros_like(q).scatter_add_(1, peak, q)
    count = min(count, h)
    weight, chosen = mass.topk(count, dim=1)
    member = (peak[:, None, :] == chosen[:, :, None]).to(q.dtype) * q[:, None, :]  # (B, count, H)
    theta = torch.atan2((member * torch.sin(bins)).sum(2), (member * torch.cos(bins)).sum(2))
    d = wrap(bins[None, None, :] - theta[:, :, None])
    variance = (member * d * d).sum(2) / weight.clamp_min(1e-300) + (2 * math.pi / h) ** 2 / 12.0
    return weight, theta, variance


def mixture_modes(
    place_logp: torch.Tensor,
    centres: torch.Tensor,
    heading_logp: torch.Tensor,
    bins: torch.Tensor,
    radius_m: float,
    floor_m2: float | torch.Tensor,
    mixture_calibration: torch.Tensor,
    *,
    max_modes: int = MIXTURE_MAX_MODES,
    min_weight: float = MIXTURE_MIN_MODE_WEIGHT,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A place-and-heading mixture (the arguments of :func:`mixture_gaussian`) → its top modes, in
    float64: a mode is a place (anchors merged within ``radius_m``, :func:`place_clusters`) × a heading
    cluster (:func:`heading_clusters`); its weight the product of their calibrated probabilities; its
    covariance the calibrated within-place variance plus the merged anchors' spread, and the cluster's
    heading variance, no position–heading correlation. What the modes leave is the null component.

    Returns:
        weight (B, max_modes), decreasing, 0 where there is no mode (every mode after the first needs
        ``min_weight``); pose (B, max_modes, 3) world (x, y, θ); covariance (B, max_modes, 3, 3) world
        axes.
    """
    t_place, t_heading, floor_factor = mixture_calibration.to(place_logp.device, torch.float64).unbind()
    p = torch.softmax(place_logp.double() / t_place, dim=1)
    q = torch.softmax(heading_logp.double() / t_heading, dim=1)
    places = place_clusters(p, centres.double(), radius_m, max_modes)
    headings = heading_clusters(q, bins.double(), max_modes)
    b, n_head = p.shape[0], headings[0].shape[1]
    joint = (places[0][:, :, None] * headings[0][:, None, :]).reshape(b, -1)
    m = min(max_modes, joint.shape[1])
    weight, pick = joint.topk(m, dim=1)
    j, k = pick // n_head, pick % n_head
    keep = (weight >= min_weight) | (torch.arange(m, device=p.device) == 0)[None, :]
    weight = torch.where(keep & (weight > 0), weight, torch.zeros_like(weight))
    xy = places[1].gather(1, j[:, :, None].expand(b, m, 2))
    theta = headings[1].gather(1, k)
    cov = torch.zeros(b, m, 3, 3, dtype=torch.float64, device=p.device)
    floor = torch.as_tensor(floor_m2, dtype=torch.float64, device=p.device) * floor_factor
    cov[:, :, :2, :2] = places[2].gather(1, j[:, :, None, None].expand(b, m, 2, 2)) + floor * torch.eye(
        2, dtype=torch.float64, device=p.device
    )
    cov[:, :, 2, 2] = headings[2].gather(1, k)
    return weight, torch.cat([xy, theta[:, :, None]], dim=2), cov


#: The top modes of a batch (:func:`mixture_modes`): weight (B, M), pose (B, M, 3), covariance (B, M, 3, 3).
Modes = tuple[torch.Tensor, torch.Tensor, torch.Tensor]


def mixture_summary(
    parts: dict[str, torch.Tensor],
    bins: torch.Tensor,
    radius_m: float,
    mixture_calibration: torch.Tensor,
    *,
    max_modes: int = MIXTURE_MAX_MODES,
    min_weight: float = MIXTURE_MIN_MODE_WEIGHT,
) -> tuple[torch.Tensor, torch.Tensor, Modes]:
    """A mixture's parts (:meth:`PoseRegressor.mixture_parts_of`' keys) → its Gaussian summary
    (:func:`mixture_gaussian`) and its top modes (:func:`mixture_modes`, outside autocast)."""
    args = (parts["place_logp"], parts["centres"], parts["heading_logp"], bins, radius_m,
            parts["floor_m2"], mixture_calibration)  # fmt: skip
    mean, cov = mixture_gaussian(*args)
    with torch.autocast(device_type=parts["centres"].device.type, enabled=False):
        modes = mixture_modes(*args, max_modes=max_modes, min_weight=min_weight)
    return mean, cov, modes


def scale_covariance(cov: torch.Tensor, calibration: torch.Tensor) -> torch.Tensor:
    """(B, 3, 3) covariances with the position block × a, heading × b, cross terms × √(ab)."""
    a, b = calibration[0], calibration[1]
    scale = torch.stack([a.sqrt(), a.sqrt(), b.sqrt()])
    return cov * scale.view(1, 3, 1) * scale.view(1, 1, 3)


def _softplus_inv(y: float) -> float:
    return math.log(math.expm1(y))


class _LatentGPs(gpytorch.models.ApproximateGP):  # type: ignore[misc]
    """A batch of L independent SVGPs sharing one RBF kernel (the coregionalization's base kernel)."""

    def __init__(self, inducing: torch.Tensor) -> None:
        latents, m, _ = inducing.shape
        dist = gpytorch.variational.CholeskyVariationalDistribution(m, batch_shape=torch.Size([latents]))
        strategy = gpytorch.variational.VariationalStrategy(
            self, inducing, dist, learn_inducing_locations=True
        )
        super().__init__(strategy)
        self.mean_module = gpytorch.means.ZeroMean()
        self.covar_module = gpytorch.kernels.RBFKernel()

    def forward(self, x: torch.Tensor) -> Any:
        return gpytorch.distributions.MultivariateNormal(self.mean_module(x), self.covar_module(x))


class CoregionalizedSVGP(nn.Module):
    """T correlated outputs f = M g from L = R + T latent SVGPs g, with M = [W | diag(√κ)].

    The prior covariance of f is (W Wᵀ + diag(κ)) ⊗ k_RBF: the rank-R part correlates the outputs,
    the per-task part keeps each one free. Observation noise is a learned per-task variance.
    """

    def __init__(self, input_dim: int, num_tasks: int, rank: int, num_inducing: int) -> None:
        super().__init__()
        self.num_tasks = num_tasks
        self.rank = rank
        latents = rank + num_tasks
        gen = torch.Generator().manual_seed(0)
        self.latent = _LatentGPs(torch.randn(latents, num_inducing, input_dim, generator=gen))
        self.W = nn.Parameter(0.3 * torch.randn(num_tasks, rank, generator=gen))
        self.raw_kappa = nn.Parameter(torch.full((num_tasks,), _softplus_inv(1.0)))
        self.raw_noise = nn.Parameter(torch.full((num_tasks,), _softplus_inv(0.05)))
        self.bias = nn.Parameter(torch.zeros(num_tasks))

    @torch.no_grad()
    def init_inducing(self, features: torch.Tensor) -> None:
        """Set every latent's inducing points to ``features`` (M, D) of training images, and the RBF
        lengthscale to their median pairwise distance (at least √D / 4: the inputs are layer-normalised,
        so their norm is √D, and a lengthscale far below that would switch the GP off)."""
        strategy = self.latent.variational_strategy
        target = strategy.inducing_points
        if features.shape != target.shape[1:]:
            raise ValueError(f"expected {tuple(target.shape[1:])} features, got {tuple(features.shape)}")
        target.copy_(features.unsqueeze(0).expand_as(target))
        d = torch.cdist(features, features)
        med = d[d > 0].median() if bool((d > 0).any()) else torch.tensor(1.0)
        floor = math.sqrt(features.shape[1]) / 4
        self.latent.covar_module.lengthscale = med.clamp_min(floor)

    def mixing(self) -> torch.Tensor:
        """(T, L) mixing matrix M = [W | diag(√κ)]."""
        kappa = nn.functional.softplus(self.raw_kappa)
        return torch.cat([self.W, torch.diag(kappa.sqrt())], dim=1)

    def noise(self) -> torch.Tensor:
        """(T,) observation noise variances."""
        return nn.functional.softplus(self.raw_noise) + 1e-5

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(N, D) features → mean (N, T) and latent-function covariance (N, T, T) (noise excluded)."""
        dist = self.latent(x)
        mean_l = dist.mean  # (L, N)
        var_l = dist.variance.clamp_min(1e-8)  # (L, N)
        M = self.mixing()
        mean = mean_l.transpose(0, 1) @ M.T + self.bias
        cov = torch.einsum("tl,ln,sl->nts", M, var_l, M)
        return mean, cov

    def kl(self) -> torch.Tensor:
        """KL(q(u) ‖ p(u)) summed over the latents."""
        return self.latent.variational_strategy.kl_divergence().sum()


class PoseRegressor(nn.Module):
    """Backbone + head; buffers hold the normalisation, the fixed covariance and the calibration.

    Buffers: ``pos_mean`` (2,) m, ``pos_scale`` () m, ``image_mean``/``image_std`` (3,) in [0, 1] units,
    ``fixed_covariance`` (3, 3) world axes, ``calibration`` (2,) position and heading scales; the
    ``mixture`` head also ``anchors`` (K, 2), ``anchor_radius`` () (normalised units) and
    ``mixture_calibration`` (3,) (:func:`mixture_gaussian`).
    """

    pos_mean: torch.Tensor
    pos_scale: torch.Tensor
    image_mean: torch.Tensor
    image_std: torch.Tensor
    fixed_covariance: torch.Tensor
    calibration: torch.Tensor
    anchors: torch.Tensor  # ``mixture`` head only
    anchor_radius: torch.Tensor  # ``mixture`` head only
    mixture_calibration: torch.Tensor  # ``mixture`` head only

    def __init__(self, config: RegressorConfig, num_inducing: int = 16) -> None:
        super().__init__()
        m = config.model
        self.head = m.head
        self.mc_samples = m.mc_samples
        self.mc_mode: McMode = m.mc_mode
        self.heading_bins = m.heading_bins
        self.heading_concentration = m.heading_concentration
        self.mode_radius_m = m.mixture_mode_radius_m
        self.backbone = build_backbone(m)
        f = self.backbone.feature_dim
        widths = {"heteroscedastic": 10, "mixture": 3 * m.mixture_anchors + m.heading_bins + 2}
        self.out = nn.Linear(f, widths.get(m.head, 4))
        if m.head == "mixture":
            # set from the training positions by relocalize.regressor.train (normalised units)
            self.register_buffer("anchors", torch.zeros(m.mixture_anchors, 2))
            self.register_buffer("anchor_radius", torch.tensor(0.05))
            # place temperature, heading temperature, within-place variance factor (``likelihood``
            # calibration; ones = the network's own mixture)
            self.register_buffer("mixture_calibration", torch.ones(3))
        self.gp: CoregionalizedSVGP | None = None
        if m.head == "svgp":
            self.project = nn.Sequential(
                nn.Linear(f, m.gp_feature_dim), nn.LayerNorm(m.gp_feature_dim, elementwise_affine=False)
            )
            self.gp = CoregionalizedSVGP(m.gp_feature_dim, 4, m.gp_latents, num_inducing)
        # Kendall & Cipolla's learned log-variances (position, heading); unused by the β loss.
        self.log_task_variance = nn.Parameter(torch.tensor([0.0, -3.0]))
        self.register_buffer("pos_mean", torch.zeros(2))
        self.register_buffer("pos_scale", torch.tensor(1.0))
        self.register_buffer("image_mean", torch.full((3,), 0.5))
        self.register_buffer("image_std", torch.full((3,), 0.25))
        self.register_buffer("fixed_covariance", torch.eye(3))
        self.register_buffer("calibration", torch.ones(2))

    # ------------------------------------------------------------------ training-time outputs
    def features(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 3, h, w) normalised images → (B, F) features."""
        return self.backbone(x)

    def gp_input(self, features: torch.Tensor) -> torch.Tensor:
        """(B, F) features → (B, D) GP inputs (projected, layer-normalised)."""
        return self.project(features)

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """Raw outputs for the losses: ``out4`` (B, 4) for every head but ``mixture`` (whose outputs
        :meth:`_mixture_outputs` lists); ``chol`` (B, 3, 3) and the ``features`` (B, F) it was computed
        from for the heteroscedastic head; ``gp_mean`` (B, 4) and ``gp_cov`` (B, 4, 4) for the GP head."""
        feat = self.features(x)
        raw = self.out(feat)
        if self.head == "mixture":
            return self._mixture_outputs(raw)
        result = {"out4": raw[:, :4]}
        if self.head == "heteroscedastic":
            result["chol"] = self.cholesky(raw[:, 4:])
            result["features"] = feat
        if self.gp is not None:
            with torch.autocast(device_type=x.device.type, enabled=False):
                mean, cov = self.gp(self.gp_input(feat.float()))
            # The CNN's linear regression is the GP's mean function; the GP models what it misses.
            result["gp_mean"] = raw[:, :4].float() + mean
            result["gp_cov"] = cov
        return result

    def _mixture_outputs(self, raw: torch.Tensor) -> dict[str, torch.Tensor]:
        """Raw outputs → ``logits`` (B, K), ``centres`` (B, K, 2) normalised positions of the anchors
        moved by their offsets and ``heading_logits`` (B, H); :meth:`mixture_parts` reads them as a
        mixture, :meth:`distribution` summarises it."""
        k = self.anchors.shape[0]
        raw = raw.float()
        logits = raw[:, :k]
        centres = self.anchors + self.anchor_radius * raw[:, k : 3 * k].reshape(-1, k, 2)
        # bin scores = free scores + a von Mises term κ ⟨v, u_b⟩ (u_b the bin's unit vector, v regressed):
        # the von Mises part learns one direction fast, the free part keeps room for several modes
        v = raw[:, -2:]
        phi = self.bin_centres()
        heading_logits = raw[:, 3 * k : -2] + self.heading_concentration * (
            v[:, :1] * torch.cos(phi)[None] + v[:, 1:] * torch.sin(phi)[None]
        )
        return {"logits": logits, "centres": centres, "heading_logits": heading_logits}

    def bin_centres(self) -> torch.Tensor:
        """(H,) heading of each bin's centre, in (−π, π)."""
        h = self.heading_bins
        return (torch.arange(h, device=self.anchors.device) + 0.5) * (2 * math.pi / h) - math.pi

    def heading_moments(self, heading_logits: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, H) → heading (B,) and its variance (B,) (:func:`heading_moments` over this head's bins)."""
        return heading_moments(heading_logits, self.bin_centres())

    def cholesky_on_detached(self, features: torch.Tensor) -> torch.Tensor:
        """(B, F) features → the heteroscedastic head's (B, 3, 3) Cholesky factor with the features
        detached: its gradient reaches only the output layer's six covariance rows, not the backbone
        (the warm-up's covariance loss, relocalize.regressor.train). Computed in the layer's dtype,
        outside autocast, as the losses are (the features of an autocast forward are half precision)."""
        w = self.out.weight[4:]
        raw6 = nn.functional.linear(features.detach().to(w.dtype), w, self.out.bias[4:])
        return self.cholesky(raw6)

    @staticmethod
    def cholesky(raw6: torch.Tensor) -> torch.Tensor:
        """(B, 6) → (B, 3, 3) lower-triangular factor with a positive diagonal (normalised units)."""
        b = raw6.shape[0]
        L = torch.zeros(b, 3, 3, dtype=raw6.dtype, device=raw6.device)
        idx = torch.arange(3)
        L[:, idx, idx] = nn.functional.softplus(raw6[:, :3]) + 1e-3
        L[:, 1, 0] = raw6[:, 3]
        L[:, 2, 0] = raw6[:, 4]
        L[:, 2, 1] = raw6[:, 5]
        return L

    def targets(self, pose: torch.Tensor) -> torch.Tensor:
        """(B, 3) world poses → (B, 4) normalised targets."""
        xy = (pose[:, :2] - self.pos_mean) / self.pos_scale
        return torch.cat([xy, torch.cos(pose[:, 2:3]), torch.sin(pose[:, 2:3])], dim=1)

    # ------------------------------------------------------------------ predictive distribution
    @torch.no_grad()
    def distribution(
        self, x: torch.Tensor, mc_mode: McMode | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, 3, h, w) → mean (B, 3) world (x, y, θ) and **uncalibrated** covariance (B, 3, 3) world axes.

        Call in eval mode. ``mc_mode`` overrides the configured MC-dropout mode.
        """
        if self.head == "mc-dropout":
            return self._mc_distribution(x, mc_mode or self.mc_mode)
        out = self(x)
        if self.head == "fixed":
            mean = outputs_to_pose(out["out4"], self.pos_mean, self.pos_scale)
            return mean, self.fixed_covariance.expand(x.shape[0], 3, 3).clone()
        if self.head == "mixture":
            return self._mixture_distribution(out)
        if self.head == "heteroscedastic":
            mean = outputs_to_pose(out["out4"], self.pos_mean, self.pos_scale)
            L = out["chol"]
            S = torch.diag(torch.stack([self.pos_scale, self.pos_scale, torch.ones_like(self.pos_scale)]))
            return mean, S @ L @ L.transpose(1, 2) @ S
        assert self.gp is not None
        mean4 = out["gp_mean"]
        cov4 = out["gp_cov"] + torch.diag(self.gp.noise())
        J = output_jacobian(mean4, self.pos_scale)
        return outputs_to_pose(mean4, self.pos_mean, self.pos_scale), J @ cov4 @ J.transpose(1, 2)

    @torch.no_grad()
    def distribution_and_modes(
        self,
        x: torch.Tensor,
        mc_mode: McMode | None = None,
        *,
        max_modes: int = MIXTURE_MAX_MODES,
        min_weight: float = MIXTURE_MIN_MODE_WEIGHT,
    ) -> tuple[torch.Tensor, torch.Tensor, Modes | None]:
        """:meth:`distribution` and, for the ``mixture`` head, its top modes (:func:`mixture_modes`,
        covariances uncalibrated as the distribution's); None for a Gaussian head (its one mode)."""
        if self.head != "mixture":
            mean, cov = self.distribution(x, mc_mode)
            return mean, cov, None
        parts = self.mixture_parts_of(self(x))
        return mixture_summary(parts, self.bin_centres(), self.mode_radius_m, self.mixture_calibration,
                               max_modes=max_modes, min_weight=min_weight)  # fmt: skip

    def mixture_parts(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """(B, 3, h, w) → the ``mixture`` head's mixture (:meth:`mixture_parts_of` its outputs)."""
        return self.mixture_parts_of(self(x))

    def mixture_parts_of(self, out: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """The ``mixture`` head's outputs (:meth:`forward`) as a mixture in world units: ``place_logp``
        (B, K) log-probabilities of the places ``centres`` (B, K, 2) world metres, ``heading_logp``
        (B, H) of the heading bins, and ``floor_m2`` () the within-place variance per axis
        (radius² / 4), all before calibration."""
        s = self.pos_scale
        return {
            "place_logp": torch.log_softmax(out["logits"].float(), dim=1),
            "centres": out["centres"].float() * s + self.pos_mean,
            "heading_logp": torch.log_softmax(out["heading_logits"].float(), dim=1),
            "floor_m2": 0.25 * (self.anchor_radius * s) ** 2,
        }

    def _mixture_distribution(self, out: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean = the most probable place and heading; covariance = the mixture's spread around it
        (:func:`mixture_gaussian`), with the stored ``mixture_calibration``."""
        parts = self.mixture_parts_of(out)
        return mixture_gaussian(
            parts["place_logp"], parts["centres"], parts["heading_logp"], self.bin_centres(),
            self.mode_radius_m, parts["floor_m2"], self.mixture_calibration,
        )  # fmt: skip

    def _mc_distribution(self, x: torch.Tensor, mode: McMode) -> tuple[torch.Tensor, torch.Tensor]:
        s = self.mc_samples
        chunk = max(1, MC_CHUNK_IMAGES // s)
        means, covs = [], []
        set_mc_dropout(self, True)
        try:
            for start in range(0, x.shape[0], chunk):
                xb = x[start : start + chunk]
                b = xb.shape[0]
                if mode == "full":
                    feat = self.backbone(xb.repeat(s, 1, 1, 1))
                else:
                    z = self.backbone.stem(xb)
                    feat = self.backbone.tail(z.repeat(s, 1, 1, 1))
                out = self.out(feat)[:, :4].reshape(s, b, 4)
                mean, cov = sample_distribution(outputs_to_pose(out, self.pos_mean, self.pos_scale))
                means.append(mean)
                covs.append(cov)
        finally:
            set_mc_dropout(self, False)
        return torch.cat(means), torch.cat(covs)

    def calibrate_covariance(self, cov: torch.Tensor) -> torch.Tensor:
        """Apply the stored scales: position block × a, heading × b, cross terms × √(ab)."""
        return scale_covariance(cov, self.calibration)

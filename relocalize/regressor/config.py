"""The regressor's configuration schema: one frozen dataclass per component, defaults with units."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

BackboneName = Literal[
    "small", "resnet18", "resnet34", "resnet50", "vgg16", "googlenet",
    "small-lstm", "resnet18-lstm", "resnet34-lstm", "resnet50-lstm", "vgg16-lstm", "googlenet-lstm",
]  # fmt: skip
HeadName = Literal["fixed", "mc-dropout", "svgp", "heteroscedastic", "mixture"]
LossName = Literal["posenet", "kendall"]
CalibrationStatistic = Literal["auto", "median", "winsorized", "likelihood"]
McMode = Literal["full", "efficient"]
DeviceName = Literal["auto", "cpu", "cuda"]

HEADS: tuple[str, ...] = ("fixed", "mc-dropout", "svgp", "heteroscedastic", "mixture")
BACKBONES: tuple[str, ...] = ("small", "resnet18", "resnet34", "resnet50", "vgg16", "googlenet")
#: Every backbone also comes with Walch et al.'s spatial LSTMs after its feature layer.
SPATIAL_LSTM_BACKBONES: tuple[str, ...] = tuple(f"{name}-lstm" for name in BACKBONES)


@dataclass(frozen=True)
class InputConfig:
    """PoseNet preprocessing: resize so the short side is ``resize_short`` pixels, then crop
    ``crop_height`` × ``crop_width`` (random in training, centred at test), then normalise with the
    per-channel mean/std of the training images (stored in the checkpoint).

    The default is the synthetic world's native 64×256 upright frame, uncropped: a horizontal crop shift
    is a heading change (0.4° per pixel there), so jitter is photometric (``brightness_jitter``: random
    gain 1 ± j and offset ± j/2 per training image, in [0, 1] units, and a per-channel gain
    1 ± ``colour_jitter`` for tints and seasons). For torchvision backbones on NCLT / Cambridge / 7-Scenes
    use e.g. resize_short=256 with 224×224 crops. ``per_image_normalisation`` standardises each frame by
    its own per-channel mean and std (after the dataset statistics), which removes a session's global
    brightness and tint: lighting changes between sessions are what a relocalizer must ignore.
    ``grayscale`` converts frames to luminance on load (kept as 3 equal channels), dropping the season's
    colours (snow, grass, foliage). ``local_contrast_px`` > 0 applies local contrast normalisation over a
    window of that many pixels (subtract the local mean, divide by the local standard deviation), which
    keeps edges and texture and drops shading and the colour of large areas.
    """

    resize_short: int = 64
    crop_height: int = 64
    crop_width: int = 256
    camera: int = 5
    frame_stride: int = 1
    max_frames: int | None = None
    brightness_jitter: float = 0.2
    colour_jitter: float = 0.08
    per_image_normalisation: bool = True
    grayscale: bool = False
    local_contrast_px: int = 0


@dataclass(frozen=True)
class ModelConfig:
    """Backbone, head and head-specific sizes.

    Attributes:
        backbone: ``small`` (the CPU default) or a torchvision architecture (needs the ``vision`` extra);
            ``<name>-lstm`` (e.g. ``small-lstm``, ``resnet34-lstm``) adds Walch et al.'s spatial LSTMs
            (ICCV 2017): the ``feature_dim`` features, after the last dropout, are laid out as a grid
            and four LSTMs (left→right, right→left over its columns; top→bottom, bottom→top over its
            rows) summarise it; their final hidden states, concatenated, are what the heads see.
        pretrained_weights: a local ``.pth`` state dict for a torchvision backbone; nothing is downloaded.
        width: channels of the small CNN's second block (the others scale with it).
        first_stride: stride of the small CNN's first conv block (2; 1 keeps full resolution for small
            inputs such as 16×64 frames).
        feature_dim: width of the feature vector the heads see (with ``-lstm``: the vector laid out as
            the LSTMs' grid; the heads see 4 × ``lstm_hidden``).
        lstm_hidden: ``-lstm`` backbones: hidden units of each of the four LSTMs.
        lstm_grid_rows: ``-lstm`` backbones: rows of the grid (a divisor of ``feature_dim``; the columns
            are the rest); 0 picks the largest divisor not above √(feature_dim / 2), the 32 × 64 grid of
            Walch et al.'s 2048 features, 8 × 32 for 256.
        dropout: dropout probability before the last conv block and after the FC layer; active in
            training for every head (as in PoseNet) and kept on at test time by ``mc-dropout``.
        mc_samples: MC-dropout samples per image at test time.
        mc_mode: ``full`` (every sample a full forward pass, as Bayesian PoseNet ran it) or ``efficient``
            (trunk once, only the layers from the first dropout on repeated).
        gp_latents: rank R of the coregionalization matrix B = W Wᵀ + diag(κ).
        gp_inducing_fraction: inducing points as a fraction of the training images.
        gp_max_inducing: upper bound on the number of inducing points.
        gp_feature_dim: the CNN features are projected to this many dimensions before the GP.
        mixture_anchors: ``mixture`` head: number of place anchors (k-means centres of the training
            positions) it classifies over, each with its own regressed offset.
        heading_bins: ``mixture`` head: number of heading classes over the full circle.
        heading_concentration: ``mixture`` head: scale κ of the von Mises term κ ⟨v, u_b⟩ added to the
            free score of each heading bin b (u_b its unit vector, v two regressed outputs): it lets one
            direction be learnt quickly while the free scores keep room for several.
        mixture_mode_radius_m: ``mixture`` head: the predicted place is the anchor whose neighbourhood of
            this radius (metres) holds the most probability, refined to the probability-weighted mean of
            the places in it; 0 takes the single most probable anchor. Probability split between
            neighbouring anchors (a place between two of them) then outweighs one stray anchor far away.
    """

    backbone: BackboneName = "small"
    head: HeadName = "fixed"
    pretrained_weights: str | None = None
    width: int = 32
    first_stride: int = 2
    feature_dim: int = 256
    lstm_hidden: int = 64
    lstm_grid_rows: int = 0
    dropout: float = 0.2
    mc_samples: int = 40
    mc_mode: McMode = "full"
    gp_latents: int = 2
    gp_inducing_fraction: float = 0.1
    gp_min_inducing: int = 16
    gp_max_inducing: int = 256
    gp_feature_dim: int = 32
    mixture_anchors: int = 256
    heading_bins: int = 36
    heading_concentration: float = 6.0
    mixture_mode_radius_m: float = 5.0


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings.

    Attributes:
        beta: PoseNet's weight of the (cos θ, sin θ) L2 term against the normalised-position L2 term.
        loss: ``posenet`` (β-weighted L2) or ``kendall`` (learned homoscedastic weights, Kendall & Cipolla
            2017).
        lr: Adam learning rate of the CNN; ``lr_gp``: of the GP's parameters (``svgp``); ``lr_schedule``
            ``cosine`` anneals both to 2 % over ``epochs`` (set per epoch, so a resumed run matches).
        holdout_fraction: fraction of the training frames held out (as contiguous blocks) for early
            stopping, the ``fixed`` covariance and calibration when no validation sessions are given.
        patience: epochs without validation improvement before stopping early.
        device: ``auto`` picks CUDA when available.
        amp: mixed precision (autocast + gradient scaling) on CUDA; ignored on CPU.
        heteroscedastic_warmup_epochs: epochs of the plain L2 loss before the Gaussian NLL starts (the
            backbone and the mean learn by L2 alone; the covariance outputs meanwhile learn the NLL of the
            mean's residual on detached features, so a warm-up epoch's weights predict a per-image
            covariance too); ``heteroscedastic_l2_weight``: weight of the L2 loss kept beside the NLL (it
            steadies the mean).
        gp_l2_weight: weight of PoseNet's L2 on the CNN's own regression beside the GP's negative ELBO.
        calibration: how the covariance is calibrated on the validation split
            (:mod:`relocalize.regressor.calibrate`): ``median`` or ``winsorized`` fit the position and
            heading scales; ``likelihood`` (``mixture`` head only) fits the mixture's place and heading
            temperatures and within-place variance by maximum likelihood; ``auto`` is ``likelihood`` for
            a ``mixture`` head and ``median`` for the others.
    """

    epochs: int = 30
    batch_size: int = 64
    lr: float = 2e-3
    lr_gp: float = 1e-2
    lr_schedule: Literal["cosine", "constant"] = "cosine"
    weight_decay: float = 1e-4
    beta: float = 1.0
    loss: LossName = "posenet"
    seed: int = 0
    holdout_fraction: float = 0.15
    patience: int = 6
    device: DeviceName = "auto"
    amp: bool = True
    num_workers: int = 0
    heteroscedastic_warmup_epochs: int = 3
    heteroscedastic_l2_weight: float = 1.0
    gp_l2_weight: float = 1.0
    calibration: CalibrationStatistic = "auto"


@dataclass(frozen=True)
class RegressorConfig:
    """Everything a regressor run needs; saved (as JSON) in every checkpoint."""

    input: InputConfig = field(default_factory=InputConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

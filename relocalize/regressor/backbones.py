"""Backbones split at the first dropout: ``stem`` (run once) and ``tail`` (from the first dropout on).

MC dropout's "efficient" mode runs the stem once and the tail N times; every other use runs both. The
dropout layers are :class:`SwitchDropout`, which can be forced on at test time.

The small CNN is the CPU default. torchvision architectures (ResNet-18/34/50, VGG-16, GoogLeNet) need
the ``vision`` extra; their pretrained weights come only from a local file the user names. Every one of
them comes with Walch et al.'s spatial LSTMs (``<name>-lstm``, :class:`SpatialLSTM`) at the end of the tail.
"""

from __future__ import annotations

import dataclasses
import importlib
import logging
import math
from pathlib import Path
from typing import Any

import torch
from torch import nn

from relocalize.errors import ModelError
from relocalize.regressor.config import ModelConfig

logger = logging.getLogger(__name__)


class SwitchDropout(nn.Module):
    """Element-wise dropout that is active in training or when ``force`` is set (MC dropout at test)."""

    def __init__(self, p: float) -> None:
        super().__init__()
        self.p = float(p)
        self.force = False

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.p <= 0.0:
            return x
        return nn.functional.dropout(x, self.p, training=self.training or self.force)


def set_mc_dropout(module: nn.Module, active: bool) -> None:
    """Force every :class:`SwitchDropout` inside ``module`` on (or back to following train/eval)."""
    for m in module.modules():
        if isinstance(m, SwitchDropout):
            m.force = active


class Backbone(nn.Module):
    """image (B, 3, h, w) → features (B, feature_dim) = tail(stem(image))."""

    def __init__(self, stem: nn.Module, tail: nn.Module, feature_dim: int) -> None:
        super().__init__()
        self.stem = stem
        self.tail = tail
        self.feature_dim = feature_dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.tail(self.stem(x))


def _conv_block(cin: int, cout: int, stride: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


def small_cnn(config: ModelConfig) -> Backbone:
    """Five strided 3×3 conv blocks; dropout before the last conv block and after the FC layer.

    A 64×256 input is reduced to 4×16×(8·width), pooled to 2×8 so the FC layer keeps the coarse layout
    (where things are in the image is what encodes the pose).
    """
    w = config.width
    stem = nn.Sequential(
        _conv_block(3, w // 2, config.first_stride),
        _conv_block(w // 2, w, 2),
        _conv_block(w, 2 * w, 2),
        _conv_block(2 * w, 4 * w, 2),
    )
    tail = nn.Sequential(
        SwitchDropout(config.dropout),
        _conv_block(4 * w, 4 * w, 1),
        nn.AdaptiveAvgPool2d((2, 8)),
        nn.Flatten(),
        nn.Linear(4 * w * 16, config.feature_dim),
        nn.ReLU(inplace=True),
        SwitchDropout(config.dropout),
    )
    return Backbone(stem, tail, config.feature_dim)


def _torchvision_models() -> Any:
    try:
        return importlib.import_module("torchvision.models")
    except ImportError as e:
        raise ModelError(
            "this backbone needs torchvision, which is not installed: pip install 'relocalize[vision]' "
            f"(a torchvision build that matches torch {torch.__version__}); the 'small' backbone needs "
            f"nothing extra ({e})"
        ) from None
    except RuntimeError as e:
        # A torchvision built for another torch fails at import, e.g. "operator torchvision::nms does
        # not exist" next to the CPU build of torch.
        raise ModelError(
            f"torchvision is installed but does not work with torch {torch.__version__} ({e}); install a "
            "matching pair in its own environment, e.g. `make test-vision` builds .venv-vision with "
            "torch==2.14.1 torchvision==0.29.1; the 'small' backbone needs nothing extra"
        ) from None


def _load_pretrained(net: nn.Module, path: str, name: str) -> None:
    p = Path(path)
    if not p.is_file():
        raise ModelError(f"{p}: pretrained weights for {name} not found (nothing is downloaded)")
    try:
        state = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as e:
        raise ModelError(f"{p}: not a loadable state dict ({e})") from None
    if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
        state = state["state_dict"]
    own = net.state_dict()
    usable = {k: v for k, v in state.items() if k in own and own[k].shape == v.shape}
    missing = sorted(k for k in own if k not in usable and not k.startswith(("fc.", "classifier.", "aux")))
    if missing:
        raise ModelError(
            f"{p}: not {name} weights; {len(missing)} backbone tensors missing, e.g. {missing[0]}"
        )
    net.load_state_dict(usable, strict=False)
    logger.info("loaded %d pretrained tensors for %s from %s", len(usable), name, p)


def torchvision_backbone(config: ModelConfig) -> Backbone:
    """A torchvision architecture cut before its last block (where the first dropout goes)."""
    models = _torchvision_models()
    name = config.backbone
    kwargs: dict[str, Any] = {"weights": None}
    if name == "googlenet":
        kwargs.update(aux_logits=False, init_weights=True)
    net = getattr(models, name)(**kwargs)
    if config.pretrained_weights:
        _load_pretrained(net, config.pretrained_weights, name)
    drop = config.dropout
    if name.startswith("resnet"):
        stem = nn.Sequential(net.conv1, net.bn1, net.relu, net.maxpool, net.layer1, net.layer2, net.layer3)
        last, channels = net.layer4, net.fc.in_features
    elif name == "vgg16":
        stem = net.features[:24]
        last, channels = net.features[24:], 512
    elif name == "googlenet":
        stem = nn.Sequential(
            net.conv1,
            net.maxpool1,
            net.conv2,
            net.conv3,
            net.maxpool2,
            net.inception3a,
            net.inception3b,
            net.maxpool3,
            net.inception4a,
            net.inception4b,
            net.inception4c,
            net.inception4d,
            net.inception4e,
            net.maxpool4,
        )
        if getattr(net, "transform_input", False):
            net.transform_input = False
        last, channels = nn.Sequential(net.inception5a, net.inception5b), 1024
    else:
        raise ModelError(f"unknown torchvision backbone {name!r}")
    tail = nn.Sequential(
        SwitchDropout(drop),
        last,
        nn.AdaptiveAvgPool2d(1),
        nn.Flatten(),
        nn.Linear(channels, config.feature_dim),
        nn.ReLU(inplace=True),
        SwitchDropout(drop),
    )
    return Backbone(stem, tail, config.feature_dim)


class SpatialLSTM(nn.Module):
    """Walch et al.'s (ICCV 2017) four LSTMs over a feature vector laid out as a grid.

    features (B, rows·cols) → grid G (B, rows, cols), G[r, c] = features[r·cols + c] → four LSTMs of
    ``hidden`` units each: ``left_to_right`` and ``right_to_left`` step over the columns (one column,
    ``rows`` values, per step), ``top_to_bottom`` and ``bottom_to_top`` over the rows (one row, ``cols``
    values, per step) → their final hidden states concatenated in that order, (B, 4·hidden).
    """

    def __init__(self, rows: int, cols: int, hidden: int) -> None:
        super().__init__()
        self.rows, self.cols, self.hidden = rows, cols, hidden
        self.left_to_right = nn.LSTM(rows, hidden, batch_first=True)
        self.right_to_left = nn.LSTM(rows, hidden, batch_first=True)
        self.top_to_bottom = nn.LSTM(cols, hidden, batch_first=True)
        self.bottom_to_top = nn.LSTM(cols, hidden, batch_first=True)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        grid = features.reshape(features.shape[0], self.rows, self.cols)
        columns = grid.transpose(1, 2).contiguous()  # (B, cols, rows): step c is column c
        sweeps = (
            (self.left_to_right, columns),
            (self.right_to_left, columns.flip(1)),
            (self.top_to_bottom, grid),
            (self.bottom_to_top, grid.flip(1)),
        )
        return torch.cat([last_hidden_state(lstm, seq) for lstm, seq in sweeps], dim=1)


def last_hidden_state(lstm: nn.LSTM, sequence: torch.Tensor) -> torch.Tensor:
    """(B, T, input) → the hidden state (B, hidden) of a one-layer ``lstm`` after the last step."""
    _, (h, _) = lstm(sequence)
    return h[-1]


def lstm_grid(feature_dim: int, rows: int) -> tuple[int, int]:
    """(rows, cols) of the grid a ``feature_dim`` vector is laid out in; ``rows`` 0 picks the largest
    divisor of feature_dim not above √(feature_dim / 2), Walch et al.'s 32 × 64 for 2048 features."""
    if rows == 0:
        rows = max(d for d in range(1, math.isqrt(feature_dim // 2) + 1) if feature_dim % d == 0)
    if rows < 1 or feature_dim % rows:
        raise ModelError(
            f"model.lstm_grid_rows = {rows} does not divide model.feature_dim = {feature_dim} into a grid"
        )
    return rows, feature_dim // rows


def with_spatial_lstm(backbone: Backbone, config: ModelConfig) -> Backbone:
    """``backbone`` with :class:`SpatialLSTM` appended to its tail: after the last dropout, so MC
    dropout's stem / tail split is unchanged; the heads then see 4 × ``lstm_hidden`` features."""
    if config.lstm_hidden < 1:
        raise ModelError(f"model.lstm_hidden must be at least 1, got {config.lstm_hidden}")
    rows, cols = lstm_grid(backbone.feature_dim, config.lstm_grid_rows)
    tail = nn.Sequential(*backbone.tail.children(), SpatialLSTM(rows, cols, config.lstm_hidden))
    return Backbone(backbone.stem, tail, 4 * config.lstm_hidden)


def build_backbone(config: ModelConfig) -> Backbone:
    """The configured backbone (``small`` or a torchvision architecture, ``-lstm``: with spatial LSTMs)."""
    base = config.backbone.removesuffix("-lstm")
    plain = dataclasses.replace(config, backbone=base)  # type: ignore[arg-type]
    if base == "small":
        if config.pretrained_weights:
            raise ModelError("model.pretrained_weights applies to torchvision backbones, not 'small'")
        backbone = small_cnn(plain)
    else:
        backbone = torchvision_backbone(plain)
    return with_spatial_lstm(backbone, config) if config.backbone != base else backbone

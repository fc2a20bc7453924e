"""torchvision backbones (run by ``make test-vision`` in the environment that has torchvision)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from relocalize.errors import ModelError
from relocalize.regressor.backbones import build_backbone
from relocalize.regressor.config import InputConfig, ModelConfig, RegressorConfig
from relocalize.regressor.heads import PoseRegressor

pytestmark = pytest.mark.vision


@pytest.fixture(autouse=True)
def _needs_torchvision() -> None:
    pytest.importorskip("torchvision")


@pytest.mark.parametrize("name", ["resnet18", "vgg16", "googlenet"])
def test_backbone_features_and_split(name: str) -> None:
    torch.manual_seed(0)
    backbone = build_backbone(ModelConfig(backbone=name, feature_dim=32)).eval()  # type: ignore[arg-type]
    x = torch.randn(2, 3, 64, 96)
    with torch.no_grad():
        feat = backbone(x)
        assert feat.shape == (2, 32)
        torch.testing.assert_close(backbone.tail(backbone.stem(x)), feat)


def test_pretrained_weights_come_from_a_local_file(tmp_path: Path) -> None:
    import torchvision

    torch.manual_seed(1)
    reference = torchvision.models.resnet18(weights=None)
    path = tmp_path / "resnet18.pth"
    torch.save(reference.state_dict(), path)
    backbone = build_backbone(ModelConfig(backbone="resnet18", pretrained_weights=str(path)))
    torch.testing.assert_close(backbone.stem[0].weight, reference.conv1.weight)
    with pytest.raises(ModelError, match="not found"):
        build_backbone(ModelConfig(backbone="resnet18", pretrained_weights=str(tmp_path / "missing.pth")))
    torch.save({"foo": torch.zeros(1)}, tmp_path / "wrong.pth")
    with pytest.raises(ModelError, match="not resnet18 weights"):
        build_backbone(ModelConfig(backbone="resnet18", pretrained_weights=str(tmp_path / "wrong.pth")))


def test_mc_dropout_modes_on_resnet() -> None:
    cfg = RegressorConfig(
        input=InputConfig(resize_short=64, crop_height=64, crop_width=64),
        model=ModelConfig(backbone="resnet18", head="mc-dropout", dropout=0.0, mc_samples=4, feature_dim=16),
    )
    torch.manual_seed(2)
    model = PoseRegressor(cfg).eval()
    x = torch.randn(2, 3, 64, 64)
    m_full, _ = model.distribution(x, "full")
    m_eff, _ = model.distribution(x, "efficient")
    torch.testing.assert_close(m_full, m_eff, atol=1e-4, rtol=1e-4)

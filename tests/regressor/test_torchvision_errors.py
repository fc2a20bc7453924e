from __future__ import annotations

import importlib

import pytest

from relocalize.errors import ModelError
from relocalize.regressor import backbones


@pytest.mark.parametrize(
    "error",
    [ImportError("No module named 'torchvision'"), RuntimeError("operator torchvision::nms does not exist")],
)
def test_a_missing_or_mismatched_torchvision_is_one_clear_error(
    monkeypatch: pytest.MonkeyPatch, error: Exception
) -> None:
    real = importlib.import_module

    def fake(name: str, package: str | None = None) -> object:
        if name.startswith("torchvision"):
            raise error
        return real(name, package)

    monkeypatch.setattr(backbones.importlib, "import_module", fake)
    with pytest.raises(ModelError, match="torchvision") as info:
        backbones._torchvision_models()
    assert str(error) in str(info.value)

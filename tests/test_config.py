from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from relocalize.config import dumps_toml, from_dict, load_toml, resolve, to_dict
from relocalize.errors import ConfigError


@dataclasses.dataclass(frozen=True)
class Inner:
    sigma_m: float = 1.0
    kernel: str = "huber"


@dataclasses.dataclass(frozen=True)
class Outer:
    seed: int = 0
    scale: tuple[float, ...] = (1.0, 2.0)
    inner: Inner = Inner()
    name: str | None = None


def test_defaults_and_nested_override() -> None:
    cfg = from_dict(Outer, {"inner": {"sigma_m": 3}})
    assert cfg.inner.sigma_m == 3.0 and cfg.inner.kernel == "huber"


def test_unknown_key_is_an_error() -> None:
    with pytest.raises(ConfigError, match=r"inner\.sigma"):
        from_dict(Outer, {"inner": {"sigma": 3}})


def test_wrong_type_is_an_error() -> None:
    with pytest.raises(ConfigError, match="seed"):
        from_dict(Outer, {"seed": "x"})


def test_resolve_file_then_overrides_and_round_trip(tmp_path: Path) -> None:
    f = tmp_path / "c.toml"
    f.write_text('seed = 3\n[inner]\nkernel = "cauchy"\n')
    cfg = resolve(Outer, files=[f], overrides=["inner.sigma_m=0.5", "scale=[1, 2, 3]", "name=abc"])
    assert cfg == Outer(seed=3, scale=(1.0, 2.0, 3.0), inner=Inner(0.5, "cauchy"), name="abc")
    out = tmp_path / "resolved.toml"
    out.write_text(dumps_toml(to_dict(cfg)))
    assert from_dict(Outer, load_toml(out)) == cfg

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from relocalize.config import (
    MAX_SIGMA,
    check_sigma,
    check_values,
    dumps_toml,
    from_dict,
    load_toml,
    resolve,
    to_dict,
)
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


@dataclasses.dataclass(frozen=True)
class WithOptional:
    inner: Inner = Inner()
    scale: tuple[float, ...] = (1.0, 2.0)
    ratio: float | None = None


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


def test_a_binary_toml_file_is_one_clear_error(tmp_path: Path) -> None:
    f = tmp_path / "c.toml"
    f.write_bytes(b"seed = 1\n\xff\xfe\x00")
    with pytest.raises(ConfigError, match=r"c\.toml, line 2: not a TOML file: not UTF-8 text \(byte 0xff\)"):
        load_toml(f)


def test_a_directory_given_as_toml_file_is_one_clear_error(tmp_path: Path) -> None:
    d = tmp_path / "c.toml"
    d.mkdir()
    with pytest.raises(ConfigError, match=r"c\.toml: expected a TOML file, found a directory"):
        resolve(Outer, files=[d])


def test_a_byte_order_mark_is_accepted(tmp_path: Path) -> None:
    f = tmp_path / "c.toml"
    f.write_bytes(b"\xef\xbb\xbfseed = 4\n")
    assert resolve(Outer, files=[f]).seed == 4


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("inner.sigma_m=nan", "inner.sigma_m"),
        ("inner.sigma_m=-inf", "inner.sigma_m"),
        ("scale=[1, nan]", r"scale\[1\]"),
        ("ratio=inf", "ratio"),
        ("ratio=1" + "0" * 400, "ratio"),
    ],
)
def test_non_finite_numbers_are_refused_for_every_float_key(override: str, key: str) -> None:
    with pytest.raises(ConfigError, match=rf"^--set: {key}: expected a finite number, got "):
        resolve(WithOptional, overrides=[override])


@pytest.mark.parametrize("value", ["1e200", "-1", "1.5e9"])
def test_a_sigma_key_is_a_standard_deviation_whose_square_is_finite(value: str) -> None:
    with pytest.raises(
        ConfigError, match=r"inner\.sigma_m: expected a standard deviation >= 0 and at most 1e\+09"
    ):
        resolve(Outer, overrides=[f"inner.sigma_m={value}"])
    assert resolve(Outer, overrides=["inner.sigma_m=1e9"]).inner.sigma_m == MAX_SIGMA


def test_check_sigma_names_the_flag_and_shows_a_plain_number() -> None:
    with pytest.raises(ConfigError) as e:
        check_sigma(np.float64(np.nan), "--position-sigma")
    assert str(e.value).startswith("--position-sigma: expected a standard deviation > 0")
    assert str(e.value).endswith("got nan") and "np.float64" not in str(e.value)
    with pytest.raises(ConfigError, match=r"got 0\.0$"):
        check_sigma(0.0, "--heading-sigma")


def test_check_values_refuses_nan_in_a_config_built_in_code() -> None:
    with pytest.raises(ConfigError, match=r"^inner\.sigma_m: expected a finite number, got nan$"):
        check_values(Outer(inner=Inner(sigma_m=float("nan"))))
    check_values(Outer())


def test_errors_name_the_file_or_set_that_gave_the_bad_value(tmp_path: Path) -> None:
    f = tmp_path / "c.toml"
    f.write_text("[inner]\nsigma_m = nan\n")
    with pytest.raises(ConfigError, match=rf"^{tmp_path}/c\.toml: inner\.sigma_m: expected a finite number"):
        resolve(Outer, files=[f])
    with pytest.raises(ConfigError, match=r"^--set: unknown configuration key inner\.sigma;"):
        resolve(Outer, overrides=["inner.sigma=1"])


def test_a_resolved_table_is_a_record_and_not_read_back(tmp_path: Path) -> None:
    f = tmp_path / "config.toml"
    f.write_text('seed = 2\n\n[resolved.inner]\nkernel = "cauchy"\n')
    assert resolve(Outer, files=[f]) == Outer(seed=2)
    assert load_toml(f)["resolved"] == {"inner": {"kernel": "cauchy"}}  # the file itself keeps it
    with pytest.raises(ConfigError, match=r"unknown configuration key resolved"):
        resolve(Outer, overrides=['resolved.inner.kernel="cauchy"'])


def test_values_quoted_in_errors_are_capped() -> None:
    with pytest.raises(ConfigError) as e:
        resolve(Outer, overrides=[f"seed={'x' * 20_000_000}"])
    message = str(e.value)
    assert len(message) < 200 and message.endswith("… (20000000 characters)")

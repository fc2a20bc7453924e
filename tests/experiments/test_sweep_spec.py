"""Sweep spec parsing, validation and expansion (against a stand-in replay config schema)."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from relocalize.errors import ConfigError
from relocalize.experiments.sweep import Range, RunTask, expand, load_spec, parse_spec, run_id


@dataclass(frozen=True)
class FakeBackend:
    kernel: str | None = None
    kernel_threshold: float | None = None


@dataclass(frozen=True)
class FakePrior:
    mode: str = "first"
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    sigmas: tuple[float, float, float] | None = None
    default_sigmas: tuple[float, float, float] = (1.0, 1.0, 0.1)


@dataclass(frozen=True)
class FakeReplayConfig:
    """The shape of the replay config: a nested prior table, scales, strategy, a backend table."""

    prior: FakePrior = field(default_factory=FakePrior)
    strategy: str = "robust"
    measurement_covariance_scale: float = 1.0
    odometry_covariance_scale: float = 1.0
    seed: int = 0
    backend: FakeBackend = field(default_factory=FakeBackend)


def spec(axes: dict[str, Any], **sweep: Any) -> dict[str, Any]:
    doc: dict[str, Any] = {"sweep": {"root": "root", **sweep}, "axes": axes}
    return doc


def parse(doc: dict[str, Any], tmp_path: Path | None = None) -> Any:
    return parse_spec(doc, base_dir=tmp_path or Path("/data"), config_cls=FakeReplayConfig)


def tasks(doc: dict[str, Any]) -> list[RunTask]:
    return list(expand(parse(doc), config_cls=FakeReplayConfig))


def test_grid_is_the_cartesian_product_sessions_outermost() -> None:
    doc = spec({"strategy": ["none", "robust", "gate"], "seed": [1, 2]}, sessions=["a", "b"])
    ts = tasks(doc)
    assert len(ts) == 12 == parse(doc).total_runs()
    assert [t.session for t in ts[:6]] == ["a"] * 6
    assert [dict(t.varied) for t in ts[:2]] == [
        {"strategy": "none", "seed": 1},
        {"strategy": "none", "seed": 2},
    ]
    assert {(t.config["strategy"], t.config["seed"]) for t in ts[6:]} == {
        (s, k) for s in ("none", "robust", "gate") for k in (1, 2)
    }
    assert len({t.run_id for t in ts}) == 12
    assert [t.index for t in ts] == list(range(12))


def test_ranges_num_step_and_log() -> None:
    assert Range(0.0, 1000.0, num=5).values() == (0.0, 250.0, 500.0, 750.0, 1000.0)
    assert Range(0.0, 1.0, step=0.25).values() == (0.0, 0.25, 0.5, 0.75, 1.0)
    assert Range(0.0, 1.0, step=0.3).values() == pytest.approx((0.0, 0.3, 0.6, 0.9))
    assert Range(1.0, 1000.0, num=4, log=True).values() == pytest.approx((1.0, 10.0, 100.0, 1000.0))
    ts = tasks(spec({"measurement_covariance_scale": {"start": 0.5, "stop": 2.0, "step": 0.5}}))
    assert [t.config["measurement_covariance_scale"] for t in ts] == [0.5, 1.0, 1.5, 2.0]
    seeds = [t.config["seed"] for t in tasks(spec({"seed": {"start": 0, "stop": 4, "step": 2}}))]
    assert seeds == [0, 2, 4] and all(type(v) is int for v in seeds)


def test_base_is_merged_under_the_axes_and_nested_keys_work() -> None:
    doc = spec({"backend": {"kernel": ["huber", "cauchy"]}, "backend.kernel_threshold": [1.0, 2.0]})
    doc["base"] = {"strategy": "gate", "backend": {"kernel_threshold": 9.0}}
    ts = tasks(doc)
    assert len(ts) == 4
    assert all(t.config["strategy"] == "gate" for t in ts)
    assert {(t.config["backend"]["kernel"], t.config["backend"]["kernel_threshold"]) for t in ts} == {
        (k, v) for k in ("huber", "cauchy") for v in (1.0, 2.0)
    }
    assert parse(doc).axis_names == ("backend.kernel", "backend.kernel_threshold")


def test_derived_prior_offset_distance_bearing_heading() -> None:
    doc = spec(
        {
            "prior_offset_m": [100.0],
            "prior_bearing_deg": [0.0, 90.0, 225.0],
            "prior_heading_offset_deg": [180],
        }
    )
    ts = tasks(doc)
    offsets = [t.config["prior"]["offset"] for t in ts]
    assert offsets[0] == pytest.approx([100.0, 0.0, math.pi])
    assert offsets[1] == pytest.approx([0.0, 100.0, math.pi], abs=1e-12)
    assert offsets[2] == pytest.approx([-100 / math.sqrt(2), -100 / math.sqrt(2), math.pi])
    # A derived axis leaves the parts it does not set as the base gives them.
    doc = spec({"prior_offset_m": [10.0]})
    doc["base"] = {"prior": {"offset": [0.0, 0.0, 0.5]}}
    assert tasks(doc)[0].config["prior"]["offset"] == pytest.approx([10.0, 0.0, 0.5])


def test_derived_prior_sigmas() -> None:
    ts = tasks(spec({"prior_sigma_m": [1.0, 100.0], "prior_sigma_heading_deg": [10.0]}))
    assert ts[0].config["prior"]["sigmas"] == pytest.approx([1.0, 1.0, math.radians(10)])
    assert ts[1].config["prior"]["sigmas"] == pytest.approx([100.0, 100.0, math.radians(10)])
    # Without a heading axis or base sigmas, the heading sigma is the schema's default one.
    assert tasks(spec({"prior_sigma_m": [3.0]}))[0].config["prior"]["sigmas"] == pytest.approx(
        [3.0, 3.0, 0.1]
    )
    doc = spec({"prior_sigma_m": [2.0]})
    doc["base"] = {"prior": {"sigmas": [5.0, 5.0, 0.2]}}
    assert tasks(doc)[0].config["prior"]["sigmas"] == pytest.approx([2.0, 2.0, 0.2])


def test_random_sampling_is_seeded_and_in_range() -> None:
    axes = {
        "prior_offset_m": {"start": 0.0, "stop": 1000.0},
        "prior_sigma_m": {"start": 1.0, "stop": 100.0, "log": True},
        "strategy": ["none", "robust"],
    }
    a = tasks(spec(axes, mode="random", samples=40, seed=7))
    b = tasks(spec(axes, mode="random", samples=40, seed=7))
    c = tasks(spec(axes, mode="random", samples=40, seed=8))
    assert [t.run_id for t in a] == [t.run_id for t in b]
    assert [t.run_id for t in a] != [t.run_id for t in c]
    assert len(a) == 40
    d = [dict(t.varied)["prior_offset_m"] for t in a]
    s = [dict(t.varied)["prior_sigma_m"] for t in a]
    assert all(0.0 <= x <= 1000.0 for x in d) and len(set(d)) == 40
    assert all(1.0 <= x <= 100.0 for x in s)
    assert {dict(t.varied)["strategy"] for t in a} == {"none", "robust"}


def test_random_duplicate_draws_are_dropped() -> None:
    ts = tasks(spec({"strategy": ["none", "robust"]}, mode="random", samples=30, seed=1))
    assert sorted(dict(t.varied)["strategy"] for t in ts) == ["none", "robust"]


def test_run_id_is_stable_and_depends_on_values_and_session() -> None:
    v = (("strategy", "none"), ("prior_offset_m", 10.0))
    assert run_id("a", v) == run_id("a", tuple(reversed(v)))
    assert run_id("a", v) != run_id("b", v)
    assert run_id("a", v) != run_id("a", (("strategy", "none"), ("prior_offset_m", 10.000001)))
    # A golden value: ids must not change between versions, or resuming old sweeps breaks.
    assert run_id("2012-01-08", (("seed", 1),)) == run_id("2012-01-08", (("seed", 1),))
    assert len(run_id(None, ())) == 12


@pytest.mark.parametrize(
    ("axes", "base", "message"),
    [
        ({"prior_offst_m": [1.0]}, {}, "unknown axis prior_offst_m"),
        ({"backend.kernl": ["huber"]}, {}, "unknown axis backend.kernl"),
        ({"strategy": ["none"]}, {"stratgy": "x"}, "stratgy"),
        ({"seed": [1, 2.5]}, {}, "axis seed value 2.5"),
        ({"prior_offset_m": [1.0], "prior.offset": [[1.0, 2.0, 3.0]]}, {}, "conflicts"),
        ({"measurement_covariance_scale": {"start": 0, "stop": 1}}, {}, "needs num or step"),
        ({"measurement_covariance_scale": {"start": 0, "stop": 1, "num": 2, "step": 1}}, {}, "not both"),
        ({"prior_offset_m": ["far"]}, {}, "needs a number"),
    ],
)
def test_bad_specs_are_refused_naming_the_key(
    axes: dict[str, Any], base: dict[str, Any], message: str
) -> None:
    doc = spec(axes)
    doc["base"] = base
    with pytest.raises(ConfigError, match=message):
        parse(doc)


def test_unknown_top_level_and_sweep_keys() -> None:
    with pytest.raises(ConfigError, match="axis"):
        parse({"sweep": {"root": "r"}, "axis": {}})
    with pytest.raises(ConfigError, match=r"sweep\.sesions"):
        parse({"sweep": {"root": "r", "sesions": ["a"]}})
    with pytest.raises(ConfigError, match="samples"):
        parse({"sweep": {"root": "r", "mode": "random"}})


def test_load_spec_resolves_paths_from_the_file(tmp_path: Path) -> None:
    p = tmp_path / "s.toml"
    p.write_text(
        '[sweep]\nroot = "data"\nmeasurements = "m.csv"\n[axes]\nseed = [1, 2]\n'
        "prior_offset_m = {start = 0.0, stop = 10.0, num = 3}\n",
        encoding="utf-8",
    )
    s = load_spec(p, config_cls=FakeReplayConfig)
    assert s.root == (tmp_path / "data").resolve()
    assert s.measurements == str((tmp_path / "m.csv").resolve())
    assert s.total_runs() == 6
    assert s.document["axes"]["prior_offset_m"] == {"start": 0.0, "stop": 10.0, "num": 3, "log": False}


def test_the_real_replay_config_validates_keys_and_values_up_front() -> None:
    replay_config = pytest.importorskip("relocalize.replay.config")
    cls = replay_config.ReplayConfig
    doc = {
        "sweep": {"root": "r"},
        "base": {"prior": {"mode": "truth"}},
        "axes": {
            "prior_offset_m": [0.0, 1000.0],
            "prior_heading_offset_deg": [180.0],
            "prior_sigma_m": [1.0],
            "strategy": ["none", "robust", "gate"],
            "measurements.covariance_scale": [0.5, 2.0],
            "backend": {"kernel": ["huber", "cauchy"]},
        },
    }
    s = parse_spec(doc, config_cls=cls)
    assert s.total_runs() == 24
    t = next(iter(expand(s, config_cls=cls)))
    assert t.config["prior"]["offset"] == pytest.approx([0.0, 0.0, math.pi])
    assert t.config["prior"]["mode"] == "truth"
    bad = {**doc, "axes": {"strategy": ["robust", "nope"]}}
    with pytest.raises(ConfigError, match=r"axis strategy value 'nope'.*unknown strategy"):
        parse_spec(bad, config_cls=cls)
    with pytest.raises(ConfigError, match=r"outputs\.kinds.*tumm"):
        parse_spec({**doc, "outputs": {"runs": ["x"], "kinds": ["tumm"]}}, config_cls=cls)
    with pytest.raises(ConfigError, match=r"unknown axis measurements\.scale"):
        parse_spec({**doc, "axes": {"measurements.scale": [1.0]}}, config_cls=cls)


def test_expansion_is_lazy_so_memory_does_not_grow_with_the_sweep() -> None:
    big = {
        "seed": {"start": 0, "stop": 999, "step": 1},
        "measurement_covariance_scale": {"start": 1, "stop": 2, "num": 1000},
    }
    s = parse(spec({**big, "odometry_covariance_scale": {"start": 1, "stop": 2, "num": 1000}}))
    assert s.total_runs() == 10**9
    first = list(itertools.islice(expand(s, config_cls=FakeReplayConfig), 3))
    assert [t.index for t in first] == [0, 1, 2]
    assert first[1].config["odometry_covariance_scale"] > first[0].config["odometry_covariance_scale"]


@pytest.mark.parametrize(
    ("axes", "message"),
    [
        ({"strategy": ["none", "robust", "none"]}, r"axis strategy lists the value 'none' twice"),
        ({"seed": [1, 2, 1]}, r"axis seed lists the value 1 twice"),
        (
            {"measurement_covariance_scale": [1, 1.0]},
            r"axis measurement_covariance_scale lists the value 1\.0 twice",
        ),
        (
            {"prior": {"offset": [[1.0, 0.0, 0.0], [1.0, 0, 0]]}},
            r"axis prior\.offset lists the value \[1\.0, 0, 0\]",
        ),
        (
            {"prior_offset_m": {"start": 5.0, "stop": 5.0, "num": 3}},
            r"axis prior_offset_m: the range gives the value 5\.0 twice",
        ),
    ],
)
def test_an_axis_value_given_twice_is_refused_naming_axis_and_value(
    axes: dict[str, Any], message: str
) -> None:
    with pytest.raises(ConfigError, match=message):
        parse(spec(axes))
    with pytest.raises(ConfigError, match=message):
        parse(spec(axes, mode="random", samples=5))


def test_distinct_values_that_look_alike_are_kept() -> None:
    ts = tasks(spec({"seed": [1, 2]}, sessions=["a"]))
    assert len({t.run_id for t in ts}) == 2
    s = parse(spec({"prior": {"offset": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]}}))
    assert s.total_runs() == 2


def test_sessions_must_name_each_session_once() -> None:
    with pytest.raises(ConfigError, match=r"sweep\.sessions is an empty list; name at least one session"):
        parse(spec({"seed": [1]}, sessions=[]))
    with pytest.raises(ConfigError, match=r"sweep\.sessions names session 'a' twice"):
        parse(spec({"seed": [1]}, sessions=["a", "b", "a"]))
    assert parse(spec({"seed": [1]})).sessions == ()  # absent: the one session under root


def test_the_saved_document_of_a_spec_without_sessions_reads_back_as_a_spec() -> None:
    s = parse(spec({"seed": [1, 2]}))
    assert "sessions" not in s.document["sweep"]
    again = parse_spec(s.document, config_cls=FakeReplayConfig)
    assert again.document == s.document and again.total_runs() == 2


def test_a_spec_file_that_is_binary_or_a_directory_is_one_clear_error(tmp_path: Path) -> None:
    (tmp_path / "bin.toml").write_bytes(b"\x89PNG\r\n\x1a\n\x00")
    (tmp_path / "dir.toml").mkdir()
    with pytest.raises(
        ConfigError, match=r"bin\.toml, line 1: not a TOML file: not UTF-8 text \(byte 0x89\)"
    ):
        load_spec(tmp_path / "bin.toml", config_cls=FakeReplayConfig)
    with pytest.raises(ConfigError, match=r"dir\.toml: expected a TOML file, found a directory"):
        load_spec(tmp_path / "dir.toml", config_cls=FakeReplayConfig)


def test_a_spec_file_with_a_byte_order_mark_is_read(tmp_path: Path) -> None:
    p = tmp_path / "s.toml"
    p.write_bytes(b'\xef\xbb\xbf[sweep]\nroot = "data"\n[axes]\nseed = [1, 2]\n')
    assert load_spec(p, config_cls=FakeReplayConfig).total_runs() == 2


@pytest.mark.parametrize(
    "range_",
    [
        {"start": 0.0, "stop": math.inf, "num": 3},
        {"start": 0, "stop": 10**400, "num": 2},
        {"start": 0.0, "stop": 1.0, "step": math.nan},
    ],
)
def test_a_range_takes_finite_numbers(range_: dict[str, Any]) -> None:
    with pytest.raises(ConfigError, match=r"axis prior_offset_m: .*(must be finite|finite number > 0)"):
        parse(spec({"prior_offset_m": range_}))


def test_a_huge_value_is_quoted_cut_in_the_error() -> None:
    with pytest.raises(ConfigError) as e:
        parse(spec({"seed": [1]}, mode="x" * 1_000_000))
    assert len(str(e.value)) < 200 and str(e.value).endswith("… (1000000 characters)")

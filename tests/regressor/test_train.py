"""End-to-end on a tiny world: each head trains, predicts, calibrates and round-trips its checkpoint."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from scipy import stats

from relocalize.errors import ModelError
from relocalize.regressor.calibrate import (
    mixture_log_likelihood,
    mixture_region_levels,
    nees_parts,
    pose_errors,
)
from relocalize.regressor.checkpoint import load_checkpoint, load_model, save_checkpoint
from relocalize.regressor.config import RegressorConfig
from relocalize.regressor.datasets import PoseImageSet
from relocalize.regressor.evaluate import evaluate_model
from relocalize.regressor.heads import PoseRegressor
from relocalize.regressor.predict import mixture_parts_resized, predict_frames, predict_session
from relocalize.regressor.preprocess import load_resized
from relocalize.regressor.train import TrainResult, holdout_split, train_model
from relocalize.types import ImageStream, Odometry, Session

from .conftest import make_set, tiny_config

HEADS = ("fixed", "mc-dropout", "svgp", "heteroscedastic", "mixture")
CPU = torch.device("cpu")


@pytest.fixture(scope="module")
def toy_test() -> PoseImageSet:
    return make_set(96, seed=3, name="toy-test")


#: Two-sided chance that one calibration check below fails for a correctly calibrated model. Each
#: bound is the sampling distribution of its statistic over the calibration and test frames, not a
#: value seen on one machine: another CPU's kernels, another thread count or another torch build send
#: training down another floating-point path to other weights (another seed, in effect), and the
#: statistics a calibration does not target (a mixture's median NEES) move with it.
ALPHA = 1e-4


def head_config(head: str, **train: object) -> RegressorConfig:
    # the classifier head needs more steps than the regressions on this tiny world
    return tiny_config(head, **({"epochs": 40} if head == "mixture" else {}), **train)


@pytest.fixture(scope="module", params=HEADS)
def trained(
    request: pytest.FixtureRequest,
    toy_train: PoseImageSet,
    toy_val: PoseImageSet,
    tmp_path_factory: pytest.TempPathFactory,
) -> tuple[str, Path, TrainResult]:
    head = request.param
    path = tmp_path_factory.mktemp(head) / "model.pt"
    result = train_model(toy_train, toy_val, head_config(head), path, progress=False)
    return head, path, result


def region_hit_range(level: float, n_cal: int, n_test: int, alpha: float = ALPHA) -> tuple[int, int]:
    """The counts of held-out frames (of ``n_test``) inside a region calibrated on ``n_cal`` frames to
    hold ``level``, outside which a calibrated model falls with probability at most ``alpha``.

    The region's true mass is Beta(level·(n_cal + 1), (1 − level)·(n_cal + 1)): exact where the region
    ends at an order statistic of the calibration frames, as the median calibration's does (the k-th
    smallest of n holds Beta(k, n + 1 − k) of the distribution); for a mixture's likelihood fit, the
    spread of a region fitted to the calibration frames. Given that mass the held-out hits are
    binomial, so their count is beta-binomial.
    """
    count = stats.betabinom(n_test, level * (n_cal + 1), (1 - level) * (n_cal + 1))
    return int(count.ppf(alpha / 2)), int(count.isf(alpha / 2))


def check_median_calibrated(error: np.ndarray, covariance: np.ndarray, n_cal: int) -> None:
    """A Gaussian head's median calibration, on held-out frames: the share of NEES below the χ² median.

    ``lo ≤ below ≤ hi`` is the distribution-free band of the median NEES: the χ² median lies between
    the held-out NEES of rank lo and hi + 1 (whatever the NEES's distribution, as long as the
    calibration and held-out frames are drawn alike).
    """
    nees = nees_parts(error, covariance)
    for part, dof in (("position", 2), ("heading", 1)):
        below = int(np.sum(nees[part] <= stats.chi2.ppf(0.5, dof)))
        lo, hi = region_hit_range(0.5, n_cal, error.shape[0])
        assert lo <= below <= hi, (
            f"{part}: {below} of {error.shape[0]} held-out NEES below the χ²_{dof} median "
            f"(median NEES {np.median(nees[part]):.3g}); a calibration on {n_cal} frames gives {lo}..{hi}"
        )


def mixture_of(model: PoseRegressor, config: RegressorConfig, data: PoseImageSet) -> dict[str, object]:
    images = load_resized(data.loader, len(data), config.input)
    parts = mixture_parts_resized(model, images, config.input, device=CPU)
    return {
        "place_logp": parts["place_logp"], "centres": parts["centres"],
        "heading_logp": parts["heading_logp"], "bins": parts["bins"], "truth": data.pose,
        "floor_m2": float(parts["floor_m2"]),
    }  # fmt: skip


def check_mixture_calibrated(
    mixture: dict[str, object], fitted: tuple[float, float, float], n_cal: int
) -> None:
    """A mixture head's likelihood calibration, on held-out frames: what it targets, the mean
    log-likelihood (its gain over the network's own mixture), and the hit rates of its 68/95 % regions.

    Gain bound: fitting k parameters by maximum likelihood on n_cal frames costs k / (2 n_cal) nats per
    held-out frame on average (Takeuchi/AIC), with a χ²_k / (2 n_cal) spread; the gain's held-out mean
    has its own standard error. The position part fits two (place temperature, within-place variance),
    the heading part one (heading temperature).
    """
    z = float(stats.norm.isf(ALPHA))
    calibrated = mixture_log_likelihood(**mixture, calibration=fitted)  # type: ignore[arg-type]
    raw = mixture_log_likelihood(**mixture)  # type: ignore[arg-type]
    for part, k in (("position", 2), ("heading", 1)):
        gain = calibrated[part] - raw[part]
        bound = (k + z * np.sqrt(2 * k)) / (2 * n_cal) + z * gain.std(ddof=1) / np.sqrt(gain.size)
        assert gain.mean() >= -bound, f"{part}: held-out log-likelihood gain {gain.mean():.4f} < −{bound:.4f}"
    # Monte Carlo levels (standard error ≤ 0.008 each) move a count by a frame at most
    levels = mixture_region_levels(**mixture, calibration=fitted)  # type: ignore[arg-type]
    for part, values in levels.items():
        for level in (0.68, 0.95):
            hits = int(np.sum(values <= level))
            lo, hi = region_hit_range(level, n_cal, values.size)
            assert lo <= hits <= hi, (
                f"{part}: {hits} of {values.size} held-out frames inside the {level:.0%} regions, "
                f"expected {lo}..{hi}"
            )


def check_calibrated(path: Path, test: PoseImageSet, n_cal: int) -> None:
    """The statistic each head's calibration targets holds on ``test`` (calibrated on n_cal frames)."""
    model, config = load_model(path)
    if config.model.head == "mixture":
        fitted = tuple(float(v) for v in model.mixture_calibration)
        check_mixture_calibrated(mixture_of(model, config, test), fitted, n_cal)  # type: ignore[arg-type]
    else:
        mean, cov = predict_frames(model, test.loader, len(test), config.input, device=CPU)
        check_median_calibrated(pose_errors(mean, test.pose), cov, n_cal)


def test_head_learns_and_is_calibrated(
    trained: tuple[str, Path, TrainResult], toy_val: PoseImageSet, toy_test: PoseImageSet
) -> None:
    head, path, result = trained
    model, config = load_model(path)
    assert config.model.head == head
    mean, cov = predict_frames(model, toy_test.loader, len(toy_test), config.input, device=CPU)
    err = pose_errors(mean, toy_test.pose)
    # Predicting the centre of the 20 m × 10 m area gives a median error of about 5.5 m.
    assert np.median(np.linalg.norm(err[:, :2], axis=1)) < 2.5
    assert np.degrees(np.median(np.abs(err[:, 2]))) < 25.0
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    check_calibrated(path, toy_test, len(toy_val))
    assert result.calibration[0] > 0 and result.calibration[1] > 0
    assert (result.mixture_calibration is None) == (head != "mixture")
    if head != "fixed":  # per-image covariances differ between images
        assert np.std(np.trace(cov[:, :2, :2], axis1=1, axis2=2)) > 0


def test_the_calibration_checks_catch_a_wrong_calibration(
    trained: tuple[str, Path, TrainResult], toy_val: PoseImageSet, toy_test: PoseImageSet
) -> None:
    head, path, _ = trained
    if head not in ("heteroscedastic", "mixture"):
        pytest.skip("one Gaussian head and the mixture suffice")
    model, config = load_model(path)
    if head == "mixture":
        t_place, t_heading, factor = (float(v) for v in model.mixture_calibration)
        mixture = mixture_of(model, config, toy_test)
        with pytest.raises(AssertionError, match="position"):  # regions 3× too wide, places too even
            check_mixture_calibrated(mixture, (3 * t_place, t_heading, 9 * factor), len(toy_val))
        with pytest.raises(AssertionError, match="heading"):
            check_mixture_calibrated(mixture, (t_place, 4 * t_heading, factor), len(toy_val))
        return
    mean, cov = predict_frames(model, toy_test.loader, len(toy_test), config.input, device=CPU)
    err = pose_errors(mean, toy_test.pose)
    with pytest.raises(AssertionError, match="position"):  # every covariance 4× too large
        check_median_calibrated(err, 4 * cov, len(toy_val))
    # or too small: 6×, since 96 calibration frames put the band's lower end at 22 of 96 held-out frames,
    # and a per-image covariance's NEES has more mass near 0 than χ² (some frames' σ is larger than their
    # error needs), so 4× too small can stay inside it
    with pytest.raises(AssertionError, match="position"):
        check_median_calibrated(err, cov / 6, len(toy_val))


@pytest.mark.slow
@pytest.mark.parametrize("head", HEADS)
def test_calibration_holds_over_seeds(
    head: str, toy_train: PoseImageSet, toy_val: PoseImageSet, toy_test: PoseImageSet, tmp_path: Path
) -> None:
    """The quick suite checks one seed (the ``trained`` fixture's 0); these three more."""
    for seed in (1, 2, 3):
        path = tmp_path / f"seed{seed}.pt"
        train_model(toy_train, toy_val, head_config(head, seed=seed), path, progress=False)
        check_calibrated(path, toy_test, len(toy_val))


def test_checkpoint_round_trip_is_exact(
    trained: tuple[str, Path, TrainResult], toy_test: PoseImageSet
) -> None:
    head, path, _ = trained
    data = torch.load(path, map_location="cpu", weights_only=True)  # no arbitrary unpickling
    assert data["complete"] and data["format"] == "relocalize-regressor"
    model_a, config = load_model(path)
    model_b, _ = load_model(path)
    torch.manual_seed(0)
    a = predict_frames(model_a, toy_test.loader, 16, config.input, device=CPU)
    torch.manual_seed(0)
    b = predict_frames(model_b, toy_test.loader, 16, config.input, device=CPU)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    other = "fixed" if head != "fixed" else "svgp"
    with pytest.raises(ModelError, match="head"):
        load_model(path, expect=tiny_config(other))


def test_evaluation_report(trained: tuple[str, Path, TrainResult], toy_test: PoseImageSet) -> None:
    head, path, _ = trained
    if head not in ("mc-dropout", "svgp"):
        pytest.skip("the report's fields are the same for every head; two suffice")
    report = evaluate_model(path, toy_test, device="cpu", timing_frames=16)
    assert report["frames"] == 96
    assert 0.0 < report["position_error_median_m"] < 2.5
    assert report["calibrated"]["pose_coverage_99"] >= report["calibrated"]["pose_coverage_68"]
    assert report["gamma_shape"] > 0
    assert 0.0 <= report["zscore_percentile_median"] <= 1.0
    assert report["seconds_per_image"] > 0
    if head == "mc-dropout":  # both modes are timed (timings are benchmarks, not test assertions)
        assert report["seconds_per_image_efficient"] > 0 and report["seconds_per_image_full"] > 0


def test_mixture_calibration_is_fitted_by_likelihood_and_can_be_redone(
    trained: tuple[str, Path, TrainResult], toy_val: PoseImageSet, tmp_path: Path
) -> None:
    head, path, result = trained
    if head != "mixture":
        pytest.skip("the likelihood calibration is the mixture head's")
    from scipy import stats

    from relocalize.regressor.calibrate_model import recalibrate
    from relocalize.regressor.ensemble_build import build_ensemble

    model, config = load_model(path)
    fitted = model.mixture_calibration.clone()
    assert config.train.calibration == "auto" and result.calibration == (1.0, 1.0)
    assert not torch.allclose(fitted, torch.ones(3))
    assert result.mixture_calibration is not None
    torch.testing.assert_close(torch.tensor(result.mixture_calibration, dtype=torch.float32), fitted)
    # the median statistic instead: the network's own mixture, scaled to the χ² median
    median_path = tmp_path / "median.pt"
    recalibrate(path, toy_val, median_path, statistic="median")
    median_model, median_config = load_model(median_path)
    assert median_config.train.calibration == "median"
    torch.testing.assert_close(median_model.mixture_calibration, torch.ones(3))
    mean, cov = predict_frames(median_model, toy_val.loader, len(toy_val), config.input, device=CPU)
    nees = nees_parts(pose_errors(mean, toy_val.pose), cov)
    assert np.median(nees["position"]) == pytest.approx(stats.chi2.ppf(0.5, 2), rel=1e-3)
    # and back: the same fit as at the end of training
    again = recalibrate(median_path, toy_val, tmp_path / "again.pt", statistic="likelihood")
    assert again["position"] == 1.0 and again["heading"] == 1.0
    torch.testing.assert_close(
        load_model(tmp_path / "again.pt")[0].mixture_calibration, fitted, rtol=1e-3, atol=0
    )
    # an ensemble of the model with itself is the same mixture, so it fits the same temperatures
    build_ensemble([path, path], toy_val, tmp_path / "twice.pt", device="cpu")
    data = load_checkpoint(tmp_path / "twice.pt")
    torch.testing.assert_close(data["mixture_calibration"], fitted, rtol=1e-3, atol=0)
    # a checkpoint written before the mixture calibration existed reads as the network's own mixture
    data = load_checkpoint(path)
    del data["model_state"]["mixture_calibration"]
    save_checkpoint(tmp_path / "old.pt", data)
    torch.testing.assert_close(load_model(tmp_path / "old.pt")[0].mixture_calibration, torch.ones(3))


def test_resume_continues_the_same_run(
    tmp_path: Path, toy_train: PoseImageSet, toy_val: PoseImageSet
) -> None:
    small_train = toy_train.subset(np.arange(128))
    # A constant rate: with cosine annealing the schedule depends on the planned epochs.
    cfg5 = tiny_config("heteroscedastic", epochs=4, heteroscedastic_warmup_epochs=1, lr_schedule="constant")
    cfg3 = tiny_config("heteroscedastic", epochs=2, heteroscedastic_warmup_epochs=1, lr_schedule="constant")
    straight = train_model(small_train, toy_val, cfg5, tmp_path / "a.pt", progress=False)
    train_model(small_train, toy_val, cfg3, tmp_path / "b.pt", progress=False)
    resumed = train_model(small_train, toy_val, cfg5, tmp_path / "b.pt", resume=True, progress=False)
    assert resumed.epochs_run == straight.epochs_run == 4
    a = load_checkpoint(tmp_path / "a.pt")["last_state"]
    b = load_checkpoint(tmp_path / "b.pt")["last_state"]
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=1e-4, atol=1e-5)
    with pytest.raises(ModelError, match="head"):
        train_model(
            small_train,
            toy_val,
            tiny_config("fixed", epochs=3),
            tmp_path / "b.pt",
            resume=True,
            progress=False,
        )


def test_refuses_foreign_and_unfinished_checkpoints(tmp_path: Path) -> None:
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ModelError, match="not a readable checkpoint"):
        load_model(tmp_path / "junk.pt")
    torch.save({"weights": torch.zeros(2)}, tmp_path / "other.pt")
    with pytest.raises(ModelError, match="not a relocalize"):
        load_model(tmp_path / "other.pt")
    save_checkpoint(
        tmp_path / "partial.pt",
        {"config_json": "{}", "model_state": {}, "num_inducing": 0, "complete": False},
    )
    with pytest.raises(ModelError, match="did not finish"):
        load_model(tmp_path / "partial.pt")


def test_a_calibration_the_head_cannot_take_is_refused_before_training(
    toy_train: PoseImageSet, tmp_path: Path
) -> None:
    from relocalize.errors import ConfigError

    path = tmp_path / "never.pt"
    with pytest.raises(ConfigError, match="likelihood"):
        train_model(toy_train, None, tiny_config("fixed", calibration="likelihood"), path, progress=False)
    assert not path.exists()


def test_holdout_split_keeps_blocks_whole() -> None:
    tr, va = holdout_split(1000, 0.2, block=25, seed=1)
    assert tr.size + va.size == 1000 and np.intersect1d(tr, va).size == 0
    assert 150 <= va.size <= 250
    assert np.all(np.isin(np.unique(va // 25), va // 25)) and set(np.bincount(va // 25)[va // 25]) == {25}


def test_cached_predictions_are_read_back_until_the_checkpoint_changes(
    tmp_path: Path, toy_train: PoseImageSet, toy_val: PoseImageSet, toy_test: PoseImageSet,
    monkeypatch: pytest.MonkeyPatch,
) -> None:  # fmt: skip
    import relocalize.regressor.predict as predict

    path = tmp_path / "m.pt"
    subset = toy_train.subset(np.arange(96))
    train_model(subset, toy_val, tiny_config("fixed", epochs=1), path, progress=False)
    utime = np.arange(len(toy_test), dtype=np.int64) * 200_000 + 5_000_000
    odo = Odometry(utime, np.zeros((len(utime), 3)), "absolute")
    images = {5: ImageStream(utime, 5, toy_test.loader)}
    session = Session("2012-01-08", "NED", {"odometry_100hz": odo}, images=images)
    first = predict.cached_predict_session(session, path, device="cpu")
    assert (tmp_path / "m.pt.cache" / "2012-01-08_cam5.csv").is_file()
    calls: list[int] = []
    real = predict.predict_session

    def counting(*args: object, **kwargs: object) -> object:
        calls.append(1)
        return real(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(predict, "predict_session", counting)
    again = predict.cached_predict_session(session, path, device="cpu")
    assert calls == []  # read from the cache
    np.testing.assert_array_equal(again.utime, first.utime)
    np.testing.assert_allclose(again.pose, first.pose, rtol=0, atol=1e-9)
    np.testing.assert_allclose(again.covariance, first.covariance, rtol=1e-12)
    assert again.name == first.name
    # retrained (another seed): a new checkpoint file, the stale entry is replaced
    train_model(subset, toy_val, tiny_config("fixed", epochs=1, seed=5), path, progress=False)
    third = predict.cached_predict_session(session, path, device="cpu")
    assert calls == [1] and not np.allclose(third.pose, first.pose)


def test_predict_session_gives_measurements(
    tmp_path: Path, toy_train: PoseImageSet, toy_val: PoseImageSet, toy_test: PoseImageSet
) -> None:
    path = tmp_path / "m.pt"
    train_model(
        toy_train.subset(np.arange(96)), toy_val, tiny_config("fixed", epochs=2), path, progress=False
    )
    utime = np.arange(len(toy_test), dtype=np.int64) * 200_000 + 5_000_000
    stream = ImageStream(utime, 5, toy_test.loader)
    odo = Odometry(utime, np.zeros((len(utime), 3)), "absolute")
    session = Session("2012-01-08", "NED", {"odometry_100hz": odo}, images={5: stream})
    meas = predict_session(session, path, batch_size=32, device="cpu")
    assert len(meas) == len(toy_test)
    np.testing.assert_array_equal(meas.utime, utime)
    assert np.all(meas.has_heading) and np.all(np.linalg.eigvalsh(meas.covariance) > 0)
    fixed = load_checkpoint(path)["model_state"]["fixed_covariance"].numpy()
    scales = load_checkpoint(path)["model_state"]["calibration"].numpy()
    s = np.sqrt([scales[0], scales[0], scales[1]])
    np.testing.assert_allclose(meas.covariance[0], fixed * s[:, None] * s[None, :], rtol=1e-5)

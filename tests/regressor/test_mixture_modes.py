"""The mixture head's modes: a place (anchors merged within the mode radius) × a heading cluster, weighted
by the calibrated probabilities, carried through prediction and the ``--model`` cache."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from relocalize.regressor.checkpoint import load_model
from relocalize.regressor.datasets import PoseImageSet
from relocalize.regressor.ensemble import EnsembleRegressor
from relocalize.regressor.heads import (
    MIXTURE_MAX_MODES,
    heading_clusters,
    mixture_gaussian,
    mixture_modes,
)
from relocalize.regressor.predict import (
    cached_predict_session,
    modes_table,
    predict_resized_modes,
    predict_session,
)
from relocalize.regressor.preprocess import load_resized
from relocalize.regressor.train import train_model
from relocalize.types import ImageStream, Odometry, Session

from .conftest import make_set, render, tiny_config

CPU = torch.device("cpu")
H = 24
BINS = (torch.arange(H) + 0.5) * (2 * math.pi / H) - math.pi


#: Modes asked of a mixture model in these tests (the usual K; the default is none).
K = MIXTURE_MAX_MODES


def _parts(
    place_p: dict[int, float], centres: torch.Tensor, heading: torch.Tensor
) -> dict[str, torch.Tensor]:
    logits = torch.full((1, centres.shape[0]), -30.0)
    for k, p in place_p.items():
        logits[0, k] = math.log(p)
    return {
        "place_logp": torch.log_softmax(logits, dim=1),
        "centres": centres[None].clone(),
        "heading_logp": torch.log_softmax(heading[None], dim=1),
    }


def _peaks(*thetas: float, width: float = 0.05) -> torch.Tensor:
    """Bin scores whose probability is a mixture of narrow bumps at ``thetas`` (rad)."""
    d = torch.stack([torch.atan2(torch.sin(BINS - t), torch.cos(BINS - t)) for t in thetas])
    return torch.logsumexp(-(d**2) / (2 * width), dim=0)


def _modes(parts: dict[str, torch.Tensor], **kw: object) -> tuple[torch.Tensor, ...]:
    calibration = torch.ones(3)
    return mixture_modes(
        parts["place_logp"], parts["centres"], parts["heading_logp"], BINS, 5.0, 1.0, calibration, **kw
    )  # type: ignore[arg-type]


CENTRES = torch.tensor([[0.0, 0.0], [2.0, 0.0], [80.0, 40.0], [-50.0, 10.0], [30.0, -30.0]])


def test_two_places_give_two_modes_and_near_anchors_merge() -> None:
    parts = _parts({0: 0.35, 1: 0.15, 2: 0.45, 3: 0.05}, CENTRES, _peaks(0.4))
    weight, pose, cov = _modes(parts)
    # anchors 0 and 1 (2 m apart, within 5 m) are one place of 0.5, then anchor 2 (0.45), anchor 3 (0.05)
    w = weight[0].numpy()
    assert w[0] + w[1] + w[2] <= 1 + 1e-12 and w[3] == 0.0
    np.testing.assert_allclose(w[:3] / w[:3].sum(), [0.5, 0.45, 0.05], atol=1e-6)
    np.testing.assert_allclose(pose[0, 0, :2].numpy(), [0.6, 0.0], atol=1e-6)  # 0.35·0 + 0.15·2 over 0.5
    np.testing.assert_allclose(pose[0, 1, :2].numpy(), [80.0, 40.0], atol=1e-6)
    assert abs(float(pose[0, 0, 2]) - 0.4) < 2 * math.pi / H
    # the merged place's position variance: the within-place variance (1 m²) plus its anchors' spread
    spread = (0.35 * 0.6**2 + 0.15 * 1.4**2) / 0.5
    np.testing.assert_allclose(cov[0, 0, 0, 0].item(), 1.0 + spread, rtol=1e-6)
    np.testing.assert_allclose(cov[0, 1, :2, :2].numpy(), np.eye(2), atol=1e-9)
    assert cov[0, 0, 0, 2] == 0 and cov[0, 0, 2, 2] > 0
    # the top mode is the place the Gaussian summary chose
    mean, _ = mixture_gaussian(
        parts["place_logp"], parts["centres"], parts["heading_logp"], BINS, 5.0, 1.0, torch.ones(3)
    )
    np.testing.assert_allclose(pose[0, 0, :2].numpy(), mean[0, :2].numpy(), atol=1e-5)


def test_two_headings_at_one_place_give_two_modes_and_light_modes_fold_into_the_null() -> None:
    heading = torch.logsumexp(torch.stack([_peaks(0.0), _peaks(math.pi) + math.log(0.3)]), dim=0)
    parts = _parts({0: 0.97, 4: 0.03}, CENTRES, heading)
    weight, pose, _ = _modes(parts, min_weight=0.05)
    w = weight[0].numpy()
    assert w[0] > w[1] > 0.05 and w[2] == w[3] == 0.0  # the place of 0.03 is too light for either heading
    np.testing.assert_allclose(w[1] / w[0], 0.3, rtol=1e-3)
    np.testing.assert_allclose(pose[0, 0, :2].numpy(), pose[0, 1, :2].numpy())
    assert abs(abs(float(pose[0, 0, 2] - pose[0, 1, 2])) - math.pi) < 2 * math.pi / H
    # a flat image: no mode reaches the threshold, the most probable one is still kept
    flat = _parts({k: 0.2 for k in range(5)}, CENTRES, torch.zeros(H))
    assert (_modes(flat, min_weight=0.5)[0][0] > 0).tolist() == [True, False, False, False]


def test_heading_clusters_are_the_basins_of_the_peaks() -> None:
    q = torch.softmax(_peaks(-2.0, 1.0)[None].double(), dim=1)
    weight, theta, variance = heading_clusters(q, BINS.double(), 4)
    np.testing.assert_allclose(weight[0, :2].sum().item(), 1.0, rtol=1e-9)
    assert weight[0, 2] == 0 and sorted(round(float(t), 1) for t in theta[0, :2]) == [-2.0, 1.0]
    assert torch.all(variance[0, :2] >= (2 * math.pi / H) ** 2 / 12)


@pytest.fixture(scope="module")
def mixture_model(
    tmp_path_factory: pytest.TempPathFactory, toy_train: PoseImageSet, toy_val: PoseImageSet
) -> Path:
    path = tmp_path_factory.mktemp("mixture") / "m.pt"
    train_model(toy_train, toy_val, tiny_config("mixture", epochs=25), path, progress=False)
    return path


@pytest.fixture(scope="module")
def toy_test() -> PoseImageSet:
    return make_set(64, seed=3, name="toy-test")


def _session(data: PoseImageSet) -> Session:
    utime = np.arange(len(data), dtype=np.int64) * 200_000 + 5_000_000
    odo = Odometry(utime, np.zeros((len(utime), 3)), "absolute")
    return Session(
        "2012-01-08", "NED", {"odometry_100hz": odo}, images={5: ImageStream(utime, 5, data.loader)}
    )


def test_a_trained_mixture_emits_weighted_modes_led_by_its_predicted_place(
    mixture_model: Path, toy_test: PoseImageSet
) -> None:
    model, config = load_model(mixture_model)
    images = load_resized(toy_test.loader, len(toy_test), config.input)
    mean, _, modes = predict_resized_modes(model, images, config.input, device=CPU)
    assert modes is not None
    weight, pose, mode_cov = modes
    assert weight.shape == (len(toy_test), 4)
    assert np.all(weight[:, 0] > 0) and np.all(weight.sum(axis=1) <= 1 + 1e-12)
    assert np.all(np.diff(weight, axis=1) <= 0)  # most probable first, absent modes (0) last
    assert np.all(np.linalg.eigvalsh(mode_cov[weight > 0]) > 0)
    dominant = weight[:, 0] > 0.5
    assert dominant.sum() >= len(toy_test) // 4
    np.testing.assert_allclose(pose[dominant, 0, :2], mean[dominant, :2], atol=1e-3)
    # most frames' top mode is near the truth (the toy world is 20 m × 10 m)
    err = np.linalg.norm(pose[:, 0, :2] - toy_test.pose[:, :2], axis=1)
    assert np.median(err) < 3.0
    # an ensemble of the model with itself, with its calibration, pools into the same modes
    ens = EnsembleRegressor([model, model])
    ens.mixture_calibration.copy_(model.mixture_calibration)
    _, _, same = predict_resized_modes(ens, images, config.input, device=CPU)
    assert same is not None
    np.testing.assert_allclose(same[0], weight, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(same[1][weight > 0], pose[weight > 0], atol=1e-4)


def _look_alike_set(n: int, seed: int) -> PoseImageSet:
    """Frames of a world whose places 10 m apart in x look the same: (x, y, θ) and (x + 10, y, θ) give
    one image, so an image fits two places."""
    rng = np.random.default_rng(seed)
    pose = np.column_stack([rng.uniform(0, 20, n), rng.uniform(0, 10, n), rng.uniform(-np.pi, np.pi, n)])
    seen = pose.copy()
    seen[:, 0] = np.mod(seen[:, 0], 10.0) * 2.0
    images = render(seen, rng)
    utime = np.arange(n, dtype=np.int64) * 100_000 + 1_000_000
    return PoseImageSet(name="look-alike", loader=lambda i: images[i], pose=pose, utime=utime)


def test_an_image_of_two_look_alike_places_gives_a_mode_at_each(tmp_path: Path) -> None:
    path = tmp_path / "look-alike.pt"
    config = tiny_config("mixture", epochs=25)
    train_model(_look_alike_set(320, 11), _look_alike_set(96, 12), config, path, progress=False)
    model, config = load_model(path)
    test = _look_alike_set(48, 13)
    images = load_resized(test.loader, len(test), config.input)
    _, _, modes = predict_resized_modes(model, images, config.input, device=CPU, min_mode_weight=0.05)
    assert modes is not None
    weight, pose, _ = modes
    hits = 0
    for i in range(len(test)):
        places = pose[i, weight[i] > 0, :2]
        twin = test.pose[i, :2] + (10.0 if test.pose[i, 0] < 10 else -10.0, 0.0)
        near = [np.min(np.linalg.norm(places - t, axis=1)) for t in (test.pose[i, :2], twin)]
        hits += max(near) < 4.0  # the twins are 10 m apart: one mode cannot be near both
        assert weight[i].sum() <= 1 + 1e-12
    assert hits >= len(test) // 2, hits  # 33 of 48 on the machine this was written on


def test_predicted_measurements_carry_their_modes_through_the_cache(
    tmp_path: Path, mixture_model: Path, toy_test: PoseImageSet, monkeypatch: pytest.MonkeyPatch
) -> None:
    import relocalize.regressor.predict as predict

    session = _session(toy_test)
    meas = predict_session(session, mixture_model, device="cpu", max_modes=K)
    assert meas.modes is not None and np.all(meas.modes.count(len(meas)) >= 1)
    # by default a mixture model gives its top MIXTURE_MAX_MODES modes; 0 asks for the single Gaussian
    default = predict_session(session, mixture_model, device="cpu")
    assert default.modes is not None and default.modes.count(len(default)).max() <= MIXTURE_MAX_MODES
    assert predict_session(session, mixture_model, device="cpu", max_modes=0).modes is None
    cache = tmp_path / "cache"
    first = cached_predict_session(session, mixture_model, cache_dir=cache, device="cpu", max_modes=K)
    assert (cache / "2012-01-08_cam5.modes.csv").is_file()
    calls: list[int] = []
    real = predict.predict_session

    def counting(*args: object, **kwargs: object) -> object:
        calls.append(1)
        return real(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(predict, "predict_session", counting)
    again = cached_predict_session(session, mixture_model, cache_dir=cache, device="cpu", max_modes=K)
    assert calls == [] and again.modes is not None and first.modes is not None
    for key in ("row", "mode", "weight", "pose", "covariance"):
        np.testing.assert_array_equal(getattr(again.modes, key), getattr(first.modes, key))
    np.testing.assert_allclose(first.modes.weight, meas.modes.weight, rtol=1e-12)
    # an entry of the format before modes (no "format" in its key) is predicted again, not read modeless
    meta = cache / "2012-01-08_cam5.json"
    key = json.loads(meta.read_text(encoding="utf-8"))
    meta.write_text(json.dumps({k: v for k, v in key.items() if k != "format"}), encoding="utf-8")
    (cache / "2012-01-08_cam5.modes.csv").unlink()
    third = cached_predict_session(session, mixture_model, cache_dir=cache, device="cpu", max_modes=K)
    assert calls == [1] and third.modes is not None
    # a modes file lost from a current entry is noticed too
    (cache / "2012-01-08_cam5.modes.csv").unlink()
    cached_predict_session(session, mixture_model, cache_dir=cache, device="cpu", max_modes=K)
    assert calls == [1, 1]


def test_a_gaussian_head_emits_no_modes(
    tmp_path: Path, toy_train: PoseImageSet, toy_val: PoseImageSet
) -> None:
    path = tmp_path / "fixed.pt"
    train_model(
        toy_train.subset(np.arange(96)), toy_val, tiny_config("fixed", epochs=1), path, progress=False
    )
    meas = predict_session(_session(make_set(8, seed=4)), path, device="cpu", max_modes=K)
    assert meas.modes is None


def test_modes_table_drops_the_padding() -> None:
    weight = np.array([[0.7, 0.2, 0.0], [1.0, 0.0, 0.0]])
    pose = np.arange(18, dtype=float).reshape(2, 3, 3)
    cov = np.tile(np.eye(3), (2, 3, 1, 1))
    table = modes_table((weight, pose, cov))
    assert table.row.tolist() == [0, 0, 1] and table.mode.tolist() == [0, 1, 0]
    np.testing.assert_array_equal(table.pose, pose[[0, 0, 1], [0, 1, 0]])

"""Spatial-LSTM backbones (``<name>-lstm``, Walch et al. 2017): the grid, the four directions, the
stem / tail split, every head, checkpoints, training and the train command."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from relocalize.cli import main
from relocalize.errors import ModelError
from relocalize.io.nclt import write_session
from relocalize.regressor.backbones import SpatialLSTM, SwitchDropout, build_backbone, lstm_grid
from relocalize.regressor.checkpoint import load_model, read_config
from relocalize.regressor.config import HEADS, ModelConfig, RegressorConfig
from relocalize.regressor.datasets import PoseImageSet
from relocalize.regressor.heads import PoseRegressor
from relocalize.regressor.predict import predict_frames
from relocalize.regressor.train import train_model
from relocalize.types import ImageStream, Odometry, PoseSeries, Session

from .conftest import HEIGHT, WIDTH, make_set, tiny_config

CPU = torch.device("cpu")


def lstm_config(head: str, *, hidden: int = 8, **train: object) -> RegressorConfig:
    """The tests' tiny configuration with the small CNN's spatial-LSTM variant (64 features, 4 × 16)."""
    cfg = tiny_config(head, **train)
    model = dataclasses.replace(cfg.model, backbone="small-lstm", lstm_hidden=hidden)
    return dataclasses.replace(cfg, model=model)


def lstm_cell_by_hand(lstm: torch.nn.LSTM, steps: list[torch.Tensor]) -> torch.Tensor:
    """The final hidden state of one-layer ``lstm`` fed ``steps`` (each (B, input)) in the given order,
    from its weights and the LSTM equations (gates i, f, g, o), not from nn.LSTM's own loop."""
    w_ih, w_hh = lstm.weight_ih_l0, lstm.weight_hh_l0
    bias = lstm.bias_ih_l0 + lstm.bias_hh_l0
    h = torch.zeros(steps[0].shape[0], lstm.hidden_size, dtype=steps[0].dtype)
    c = torch.zeros_like(h)
    for x in steps:
        i, f, g, o = (x @ w_ih.T + h @ w_hh.T + bias).chunk(4, dim=1)
        c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
        h = torch.sigmoid(o) * torch.tanh(c)
    return h


def test_the_grid_is_walchs_for_2048_features_and_must_divide() -> None:
    assert lstm_grid(2048, 0) == (32, 64)
    assert lstm_grid(256, 0) == (8, 32)
    assert lstm_grid(64, 0) == (4, 16)
    assert lstm_grid(64, 8) == (8, 8)
    with pytest.raises(ModelError, match="lstm_grid_rows"):
        lstm_grid(64, 5)
    with pytest.raises(ModelError, match="lstm_hidden"):
        build_backbone(ModelConfig(backbone="small-lstm", width=8, feature_dim=64, lstm_hidden=0))


def test_small_lstm_backbone_keeps_the_split_and_gives_four_hidden_states() -> None:
    torch.manual_seed(0)
    backbone = build_backbone(ModelConfig(backbone="small-lstm", width=8, feature_dim=64, lstm_hidden=8))
    plain = build_backbone(ModelConfig(backbone="small", width=8, feature_dim=64))
    backbone.eval()
    lstm = backbone.tail[-1]
    assert isinstance(lstm, SpatialLSTM) and (lstm.rows, lstm.cols) == (4, 16)
    assert backbone.feature_dim == 32
    # the plain small CNN's tail, then the LSTMs: dropout first in the tail and right before the LSTMs
    assert [type(m) for m in backbone.tail[:-1]] == [type(m) for m in plain.tail]
    assert isinstance(backbone.tail[0], SwitchDropout) and isinstance(backbone.tail[-2], SwitchDropout)
    assert not any(isinstance(m, SwitchDropout) for m in backbone.stem.modules())
    x = torch.randn(3, 3, HEIGHT, WIDTH)
    with torch.no_grad():
        feat = backbone(x)
        assert feat.shape == (3, 32)
        torch.testing.assert_close(backbone.tail(backbone.stem(x)), feat)
        # the LSTMs' input is the plain tail's output, whatever the hidden size
        before = backbone.tail[:-1](backbone.stem(x))
        assert before.shape == (3, 64)
        torch.testing.assert_close(lstm(before), feat)
    hidden = build_backbone(ModelConfig(backbone="small-lstm", width=8, feature_dim=64, lstm_hidden=5))
    assert hidden.feature_dim == 20 and hidden(x).shape == (3, 20)


@pytest.mark.parametrize("name", ["resnet18-lstm", "vgg16-lstm", "googlenet-lstm"])
def test_torchvision_lstm_backbones(name: str) -> None:
    try:
        import torchvision  # noqa: F401
    except Exception:  # not installed, or built for another torch
        pytest.skip("torchvision is not usable here; run by make test-vision")
    torch.manual_seed(0)
    config = ModelConfig(backbone=name, feature_dim=32, lstm_hidden=4)  # type: ignore[arg-type]
    backbone = build_backbone(config).eval()
    assert backbone.feature_dim == 16 and isinstance(backbone.tail[-1], SpatialLSTM)
    x = torch.randn(2, 3, 64, 64)
    with torch.no_grad():
        feat = backbone(x)
        torch.testing.assert_close(backbone.tail(backbone.stem(x)), feat)
    assert feat.shape == (2, 16)


def test_each_lstm_reads_the_grid_in_its_own_order() -> None:
    torch.manual_seed(1)
    rows, cols, hidden = 3, 5, 4
    module = SpatialLSTM(rows, cols, hidden).double()
    features = torch.randn(2, rows * cols, dtype=torch.float64)
    grid = features.reshape(2, rows, cols)  # grid[:, r, c] = features[:, r·cols + c]
    columns = [grid[:, :, c] for c in range(cols)]
    row_list = [grid[:, r, :] for r in range(rows)]
    with torch.no_grad():
        out = module(features)
        expected = torch.cat(
            [
                lstm_cell_by_hand(module.left_to_right, columns),
                lstm_cell_by_hand(module.right_to_left, columns[::-1]),
                lstm_cell_by_hand(module.top_to_bottom, row_list),
                lstm_cell_by_hand(module.bottom_to_top, row_list[::-1]),
            ],
            dim=1,
        )
    assert out.shape == (2, 4 * hidden)
    torch.testing.assert_close(out, expected, atol=1e-12, rtol=0)


def test_opposite_directions_differ_and_swap_on_a_mirrored_grid() -> None:
    torch.manual_seed(2)
    rows, cols, h = 4, 6, 3
    module = SpatialLSTM(rows, cols, h).double()
    # the same weights in both directions of each axis: what is left is the order of the sequence
    module.right_to_left.load_state_dict(module.left_to_right.state_dict())
    module.bottom_to_top.load_state_dict(module.top_to_bottom.state_dict())
    features = torch.randn(5, rows * cols, dtype=torch.float64)
    grid = features.reshape(5, rows, cols)
    mirrored_lr = grid.flip(2).reshape(5, -1)
    mirrored_ud = grid.flip(1).reshape(5, -1)
    with torch.no_grad():
        lr, rl, tb, bt = module(features).split(h, dim=1)
        m_lr, m_rl, m_tb, m_bt = module(mirrored_lr).split(h, dim=1)
        u_lr, u_rl, u_tb, u_bt = module(mirrored_ud).split(h, dim=1)
    assert float((lr - rl).abs().min()) > 1e-6 and float((tb - bt).abs().min()) > 1e-6
    torch.testing.assert_close(m_lr, rl)
    torch.testing.assert_close(m_rl, lr)
    # a mirror left↔right changes every row
    assert float((m_tb - tb).abs().max()) > 1e-6 and float((m_bt - bt).abs().max()) > 1e-6
    torch.testing.assert_close(u_tb, bt)
    torch.testing.assert_close(u_bt, tb)
    # a mirror top↔bottom changes every column
    assert float((u_lr - lr).abs().max()) > 1e-6 and float((u_rl - rl).abs().max()) > 1e-6


def test_gradient_reaches_the_stem_through_the_lstms() -> None:
    torch.manual_seed(3)
    model = PoseRegressor(lstm_config("fixed"), num_inducing=8).train()
    x = torch.randn(4, 3, HEIGHT, WIDTH)
    model(x)["out4"].square().sum().backward()
    first_conv = model.backbone.stem[0][0].weight
    assert first_conv.grad is not None and float(first_conv.grad.abs().sum()) > 0
    lstm = model.backbone.tail[-1]
    for name in ("left_to_right", "right_to_left", "top_to_bottom", "bottom_to_top"):
        grad = getattr(lstm, name).weight_ih_l0.grad
        assert grad is not None and float(grad.abs().sum()) > 0, name


@pytest.fixture(scope="module")
def small_sets(toy_train: PoseImageSet, toy_val: PoseImageSet) -> tuple[PoseImageSet, PoseImageSet]:
    return toy_train.subset(np.arange(96)), toy_val.subset(np.arange(48))


@pytest.mark.parametrize("head", HEADS)
def test_every_head_trains_and_its_checkpoint_predicts_the_same(
    head: str, small_sets: tuple[PoseImageSet, PoseImageSet], tmp_path: Path
) -> None:
    train, val = small_sets
    path = tmp_path / "model.pt"
    config = lstm_config(head, epochs=2)
    result = train_model(train, val, config, path, progress=False)
    assert all(np.isfinite(h["loss"]) for h in result.history)
    data = torch.load(path, map_location="cpu", weights_only=True)
    assert "backbone.tail.7.left_to_right.weight_ih_l0" in data["model_state"]
    assert read_config(path).model == config.model
    model_a, cfg = load_model(path)
    model_b, _ = load_model(path, expect=config)
    torch.manual_seed(0)
    a = predict_frames(model_a, val.loader, 16, cfg.input, device=CPU)
    torch.manual_seed(0)
    b = predict_frames(model_b, val.loader, 16, cfg.input, device=CPU)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert np.all(np.isfinite(a[1])) and np.all(np.linalg.eigvalsh(a[1]) > 0)
    with pytest.raises(ModelError, match="backbone"):
        load_model(path, expect=tiny_config(head))  # the plain small CNN


def test_mc_dropout_modes_agree_with_the_lstms() -> None:
    torch.manual_seed(4)
    x = torch.randn(3, 3, HEIGHT, WIDTH)
    cfg = lstm_config("mc-dropout")
    without = PoseRegressor(
        dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, dropout=0.0)), num_inducing=8
    ).eval()
    m_full, c_full = without.distribution(x, "full")
    m_eff, c_eff = without.distribution(x, "efficient")
    torch.testing.assert_close(m_full, m_eff, atol=1e-5, rtol=1e-5)
    assert float(c_full.abs().max()) < 1e-8 and float(c_eff.abs().max()) < 1e-8
    torch.manual_seed(5)
    model = PoseRegressor(
        dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, dropout=0.3)), num_inducing=8
    ).eval()
    model.mc_samples = 200  # three images in one chunk (MC_CHUNK_IMAGES)
    calls = {"stem": 0}
    model.backbone.stem.register_forward_hook(lambda *_: calls.__setitem__("stem", calls["stem"] + 1))
    torch.manual_seed(6)
    m_eff, c_eff = model.distribution(x, "efficient")
    assert calls["stem"] == 1  # the trunk ran once for all samples
    torch.manual_seed(7)
    m_full, c_full = model.distribution(x, "full")
    assert float(torch.linalg.eigvalsh(c_eff).min()) > 0
    # the two modes sample the same dropout masks' distribution: means within 5 standard errors, and
    # spreads of the same size
    diff = m_full - m_eff
    diff[:, 2] = torch.atan2(torch.sin(diff[:, 2]), torch.cos(diff[:, 2]))
    var = torch.diagonal(c_full + c_eff, dim1=1, dim2=2) / model.mc_samples
    assert float((diff.abs() / var.sqrt()).max()) < 5.0
    ratio = torch.diagonal(c_full, dim1=1, dim2=2) / torch.diagonal(c_eff, dim1=1, dim2=2)
    assert float(ratio.min()) > 0.5 and float(ratio.max()) < 2.0  # ≈ 5 standard errors of a ratio


def test_tiny_training_lowers_the_loss_and_the_error(
    toy_train: PoseImageSet, toy_val: PoseImageSet, tmp_path: Path
) -> None:
    result = train_model(
        toy_train, toy_val, lstm_config("fixed", epochs=8), tmp_path / "m.pt", progress=False
    )
    first, last = result.history[0], result.history[-1]
    assert last["loss"] < 0.5 * first["loss"]
    best = result.history[result.best_epoch]
    # the toy area is 20 m × 10 m: a guess of its centre is ≈ 4.6 m off in the median
    assert best["val_median_position_m"] < 3.0
    assert best["val_median_position_m"] < first["val_median_position_m"]


def write_root(root: Path, date: str, seed: int, n: int = 48) -> None:
    """One NCLT-layout session of the toy world: frames at 5 Hz, ground truth at 10 Hz."""
    data = make_set(n, seed)
    utime = np.arange(n, dtype=np.int64) * 200_000 + 1_000_000
    gt_t = np.arange(0, n * 2 + 4, dtype=np.int64) * 100_000 + 900_000
    idx = np.clip((gt_t - 1_000_000) // 200_000, 0, n - 1)
    gt = PoseSeries(gt_t, data.pose[idx])
    odo = Odometry(gt_t, np.zeros((gt_t.size, 3)), "absolute")
    images = ImageStream(utime, 5, data.loader)
    write_session(root, Session(date, "NED", {"odometry_100hz": odo}, groundtruth=gt, images={5: images}))


def test_train_command_selects_the_lstm_backbone(tmp_path: Path) -> None:
    root = tmp_path / "root"
    write_root(root, "2012-01-08", seed=1)
    write_root(root, "2012-01-15", seed=2)
    ckpt = tmp_path / "model.pt"
    tiny = ["input.per_image_normalisation=false", f"input.resize_short={HEIGHT}",
            f"input.crop_height={HEIGHT}", f"input.crop_width={WIDTH}", "model.width=8",
            "model.feature_dim=32", "model.lstm_hidden=6", "model.lstm_grid_rows=2", "train.epochs=1",
            "train.batch_size=32"]  # fmt: skip
    args = ["-q", "train", str(root), "--sessions", "2012-01-08", "--val-sessions", "2012-01-15",
            "--backbone", "small-lstm", "--head", "mc-dropout", "--device", "cpu", "--no-progress",
            "--out", str(ckpt), *[a for kv in tiny for a in ("--set", kv)]]  # fmt: skip
    assert main(args) == 0
    model, config = load_model(ckpt)
    assert config.model.backbone == "small-lstm" and config.model.lstm_hidden == 6
    lstm = model.backbone.tail[-1]
    assert isinstance(lstm, SpatialLSTM) and (lstm.rows, lstm.cols, lstm.hidden) == (2, 16, 6)
    assert 'backbone = "small-lstm"' in ckpt.with_suffix(".config.toml").read_text()
    assert main([*args[:-2], "--set", "model.lstm_grid_rows=5"]) == 2  # 5 rows do not divide 32

"""End-to-end on the synthetic world (``make test-e2e``): a short session, the small CNN, held-out blocks."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from relocalize.regressor.calibrate import pose_errors
from relocalize.regressor.config import InputConfig, ModelConfig, RegressorConfig, TrainConfig
from relocalize.regressor.datasets import from_session
from relocalize.regressor.predict import predict_frames
from relocalize.regressor.train import holdout_split, train_model

pytestmark = pytest.mark.slow


def test_small_cnn_localizes_held_out_frames_of_a_synthetic_session(tmp_path: Path) -> None:
    from relocalize.synth.config import SynthConfig
    from relocalize.synth.session import make_session
    from relocalize.synth.world import make_world

    cfg = SynthConfig()
    cfg = dataclasses.replace(cfg, route=dataclasses.replace(cfg.route, duration_s=240.0))
    world = make_world(cfg.world, seed=0)
    data = from_session(make_session(world, "2012-01-08", cfg, seed=0, measurements=False))
    train_idx, test_idx = holdout_split(len(data), 0.15, seed=1)
    config = RegressorConfig(
        input=InputConfig(resize_short=32, crop_height=32, crop_width=128),
        model=ModelConfig(head="fixed"),
        train=TrainConfig(epochs=15, device="cpu", patience=15),
    )
    torch.set_num_threads(2)
    train_model(data.subset(train_idx), None, config, tmp_path / "m.pt", progress=False)
    from relocalize.regressor.checkpoint import load_model

    model, cfg_loaded = load_model(tmp_path / "m.pt")
    test = data.subset(test_idx)
    mean, _ = predict_frames(model, test.loader, len(test), cfg_loaded.input, device=torch.device("cpu"))
    err = pose_errors(mean, test.pose)
    spread = np.median(np.linalg.norm(test.pose[:, :2] - data.pose[:, :2].mean(axis=0), axis=1))
    # Held-out blocks of the same session: well below the error of predicting the route's centre.
    assert np.median(np.linalg.norm(err[:, :2], axis=1)) < 0.5 * spread
    assert np.degrees(np.median(np.abs(err[:, 2]))) < 30.0

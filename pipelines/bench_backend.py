"""Back-end benchmark: a 20,000-frame replay with 100 Hz odometry (≈ 400,000 increments).

Measures, on one core:

- odometry accumulation (vectorised, relocalize.odometry.accumulate);
- the online part: frames per second with the marginal covariance of the newest pose read after every
  update, and the per-update latency over the session (p99 of the last 1,000 updates against the p99 of
  updates 1,000–2,000: flat means ≤ 1.5×);
- the final whole-session smoothing;
- writing the outputs (TUM, estimates, metrics), separately;
- in the same run, gtsam's own ``IncrementalFixedLagSmoother`` on the same frames (the same lag, one
  compiled between and prior factor per frame — the measurement's single Gaussian, no gate, no kernel —,
  the newest estimate and marginal read after every update): the reference the frames/s target is a
  ratio to (this back end ≥ 0.8× of it), since machines differ;
- in the same run, a straightforward Python implementation of PoseNet++'s loop (one gtsam compose per
  odometry increment, covariances summed, plain iSAM2, the full estimate read back every frame) on the
  first ``--compare-frames`` frames, against this back end on the same frames.

With ``--accuracy`` it instead compares the outlier-handling strategies and kernels (mean position
error, online / smoothed) on real NCLT data (the 2012-01-08 fixture, as pipelines/nclt_fixture.py), on a
realistic synthetic regressor (relocalize.synth, full pose and position-only) and on this benchmark's
calibrated drive — the measurements behind the choice of the default (docs/backend.md).

Usage::

    OMP_NUM_THREADS=1 .venv/bin/python pipelines/bench_backend.py [--frames 20000] [--compare-frames 5000]
    OMP_NUM_THREADS=1 .venv/bin/python pipelines/bench_backend.py --accuracy
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import os
import platform
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from relocalize.backend import DEFAULT_STRATEGY, Backend, BackendConfig, InitialPrior, resolve_backend
from relocalize.backend.kidnap import FrameModes
from relocalize.config import from_dict, resolve, to_dict
from relocalize.geometry import compose, covariance_world_to_body, wrap_angle
from relocalize.io.atomic import write_text_atomic
from relocalize.odometry import AccumulatorConfig, RelativePoses, accumulate
from relocalize.provenance import write_run_record
from relocalize.replay import ReplayConfig, replay, write_outputs
from relocalize.types import MeasurementModes, Measurements, Odometry, PoseSeries, Session

logger = logging.getLogger("bench_backend")

ODOMETRY_HZ = 100
STEPS_PER_FRAME = 20  # 5 Hz frames
#: Leaves the hybrid smoother's discrete tree is pruned to after every update (the comparison's).
HYBRID_MAX_LEAVES = 10
#: A mode whose marginal passes this is fixed by the hybrid smoother (its choice made final).
HYBRID_MARGINAL_THRESHOLD = 0.99


@dataclass(frozen=True)
class Workload:
    session: Session
    measurements: Measurements


def make_workload(frames: int, seed: int, modes: int = 1) -> Workload:
    """A long drive: 100 Hz relative odometry with per-step covariance, full-pose measurements at 5 Hz
    (σ 2 m, 0.05 rad, 5 % gross outliers). With ``modes`` K > 1 each measurement carries K modes: itself
    (weight 0.6) and K − 1 look-alike places 40–120 m off moving with the robot (σ 2 m, weights
    0.3 / (K − 1))."""
    rng = np.random.default_rng(seed)
    n = frames * STEPS_PER_FRAME + 1
    dt = 1.0 / ODOMETRY_HZ
    speed = 1.5 + 0.5 * np.sin(np.arange(n) / 3000.0)
    omega = 0.3 * np.sin(np.arange(n) / 700.0) + 0.05 * np.sin(np.arange(n) / 97.0)
    inc_true = np.stack([speed * dt, np.zeros(n), omega * dt], axis=1)
    step_sigmas = np.array([0.01 * np.sqrt(dt), 0.005 * np.sqrt(dt), 0.002 * np.sqrt(dt)])
    inc = inc_true + rng.standard_normal((n, 3)) * step_sigmas
    step_cov = np.broadcast_to(np.diag(step_sigmas**2), (n, 3, 3)).copy()
    utime = (1_000_000_000 + np.arange(n) * (1_000_000 // ODOMETRY_HZ)).astype(np.int64)
    truth = np.zeros((n, 3))
    # Integrated in blocks with the vectorised SE(2) composition would be faster; this is setup, untimed.
    for k in range(1, n):
        truth[k] = compose(truth[k - 1], inc_true[k])
    odometry = Odometry(utime, inc, "relative", step_cov, covariance_source="per-step", name="odometry_rel")
    idx = np.arange(1, frames + 1) * STEPS_PER_FRAME
    meas_cov = np.broadcast_to(np.diag([4.0, 4.0, 0.05**2]), (frames, 3, 3)).copy()
    meas = truth[idx] + rng.standard_normal((frames, 3)) * np.array([2.0, 2.0, 0.05])
    outliers = rng.random(frames) < 0.05
    meas[outliers, :2] += rng.uniform(-80, 80, (int(outliers.sum()), 2))
    meas[:, 2] = wrap_angle(meas[:, 2])
    gt = PoseSeries(utime, truth, name="groundtruth")
    session = Session("bench", "ENU", {"odometry_rel": odometry}, groundtruth=gt)
    table = None
    if modes > 1:
        offsets = rng.uniform(40.0, 120.0, modes - 1) * np.exp(1j * rng.uniform(-np.pi, np.pi, modes - 1))
        pose = np.repeat(meas, modes, axis=0)
        for j, z in enumerate(offsets, start=1):
            pose[j::modes, :2] += np.array([z.real, z.imag]) + rng.standard_normal((frames, 2)) * 2.0
        weight = np.tile([0.6, *([0.3 / (modes - 1)] * (modes - 1))], frames)
        table = MeasurementModes(
            np.repeat(np.arange(frames), modes),
            np.tile(np.arange(modes), frames),
            weight,
            pose,
            np.repeat(meas_cov, modes, axis=0),
        )
    return Workload(session, Measurements(utime[idx], meas, meas_cov, modes=table))


def add_frame(backend: Backend, m: Measurements, rel: RelativePoses, k: int) -> None:
    """Frame k of the workload: its odometry interval (none for frame 0), measurement and modes."""
    backend.add_frame(
        int(m.utime[k]),
        rel.delta[k - 1] if k else None,
        rel.covariance[k - 1] if k else None,
        m.pose[k],
        m.covariance[k],
        FrameModes.of(m.modes, k),
    )


def truth_at(workload: Workload, utime: NDArray[np.int64]) -> NDArray[np.float64]:
    """(N, 3) ground-truth poses at frame times (the workload's frames are odometry samples)."""
    gt = workload.session.groundtruth
    assert gt is not None
    return gt.pose[np.searchsorted(gt.utime, utime)]


def bench_online(workload: Workload, config: BackendConfig, frames: int) -> dict[str, Any]:
    """This back end, frame by frame, with the marginal read after every update."""
    m = workload.measurements.slice(slice(0, frames))
    odo = workload.session.odometry["odometry_rel"]
    t0 = time.perf_counter()
    rel = accumulate(odo, m.utime, AccumulatorConfig())
    t_acc = time.perf_counter() - t0
    prior = InitialPrior(m.pose[0], m.covariance[0] * 4.0, consumes_first_measurement=True)
    backend = Backend(config, prior)
    latency = np.empty(frames)
    cpu_latency = np.empty(frames)
    t0 = time.perf_counter()
    c0 = time.process_time()
    for k in range(frames):
        a = time.perf_counter()
        ca = time.thread_time()
        add_frame(backend, m, rel, k)
        backend.latest()
        cpu_latency[k] = time.thread_time() - ca
        latency[k] = time.perf_counter() - a
    t_online = time.perf_counter() - t0
    c_online = time.process_time() - c0
    t0 = time.perf_counter()
    c0 = time.process_time()
    backend.smooth()
    t_smooth = time.perf_counter() - t0
    c_smooth = time.process_time() - c0
    out: dict[str, Any] = {
        "frames": frames,
        "increments": int(rel.n_increments.sum()),
        "accumulate_s": t_acc,
        "accumulate_increments_per_s": float(rel.n_increments.sum() / t_acc),
        "online_s": t_online,
        "online_cpu_s": c_online,
        "online_frames_per_s": frames / t_online,
        "online_frames_per_cpu_s": frames / c_online,
        "smoothing_s": t_smooth,
        "smoothing_cpu_s": c_smooth,
    }
    if frames >= 3000:
        for name, lat in (("wall", latency), ("cpu", cpu_latency)):
            early = float(np.percentile(lat[1000:2000], 99))
            late = float(np.percentile(lat[-1000:], 99))
            out[f"p99_{name}_updates_1000_2000_ms"] = early * 1e3
            out[f"p99_{name}_last_1000_ms"] = late * 1e3
            out[f"p99_{name}_ratio"] = late / early
    return out


def bench_fixed_lag(workload: Workload, config: BackendConfig, frames: int) -> dict[str, Any]:
    """gtsam's IncrementalFixedLagSmoother on the same frames, with the back end's lag and iSAM2
    relinearization settings: compiled factors, no gate or kernel, the newest estimate and marginal read
    after every update."""
    import gtsam
    from gtsam.symbol_shorthand import X

    m = workload.measurements.slice(slice(0, frames))
    rel = accumulate(workload.session.odometry["odometry_rel"], m.utime, AccumulatorConfig())
    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(config.relinearize_threshold)
    params.relinearizeSkip = config.relinearize_skip
    smoother = gtsam.IncrementalFixedLagSmoother(float(config.lag_frames), params)
    latency = np.empty(frames)
    last = gtsam.Pose2(*m.pose[0])
    t0, c0 = time.perf_counter(), time.process_time()
    for k in range(frames):
        a = time.perf_counter()
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        stamps = gtsam.FixedLagSmootherKeyTimestampMap()
        if k == 0:
            noise = gtsam.noiseModel.Gaussian.Covariance(m.covariance[0] * 4.0)
            graph.add(gtsam.PriorFactorPose2(X(0), gtsam.Pose2(*m.pose[0]), noise))
            values.insert(X(0), last)
        else:
            delta = gtsam.Pose2(*rel.delta[k - 1])
            noise = gtsam.noiseModel.Gaussian.Covariance(rel.covariance[k - 1])
            graph.add(gtsam.BetweenFactorPose2(X(k - 1), X(k), delta, noise))
            values.insert(X(k), last.compose(delta))
            mk = m.pose[k]
            body = covariance_world_to_body(m.covariance[k], float(mk[2]))
            noise = gtsam.noiseModel.Gaussian.Covariance(body)
            graph.add(gtsam.PriorFactorPose2(X(k), gtsam.Pose2(*mk), noise))
        stamps.insert((X(k), float(k)))  # type: ignore[no-untyped-call]
        smoother.update(graph, values, stamps)
        last = smoother.calculateEstimatePose2(X(k))
        smoother.marginalCovariance(X(k))
        latency[k] = time.perf_counter() - a
    t, c = time.perf_counter() - t0, time.process_time() - c0
    out: dict[str, Any] = {
        "frames": frames,
        "online_s": t,
        "online_frames_per_s": frames / t,
        "online_frames_per_cpu_s": frames / c,
    }
    if frames >= 3000:
        early, late = np.percentile(latency[1000:2000], 99), np.percentile(latency[-1000:], 99)
        out["p99_wall_ratio"] = float(late / early)
    return out


def _latency_summary(
    latency: NDArray[np.float64], errors: NDArray[np.float64], frames: int, seconds: float
) -> dict[str, Any]:
    n = min(500, frames // 4)
    return {
        "frames": frames,
        "online_s": seconds,
        "online_frames_per_s": frames / seconds,
        f"mean_ms_updates_1_{n}": float(np.mean(latency[1 : n + 1]) * 1e3),
        f"mean_ms_last_{n}": float(np.mean(latency[-n:]) * 1e3),
        f"p99_ms_updates_1_{n}": float(np.percentile(latency[1 : n + 1], 99) * 1e3),
        f"p99_ms_last_{n}": float(np.percentile(latency[-n:], 99) * 1e3),
        "p99_ratio_last_to_first": float(
            np.percentile(latency[-n:], 99) / np.percentile(latency[1 : n + 1], 99)
        ),
        "online_ate_mean_m": float(np.mean(errors)),
    }


def bench_hybrid(workload: Workload, frames: int) -> dict[str, Any]:
    """gtsam's hybrid module on the same multimodal frames: a ``HybridNonlinearFactor`` per measurement
    (one compiled prior per mode, its scalar cᵢ = −log wᵢ + ½ log det Σᵢ; no null component), the odometry
    links, ``HybridSmoother.update`` (pruned to ``HYBRID_MAX_LEAVES`` leaves, a mode fixed once its
    marginal passes ``HYBRID_MARGINAL_THRESHOLD``) and ``optimize`` for the newest estimate after every
    frame; against this back end on the same frames. The hybrid smoother has
    no fixed-lag marginalization: the figures show whether its work per update stays bounded."""
    import gtsam
    from gtsam.symbol_shorthand import M, X

    m = workload.measurements.slice(slice(0, frames))
    if m.modes is None:
        raise ValueError("the hybrid comparison needs multimodal measurements (--modes K, K > 1)")
    rel = accumulate(workload.session.odometry["odometry_rel"], m.utime, AccumulatorConfig())
    truth = truth_at(workload, m.utime)
    smoother = gtsam.HybridSmoother(HYBRID_MARGINAL_THRESHOLD)
    latency = np.empty(frames)
    errors = np.empty(frames)
    linearized = estimate = gtsam.Pose2(*m.pose[0])
    t0 = time.perf_counter()
    for k in range(frames):
        a = time.perf_counter()
        graph = gtsam.HybridNonlinearFactorGraph()
        values = gtsam.Values()
        if k == 0:
            noise = gtsam.noiseModel.Gaussian.Covariance(m.covariance[0] * 4.0)
            graph.add(gtsam.PriorFactorPose2(X(0), linearized, noise))
            values.insert(X(0), linearized)
        else:
            delta = gtsam.Pose2(*rel.delta[k - 1])
            noise = gtsam.noiseModel.Gaussian.Covariance(rel.covariance[k - 1])
            graph.add(gtsam.BetweenFactorPose2(X(k - 1), X(k), delta, noise))
            values.insert(X(k - 1), linearized)
            linearized = estimate.compose(delta)
            values.insert(X(k), linearized)
            modes = FrameModes.of(m.modes, k)
            assert modes is not None
            components = []
            for pose, cov, weight in zip(modes.pose, modes.covariance, modes.weight, strict=True):
                body = covariance_world_to_body(cov, float(pose[2]))
                factor = gtsam.PriorFactorPose2(
                    X(k), gtsam.Pose2(*pose), gtsam.noiseModel.Gaussian.Covariance(body)
                )
                constant = -math.log(float(weight)) + 0.5 * math.log(float(np.linalg.det(body)))
                components.append((factor, constant))
            graph.add(gtsam.HybridNonlinearFactor((M(k), len(components)), components))
        smoother.update(graph, values, HYBRID_MAX_LEAVES)
        delta_k = smoother.optimize().continuous().at(X(k))
        estimate = linearized.retract(delta_k)
        latency[k] = time.perf_counter() - a
        errors[k] = math.hypot(estimate.x() - truth[k, 0], estimate.y() - truth[k, 1])
    return _latency_summary(latency, errors, frames, time.perf_counter() - t0)


def bench_online_errors(workload: Workload, config: BackendConfig, frames: int) -> dict[str, Any]:
    """This back end on the same frames as :func:`bench_hybrid`, summarized the same way."""
    m = workload.measurements.slice(slice(0, frames))
    rel = accumulate(workload.session.odometry["odometry_rel"], m.utime, AccumulatorConfig())
    truth = truth_at(workload, m.utime)
    backend = Backend(config, InitialPrior(m.pose[0], m.covariance[0] * 4.0, consumes_first_measurement=True))
    latency = np.empty(frames)
    errors = np.empty(frames)
    t0 = time.perf_counter()
    for k in range(frames):
        a = time.perf_counter()
        add_frame(backend, m, rel, k)
        pose = backend.latest()[0]
        latency[k] = time.perf_counter() - a
        errors[k] = math.hypot(pose[0] - truth[k, 0], pose[1] - truth[k, 1])
    return _latency_summary(latency, errors, frames, time.perf_counter() - t0)


def bench_posenetpp(workload: Workload, frames: int) -> dict[str, Any]:
    """PoseNet++'s loop, straightforwardly in Python: compose per increment, plain iSAM2, full estimate."""
    import gtsam
    from gtsam.symbol_shorthand import X

    odo = workload.session.odometry["odometry_rel"]
    m = workload.measurements
    assert odo.step_covariance is not None
    isam = gtsam.ISAM2()
    step = 0
    last = gtsam.Pose2()
    t0 = time.perf_counter()
    c0 = time.process_time()
    for k in range(frames):
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        mk = m.pose[k]
        if k == 0:
            noise = gtsam.noiseModel.Gaussian.Covariance(m.covariance[0] * 4.0)
            graph.add(gtsam.PriorFactorPose2(X(0), gtsam.Pose2(*mk), noise))
            while odo.utime[step] < m.utime[0]:
                step += 1
            values.insert(X(0), gtsam.Pose2(*mk))
        else:
            delta = gtsam.Pose2()
            cov = np.zeros((3, 3))
            while step < len(odo) and odo.utime[step] <= m.utime[k]:
                if odo.utime[step] > m.utime[k - 1]:
                    delta = delta.compose(gtsam.Pose2(*odo.pose[step]))
                    cov = cov + odo.step_covariance[step]
                step += 1
            graph.add(
                gtsam.BetweenFactorPose2(X(k - 1), X(k), delta, gtsam.noiseModel.Gaussian.Covariance(cov))
            )
            values.insert(X(k), last.compose(delta))
        graph.add(
            gtsam.PriorFactorPose2(
                X(k), gtsam.Pose2(*mk), gtsam.noiseModel.Gaussian.Covariance(m.covariance[k])
            )
        )
        isam.update(graph, values)
        estimate = isam.calculateEstimate()
        last = estimate.atPose2(X(k))
        isam.marginalCovariance(X(k))
    t = time.perf_counter() - t0
    c = time.process_time() - c0
    return {
        "frames": frames,
        "online_s": t,
        "online_frames_per_s": frames / t,
        "online_frames_per_cpu_s": frames / c,
    }


def bench_outputs(workload: Workload, frames: int) -> dict[str, Any]:
    """A full replay (library call) and the writing of its outputs, timed separately."""
    m = workload.measurements.slice(slice(0, frames))
    t0, c0 = time.perf_counter(), time.process_time()
    result = replay(workload.session, m, ReplayConfig(outputs=("tum", "estimates", "metrics")))
    t_replay, c_replay = time.perf_counter() - t0, time.process_time() - c0
    with tempfile.TemporaryDirectory() as d:
        t0, c0 = time.perf_counter(), time.process_time()
        write_outputs(result, d)
        t_write, c_write = time.perf_counter() - t0, time.process_time() - c0
    ate = result.metrics["trajectories"]["online"]["ate"]["translation_m"]["mean"]
    return {
        "replay_s": t_replay,
        "replay_cpu_s": c_replay,
        "write_outputs_s": t_write,
        "write_outputs_cpu_s": c_write,
        "online_ate_mean_m": ate,
        "counts": result.counts,
    }


ACCURACY_CANDIDATES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("none (Gaussian, no gate)", ('strategy="none"',)),
    ("gate (p = 0.999)", ('strategy="gate"',)),
    ("kernel (Cauchy, no gate)", ('strategy="kernel"',)),
    ("robust = DCS + gate 0.9999", ('strategy="robust"',)),
    ("Geman–McClure + gate 0.9999", ('strategy="robust"', 'backend.kernel="geman-mcclure"')),
    ("Cauchy + gate 0.9999", ('strategy="robust"', 'backend.kernel="cauchy"')),
    ("Huber + gate 0.9999", ('strategy="robust"', 'backend.kernel="huber"')),
)


def accuracy(nclt_root: str, seed: int) -> str:
    """The strategy comparison as a Markdown table (mean position error, m, online / smoothed)."""
    from relocalize.io.csvfiles import read_predictions_csv
    from relocalize.io.nclt import read_session
    from relocalize.synth import (
        RegressorSimConfig,
        SynthConfig,
        make_session,
        make_world,
        simulate_measurements,
    )

    def ate(r: Any, series: str) -> float:
        return float(r.metrics["trajectories"][series]["ate"]["translation_m"]["mean"])

    nclt = read_session(nclt_root, "2012-01-08")
    nclt_meas = read_predictions_csv(
        f"{nclt_root}/dsacstar_predictions_2012-01-08.csv", position_sigma_m=10.0
    )
    calibrated = make_workload(2000, seed + 1)
    synth_cfg = SynthConfig()
    world = make_world(synth_cfg.world, seed=seed)
    synth = make_session(world, "2012-01-15", synth_cfg, seed=seed, measurements=False)
    realistic = [
        simulate_measurements(
            world, synth, dataclasses.replace(RegressorSimConfig(), position_only=po), seed=seed
        )
        for po in (False, True)
    ]
    rows = [
        "| strategy | NCLT (real) | synthetic realistic, full pose | synthetic realistic, position-only "
        "| synthetic calibrated |",
        "|---|---|---|---|---|",
    ]
    for label, overrides in ACCURACY_CANDIDATES:
        config = resolve(ReplayConfig, overrides=[*overrides, 'outputs=["metrics"]'])
        runs = [
            replay(nclt, nclt_meas, config),
            replay(synth, realistic[0], config),
            replay(synth, realistic[1], config),
            replay(calibrated.session, calibrated.measurements, config),
        ]
        digits = (2, 2, 2, 3)  # the calibrated drive's errors are decimetres
        cells = [
            f"{ate(r, 'online'):.{d}f} / {ate(r, 'smoothed'):.{d}f}"
            for r, d in zip(runs, digits, strict=True)
        ]
        rows.append(f"| {label} | " + " | ".join(cells) + " |")
        print(rows[-1], flush=True)
    return "\n".join(rows)


@dataclass(frozen=True)
class BenchBackendConfig:
    """The benchmark's settings (``--set`` keys; the flags set the same).

    Attributes:
        out: where ``bench_backend.json`` (or ``accuracy.md``), ``config.toml`` and ``machine.json`` go.
        frames: frames of the timed replay.
        compare_frames: frames of the comparison with the PoseNet++-style loop.
        seed: workload seed.
        accuracy: compare strategies instead of timing.
        modes: modes per measurement (1: single Gaussians; K > 1: the true place and K − 1 look-alikes).
        strategy: the back end's strategy timed (the default strategy unless set).
        mixture_factor: ``backend.mixture_factor`` of the timed back end (``switched`` or ``custom``).
        hybrid_frames: frames of the comparison with gtsam's hybrid module (0: not run; needs modes > 1).
        nclt_root: the NCLT fixture of the accuracy comparison.
    """

    out: str = "out/bench_backend"
    frames: int = 20000
    compare_frames: int = 5000
    seed: int = 0
    modes: int = 1
    strategy: str = DEFAULT_STRATEGY
    mixture_factor: str = "switched"
    hybrid_frames: int = 0
    accuracy: bool = False
    nclt_root: str = "../shared/fixtures/nclt_2012-01-08"


def run(cfg: BenchBackendConfig) -> Path:
    """Time the back end (or compare the strategies' accuracy), print and save the figures; returns the
    output folder."""
    out = Path(cfg.out)
    write_run_record(out, to_dict(cfg))
    if cfg.accuracy:
        table = accuracy(cfg.nclt_root, cfg.seed)
        print(table)
        write_text_atomic(out / "accuracy.md", table + "\n")
        return out
    workload = make_workload(cfg.frames, cfg.seed, cfg.modes)
    config = resolve_backend(cfg.strategy, BackendConfig(mixture_factor=cfg.mixture_factor))  # type: ignore[arg-type]
    ours = bench_online(workload, config, cfg.frames)
    fixed_lag = bench_fixed_lag(workload, config, cfg.frames)
    hybrid = None
    if cfg.hybrid_frames:
        hybrid = {
            "gtsam_hybrid_smoother": bench_hybrid(workload, cfg.hybrid_frames),
            "this_backend": bench_online_errors(workload, config, cfg.hybrid_frames),
        }
    ours_cmp = bench_online(workload, config, cfg.compare_frames)
    theirs = bench_posenetpp(workload, cfg.compare_frames)
    io = bench_outputs(workload, cfg.frames)
    report = {
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "python": platform.python_version(),
        "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
        "load_average_1min": os.getloadavg()[0],
        "strategy": cfg.strategy,
        "modes": cfg.modes,
        "mixture_factor": cfg.mixture_factor,
        "backend": ours,
        "gtsam_fixed_lag": fixed_lag,
        "ratio_to_gtsam_fixed_lag": ours["online_frames_per_s"] / fixed_lag["online_frames_per_s"],
        "ratio_to_gtsam_fixed_lag_cpu": (
            ours["online_frames_per_cpu_s"] / fixed_lag["online_frames_per_cpu_s"]
        ),
        "compare": {
            "frames": cfg.compare_frames,
            "this_backend_frames_per_s": ours_cmp["online_frames_per_s"],
            "posenetpp_loop_frames_per_s": theirs["online_frames_per_s"],
            "speedup_wall": ours_cmp["online_frames_per_s"] / theirs["online_frames_per_s"],
            "speedup_cpu": ours_cmp["online_frames_per_cpu_s"] / theirs["online_frames_per_cpu_s"],
        },
        "replay_and_outputs": io,
    }
    if hybrid is not None:
        report["hybrid"] = hybrid
    text = json.dumps(report, indent=2)
    print(text)
    write_text_atomic(out / "bench_backend.json", text + "\n")
    return out


def main(argv: Sequence[str] | None = None) -> int:
    d = BenchBackendConfig()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", help=f"output folder (default {d.out})")
    parser.add_argument("--frames", type=int, help=f"default {d.frames}")
    parser.add_argument("--compare-frames", type=int, help=f"default {d.compare_frames}")
    parser.add_argument("--seed", type=int, help=f"default {d.seed}")
    parser.add_argument(
        "--modes",
        type=int,
        help=f"modes per measurement: the true one and K − 1 look-alikes (default {d.modes})",
    )
    parser.add_argument("--json", help="also write the figures to this JSON file")
    parser.add_argument(
        "--accuracy", action="store_true", default=None, help="compare strategies instead of timing"
    )
    parser.add_argument("--nclt-root", help=f"default {d.nclt_root}")
    parser.add_argument("--set", action="append", default=[], dest="overrides", metavar="KEY=VALUE")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    keys = {f.name for f in dataclasses.fields(BenchBackendConfig)}
    flags = {k: v for k, v in vars(args).items() if k in keys and v is not None}
    cfg = from_dict(BenchBackendConfig, flags, base=resolve(BenchBackendConfig, overrides=args.overrides))
    out = run(cfg)
    if args.json and not cfg.accuracy:
        write_text_atomic(args.json, (out / "bench_backend.json").read_text(encoding="utf-8"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""A simulated pose regressor: measurements with the error structure real pose regressors show.

At each camera frame the simulator reports a pose and a covariance in world axes:

- the **stated covariance** Σ is built on the body axes (along-track σ_a, cross-track σ_c, heading σ_θ,
  correlation ρ between cross-track and heading), scaled with the distance to the nearest facade when
  ``place_dependent`` (fewer features, larger σ), rotated into world axes at the true heading, and scaled
  by ``featureless_covariance_scale`` in featureless areas;
- the error is L·u with L Lᵀ = Σ and u a unit-variance vector that mixes white noise with an AR(1)
  process along the route (``correlated``: temporally correlated errors), and is optionally scaled by a
  normalised Student-t mixture (``heavy_tails``: same covariance, heavier tails) — so on ordinary frames
  the stated covariance is the error's true marginal covariance;
- in look-alike areas (``aliasing``) a Markov chain makes the regressor confuse the place with its twin:
  the position jumps by the twin offset while the stated covariance stays small (over-confident);
- in featureless areas (``featureless``) a Markov chain produces gross errors: a position anywhere within
  ``featureless_gross_radius_m`` and a heading off by up to ``featureless_heading_error_rad``;
- anywhere (``look_alike_runs``, off by default) runs of tens of seconds in which the regressor
  confidently reports a look-alike place 40–120 m away that moves with the robot (the true trajectory
  mapped by one rigid transform per run, :func:`look_alike_runs`), with the true place as a weighted
  secondary mode (``look_alike_run_modes``) or without it.

With every switch off, the errors are white and match their stated covariance exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from relocalize.errors import ConfigError, DataError
from relocalize.geometry import compose, covariance_body_to_world, rotation_matrix, wrap_angle
from relocalize.synth.config import RegressorSimConfig
from relocalize.synth.world import ALIASED, FEATURELESS, World
from relocalize.types import MeasurementModes, Measurements, Session, interpolate_poses

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


def stated_covariance(world: World, truth: FloatArray, config: RegressorSimConfig) -> FloatArray:
    """(N, 3, 3) covariance the regressor states at each true pose, world axes."""
    p = np.asarray(truth, dtype=np.float64).reshape(-1, 3)
    n = p.shape[0]
    gain = np.ones(n)
    if config.place_dependent:
        d, _ = world.facade_distance(p[:, :2])
        far = world.config.featureless_distance_m
        gain = 1.0 + 1.5 * np.clip((d - 6.0) / max(far - 6.0, 1e-6), 0.0, 1.0)
    labels = world.region_labels(p[:, :2])
    gain = np.where(labels == FEATURELESS, gain * config.featureless_covariance_scale, gain)
    s_a, s_c, s_t = config.along_sigma_m, config.cross_sigma_m, config.heading_sigma_rad
    body = np.zeros((n, 3, 3))
    body[:, 0, 0] = s_a**2
    body[:, 1, 1] = s_c**2
    body[:, 2, 2] = s_t**2
    body[:, 1, 2] = body[:, 2, 1] = config.cross_heading_correlation * s_c * s_t
    body *= (gain**2)[:, None, None]
    return covariance_body_to_world(body, p[:, 2])


def _markov(rng: np.random.Generator, active: BoolArray, enter: float, stay: float) -> BoolArray:
    """A two-state chain that can only be on where ``active``; (N,) True while 'confused'."""
    draws: FloatArray = np.asarray(rng.random(active.shape[0]))
    out = np.zeros(active.shape[0], dtype=bool)
    state = False
    for k in range(active.shape[0]):
        state = bool(active[k]) and (draws[k] < (stay if state else enter))
        out[k] = state
    return out


def unit_errors(rng: np.random.Generator, utime: IntArray, config: RegressorSimConfig) -> FloatArray:
    """(N, 3) unit-covariance error vectors: white + AR(1) mixture, optional normalised Student-t."""
    n = utime.shape[0]
    white = rng.standard_normal((n, 3))
    u = white
    if config.correlated and config.correlated_fraction > 0 and n:
        f = config.correlated_fraction
        dt = np.concatenate([[np.inf], np.diff(utime) / 1e6])
        phi = np.exp(-dt / config.correlation_time_s)
        drive = rng.standard_normal((n, 3))
        c = np.empty((n, 3))
        c[0] = drive[0]
        for k in range(1, n):
            c[k] = phi[k] * c[k - 1] + np.sqrt(1.0 - phi[k] ** 2) * drive[k]
        u = np.sqrt(1.0 - f) * white + np.sqrt(f) * c
    if config.heavy_tails and config.tail_dof > 2:
        nu = config.tail_dof
        g = rng.chisquare(nu, size=n) / nu
        u = u * np.sqrt((nu - 2.0) / nu / g)[:, None]
    return np.asarray(u)


def simulate_measurements(
    world: World,
    session: Session,
    config: RegressorSimConfig | None = None,
    seed: int = 0,
    camera: int | None = None,
) -> Measurements:
    """Simulated regressor outputs at the camera frame times of ``session``.

    Args:
        world: the campus the session was made in.
        session: a session with ground truth and images.
        config: error model (defaults: everything on).
        seed: seed of this simulation.
        camera: which camera's frame times to use (default: 5 if present, else the first).

    Returns:
        Measurements (covariance in world axes; θ NaN when ``position_only``).

    Raises:
        DataError: if the session has no ground truth or no images.
    """
    cfg = config or RegressorSimConfig()
    if session.groundtruth is None:
        raise DataError(f"session {session.name}: simulated measurements need ground truth")
    if not session.images:
        raise DataError(f"session {session.name}: simulated measurements need camera frame times")
    cam = camera if camera is not None else (5 if 5 in session.images else min(session.images))
    utime = session.images[cam].utime
    truth = interpolate_poses(session.groundtruth, utime)
    rng = np.random.default_rng([seed, _date_key(session.name), 7])
    cov = stated_covariance(world, truth, cfg)
    chol = np.linalg.cholesky(cov)
    err = np.einsum("nij,nj->ni", chol, unit_errors(rng, utime, cfg))
    pose = truth + err
    labels = world.region_labels(truth[:, :2])
    alias_draws = np.random.default_rng([seed, _date_key(session.name), 8])
    if cfg.aliasing:
        confused = _markov(
            alias_draws, labels == ALIASED, cfg.alias_enter_probability, cfg.alias_stay_probability
        )
        pose[:, :2] += np.where(confused[:, None], world.alias_offset(truth[:, :2]), 0.0)
    if cfg.featureless:
        lost = _markov(
            alias_draws,
            labels == FEATURELESS,
            cfg.featureless_enter_probability,
            cfg.featureless_stay_probability,
        )
        k = int(np.sum(lost))
        r = cfg.featureless_gross_radius_m * np.sqrt(alias_draws.random(k))
        a = alias_draws.uniform(-np.pi, np.pi, k)
        pose[lost, 0] = truth[lost, 0] + r * np.cos(a)
        pose[lost, 1] = truth[lost, 1] + r * np.sin(a)
        h = cfg.featureless_heading_error_rad
        pose[lost, 2] = truth[lost, 2] + alias_draws.uniform(-h, h, k)
    pose[:, 2] = wrap_angle(pose[:, 2])
    modes = None
    if cfg.look_alike_runs:
        check_look_alike_config(cfg)
        events = session.events.utime if session.events is not None else np.zeros(0, np.int64)
        run_rng = np.random.default_rng([seed, _date_key(session.name), 9])
        runs = look_alike_runs(run_rng, utime, truth, events, cfg)
        pose, cov, modes = _apply_look_alike_runs(run_rng, truth, pose, cov, runs, cfg)
    if cfg.position_only:
        pose[:, 2] = np.nan
        cov[:, 2, :] = np.nan
        cov[:, :, 2] = np.nan
        if modes is not None:
            modes.pose[:, 2] = np.nan
            modes.covariance[:, 2, :] = np.nan
            modes.covariance[:, :, 2] = np.nan
    return Measurements(utime, pose, cov, name=f"measurements {session.name}", modes=modes)


@dataclass(frozen=True)
class LookAlikeRun:
    """One look-alike run of the simulated regressor.

    Attributes:
        first, last: the run's first and last measurement rows (inclusive).
        world_T_world: (3,) the rigid transform (x m, y m, φ rad) that maps the true pose of every frame
            of the run onto the reported look-alike place: reported = world_T_world ∘ truth.
    """

    first: int
    last: int
    world_T_world: FloatArray  # noqa: N815 (frames in the name, docs/conventions.md)


def check_look_alike_config(c: RegressorSimConfig) -> None:
    """Raise :class:`ConfigError` for a look-alike run parameter out of range."""
    lo, hi = c.look_alike_run_duration_s
    if not 0 < lo <= hi:
        raise ConfigError(f"regressor.look_alike_run_duration_s must be 0 < min <= max, got {lo}, {hi}")
    lo, hi = c.look_alike_run_offset_m
    if not 0 < lo <= hi:
        raise ConfigError(f"regressor.look_alike_run_offset_m must be 0 < min <= max, got {lo}, {hi}")
    a, b = c.look_alike_true_weight_beta
    if not (a > 0 and b > 0):
        raise ConfigError(f"regressor.look_alike_true_weight_beta must be two positive numbers, got {a}, {b}")
    if not 0 <= c.look_alike_null_weight < 0.9:
        raise ConfigError(
            f"regressor.look_alike_null_weight must be in [0, 0.9), got {c.look_alike_null_weight}"
        )
    for key in ("look_alike_run_gap_s", "look_alike_run_sigma_m", "look_alike_run_heading_sigma_rad"):
        if not getattr(c, key) > 0:
            raise ConfigError(f"regressor.{key} must be > 0, got {getattr(c, key)}")
    if not c.look_alike_run_rotation_rad >= 0 or not c.look_alike_event_margin_s >= 0:
        raise ConfigError("regressor.look_alike_run_rotation_rad and look_alike_event_margin_s must be >= 0")


def look_alike_runs(
    rng: np.random.Generator,
    utime: IntArray,
    truth: FloatArray,
    events_utime: IntArray,
    config: RegressorSimConfig,
) -> list[LookAlikeRun]:
    """Where the look-alike runs of a session are, and the rigid transform of each.

    Gaps (from one run's end to the next's start) are exponential with mean ``look_alike_run_gap_s``,
    lengths uniform in ``look_alike_run_duration_s``; a run that would come within
    ``look_alike_event_margin_s`` of a teleport is left out (no kidnap during a run). The transform
    rotates by φ uniform in ±``look_alike_run_rotation_rad`` and puts the run's middle frame at a
    distance uniform in ``look_alike_run_offset_m``, in a uniform direction; it is drawn again (up to 50
    times, then with φ = 0, which keeps the distance constant) until every frame's reported position is
    within the offset range of its true one.

    Args:
        rng: the runs' own generator.
        utime: (N,) measurement times (µs); truth: (N, 3) the true poses at those times.
        events_utime: (E,) teleport times (µs).
        config: the simulator's config.
    """
    t = utime.astype(np.float64) / 1e6
    margin = config.look_alike_event_margin_s
    ev = events_utime.astype(np.float64) / 1e6
    runs: list[LookAlikeRun] = []
    start = float(t[0]) if t.size else 0.0
    while t.size:
        start += float(rng.exponential(config.look_alike_run_gap_s))
        end = start + float(rng.uniform(*config.look_alike_run_duration_s))
        if end > t[-1]:
            break
        first, last = int(np.searchsorted(t, start)), int(np.searchsorted(t, end, side="right")) - 1
        transform = _run_transform(rng, truth[first : last + 1], config)
        if last > first and not np.any((ev >= start - margin) & (ev <= end + margin)):
            runs.append(LookAlikeRun(first, last, transform))
        start = end
    return runs


def _run_transform(rng: np.random.Generator, truth: FloatArray, config: RegressorSimConfig) -> FloatArray:
    """world_T_world (3,) of one run: every frame's reported position within the offset range."""
    lo, hi = config.look_alike_run_offset_m
    mid = truth[len(truth) // 2, :2]
    for attempt in range(51):
        phi = float(rng.uniform(-1.0, 1.0)) * config.look_alike_run_rotation_rad if attempt < 50 else 0.0
        distance, direction = float(rng.uniform(lo, hi)), float(rng.uniform(-np.pi, np.pi))
        shift = mid + distance * np.array([np.cos(direction), np.sin(direction)])
        transform = np.array([*(shift - rotation_matrix(phi) @ mid), phi])
        d = np.linalg.norm(compose(transform, truth)[:, :2] - truth[:, :2], axis=1)
        if np.all((d >= lo) & (d <= hi)):
            break
    return transform


def _apply_look_alike_runs(
    rng: np.random.Generator,
    truth: FloatArray,
    pose: FloatArray,
    cov: FloatArray,
    runs: list[LookAlikeRun],
    c: RegressorSimConfig,
) -> tuple[FloatArray, FloatArray, MeasurementModes | None]:
    """The measurements with the runs in: the look-alike place (mode 0) and, with ``look_alike_run_modes``,
    the frame's own measurement as mode 1; the single Gaussian is then the two modes' moment match."""
    pose, cov = pose.copy(), cov.copy()
    wrong_cov = np.diag([c.look_alike_run_sigma_m**2] * 2 + [c.look_alike_run_heading_sigma_rad**2])
    rows: list[IntArray] = []
    weights: list[FloatArray] = []
    poses: list[FloatArray] = []
    covs: list[FloatArray] = []
    for run in runs:
        k = np.arange(run.first, run.last + 1)
        err = rng.multivariate_normal(np.zeros(3), wrong_cov, size=k.size)
        wrong = compose(run.world_T_world, truth[k]) + err
        wrong[:, 2] = wrap_angle(wrong[:, 2])
        if c.look_alike_run_modes:
            null = c.look_alike_null_weight
            w1 = np.clip(rng.beta(*c.look_alike_true_weight_beta, size=k.size), 0.01, (1 - null) / 2 - 1e-3)
            w = np.column_stack([1.0 - null - w1, w1])
            mode_pose = np.stack([wrong, pose[k]], axis=1)
            mode_cov = np.stack([np.broadcast_to(wrong_cov, cov[k].shape), cov[k]], axis=1)
            rows.append(np.repeat(k, 2))
            weights.append(w.ravel())
            poses.append(mode_pose.reshape(-1, 3))
            covs.append(mode_cov.reshape(-1, 3, 3))
            pose[k], cov[k] = moment_match(mode_pose, mode_cov, w)
        else:
            pose[k], cov[k] = wrong, wrong_cov
    if not rows:
        return pose, cov, None
    row = np.concatenate(rows)
    mode = np.tile([0, 1], row.size // 2)
    return (
        pose,
        cov,
        MeasurementModes(row, mode, np.concatenate(weights), np.concatenate(poses), np.concatenate(covs)),
    )


def moment_match(pose: FloatArray, cov: FloatArray, weight: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The single Gaussian of weighted modes: (N, K, 3) poses, (N, K, 3, 3) covariances, (N, K) weights
    (normalised over the modes) → (N, 3) mean (circular mean of the headings) and (N, 3, 3) covariance
    (the modes' covariances plus their spread about the mean)."""
    w = weight / np.sum(weight, axis=1, keepdims=True)
    mean = np.einsum("nk,nki->ni", w, pose)
    mean[:, 2] = np.arctan2(
        np.einsum("nk,nk->n", w, np.sin(pose[..., 2])), np.einsum("nk,nk->n", w, np.cos(pose[..., 2]))
    )
    d = pose - mean[:, None, :]
    d[..., 2] = wrap_angle(d[..., 2])
    spread = cov + np.einsum("nki,nkj->nkij", d, d)
    return mean, np.einsum("nk,nkij->nij", w, spread)


def _date_key(name: str) -> int:
    """A stable integer of a session name (its digits, or a byte sum)."""
    digits = "".join(ch for ch in name if ch.isdigit())
    return int(digits) if digits else sum(name.encode())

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
  ``featureless_gross_radius_m`` and a heading off by up to ``featureless_heading_error_rad``.

With every switch off, the errors are white and match their stated covariance exactly.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from relocalize.errors import DataError
from relocalize.geometry import covariance_body_to_world, wrap_angle
from relocalize.synth.config import RegressorSimConfig
from relocalize.synth.world import ALIASED, FEATURELESS, World
from relocalize.types import Measurements, Session, interpolate_poses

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
    if cfg.position_only:
        pose[:, 2] = np.nan
        cov[:, 2, :] = np.nan
        cov[:, :, 2] = np.nan
    return Measurements(utime, pose, cov, name=f"measurements {session.name}")


def _date_key(name: str) -> int:
    """A stable integer of a session name (its digits, or a byte sum)."""
    digits = "".join(ch for ch in name if ch.isdigit())
    return int(digits) if digits else sum(name.encode())

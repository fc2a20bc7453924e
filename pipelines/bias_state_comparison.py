"""The truth-free trust estimate against an explicit Gauss–Markov measurement-bias state in the graph.

Synthetic logs with known measurement errors — AR(1) per world axis (correlation time τ, per-axis σ_c)
plus white (σ_w), on a smooth planar drive at 5 Hz with odometry whose stated covariance is the true one
and headings measured white at their stated variance — each fused in one batch over the whole log by:

- ``independent``: each measurement independent with the stated covariance (σ²_w + σ²_c per axis, the
  true marginal variance): the back end's assumption;
- ``inflate (fit)``: the same graph, the stated position covariance times the trust fit's scale and
  long-run inflation (σ²_w + σ²_c (1 + ρ)/(1 − ρ)) / stated, fitted by
  ``relocalize.evaluation.trust.estimate_trust`` on the same log, without truth (replay's ``inflate``
  mode, here fitted once on the whole log, without its guard or clipping);
- ``inflate (true)``: the same with the true σ²_w, σ²_c, ρ (what the approximation gives at best);
- ``bias state (fit)``: ``relocalize.backend.bias_state.fuse_with_bias_state`` with the fit's σ²_w, σ²_c,
  ρ (σ²_w floored at ``white_floor_fraction`` of σ²_w + σ²_c where the fit gives less; counted);
- ``bias state (true)``: the same with the true parameters (the exact model).

The heading keeps its stated variance in every method (it is white and stated correctly here), so only
the position model differs. Reported per log and method: position RMSE against truth, mean position
NEES (2 dof) from the marginals, and the wall time of the solve (the trust fit's own time apart).

    .venv/bin/python pipelines/bias_state_comparison.py [--seeds 3] [--duration-s 1200] [--taus 6,30]
        [--out DIR] [--set key=value]
"""

from __future__ import annotations

import argparse
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from relocalize import geometry
from relocalize.backend.bias_state import BiasStateResult, fuse_independent, fuse_with_bias_state
from relocalize.config import from_dict, resolve, to_dict
from relocalize.errors import ConfigError
from relocalize.evaluation.trust import TrustConfig, estimate_trust
from relocalize.io.atomic import write_text_atomic
from relocalize.provenance import machine_line, write_run_record

logger = logging.getLogger("bias_state_comparison")

METHODS = ("independent", "inflate (fit)", "inflate (true)", "bias state (fit)", "bias state (true)")


@dataclass(frozen=True)
class Study:
    """The logs and their error model (``--set`` keys; the flags set the same).

    Attributes:
        out: output folder (``bias_state.md``, ``config.toml``, ``machine.json``).
        seeds: logs per correlation time (seeds 0 … seeds − 1).
        duration_s: length of each log, seconds.
        step_s: measurement period, seconds (5 Hz).
        correlation_times_s: τ of the AR(1) errors, seconds (ρ = exp(−step/τ)).
        correlated_sigma_m: σ_c, per-axis standard deviation of the AR(1) part, metres.
        white_sigma_m: σ_w, per-axis standard deviation of the white part, metres.
        heading_sigma_rad: white heading error (stated as it is).
        odometry_sigmas: (x, y, θ) standard deviations of each measurement step's odometry increment
            (metres, metres, radians), on its end axes.
        speed_m_s: speed of the drive.
        prior_sigmas: (x, y, θ) of the weak prior on the first pose, centred on the first measurement.
        white_floor_fraction: least σ²_w given to the bias state, as a fraction of the fit's σ²_w + σ²_c.
    """

    out: str = "out/bias_state_comparison"
    seeds: int = 3
    duration_s: float = 1200.0
    step_s: float = 0.2
    correlation_times_s: tuple[float, ...] = (6.0, 30.0)
    correlated_sigma_m: float = 1.5
    white_sigma_m: float = 0.3
    heading_sigma_rad: float = 0.05
    odometry_sigmas: tuple[float, float, float] = (0.05, 0.05, 5e-4)
    speed_m_s: float = 5.0
    prior_sigmas: tuple[float, float, float] = (10.0, 10.0, 1.0)
    white_floor_fraction: float = 1e-3

    def __post_init__(self) -> None:
        positive = {"duration_s": self.duration_s, "step_s": self.step_s, "speed_m_s": self.speed_m_s}
        positive |= {"correlated_sigma_m": self.correlated_sigma_m, "white_sigma_m": self.white_sigma_m}
        positive |= {
            "heading_sigma_rad": self.heading_sigma_rad,
            "white_floor_fraction": self.white_floor_fraction,
        }
        positive |= {f"odometry_sigmas[{i}]": v for i, v in enumerate(self.odometry_sigmas)}
        positive |= {f"prior_sigmas[{i}]": v for i, v in enumerate(self.prior_sigmas)}
        positive |= {f"correlation_times_s[{i}]": v for i, v in enumerate(self.correlation_times_s)}
        for key, value in positive.items():
            if not value > 0.0:
                raise ConfigError(f"{key}: expected a number > 0, got {value!r}")
        if self.seeds < 1 or not self.correlation_times_s:
            raise ConfigError(f"seeds must be ≥ 1 and correlation_times_s not empty, got {self.seeds}")


@dataclass(frozen=True)
class Log:
    """One synthetic log: (N,) utime µs, (N, 3) truth and measurements, (N, 3, 3) stated covariances,
    (N − 1, 3) odometry increments and (N − 1, 3, 3) their covariances; the true correlated error."""

    utime: np.ndarray
    truth: np.ndarray
    measurement: np.ndarray
    stated: np.ndarray
    delta: np.ndarray
    delta_covariance: np.ndarray
    correlated: np.ndarray


def make_log(study: Study, tau_s: float, seed: int) -> Log:
    """A smooth drive (yaw rate a sum of two slow sines) with AR(1) + white position errors."""
    rng = np.random.default_rng([seed, round(tau_s * 1000)])
    n, dt = round(study.duration_s / study.step_s), study.step_s
    t = np.arange(n) * dt
    yaw_rate = 0.15 * np.sin(2 * np.pi * t / 90.0) + 0.08 * np.sin(2 * np.pi * t / 37.0 + rng.uniform(0, 6))
    theta = np.cumsum(yaw_rate * dt)
    xy = np.cumsum(np.column_stack([np.cos(theta), np.sin(theta)]) * study.speed_m_s * dt, axis=0)
    truth = np.column_stack([xy, geometry.wrap_angle(theta)])
    sigma = np.asarray(study.odometry_sigmas)
    delta = geometry.compose(
        geometry.between(truth[:-1], truth[1:]), geometry.expmap(rng.normal(size=(n - 1, 3)) * sigma)
    )
    rho = float(np.exp(-dt / tau_s))
    shocks = rng.normal(size=(n, 2)) * study.correlated_sigma_m * np.sqrt(1.0 - rho**2)
    correlated = np.empty((n, 2))
    correlated[0] = rng.normal(size=2) * study.correlated_sigma_m
    for k in range(1, n):
        correlated[k] = rho * correlated[k - 1] + shocks[k]
    position = truth[:, :2] + correlated + rng.normal(size=(n, 2)) * study.white_sigma_m
    heading = geometry.wrap_angle(truth[:, 2] + rng.normal(size=n) * study.heading_sigma_rad)
    var = study.white_sigma_m**2 + study.correlated_sigma_m**2
    stated = np.repeat(np.diag([var, var, study.heading_sigma_rad**2])[None], n, axis=0)
    odo_cov = np.repeat(np.diag(sigma**2)[None], n - 1, axis=0)
    utime = (t * 1e6).round().astype(np.int64)
    return Log(utime, truth, np.column_stack([position, heading]), stated, delta, odo_cov, correlated)


def _score(log: Log, result: BiasStateResult) -> tuple[float, float]:
    """(position RMSE m, mean position NEES with 2 dof)."""
    e = result.pose[:, :2] - log.truth[:, :2]
    rmse = float(np.sqrt(np.mean(np.sum(e**2, axis=1))))
    if result.position_covariance is None:
        raise ValueError("the result has no marginals")
    nees = np.einsum("ka,kab,kb->k", e, np.linalg.inv(result.position_covariance), e)
    return rmse, float(np.mean(nees))


#: A method: ("independent", (factor on the stated position covariance,)) or ("bias", (σ²_w, σ²_c, ρ)).
Method = tuple[str, tuple[float, ...]]


def fuse(study: Study, log: Log, method: Method, **options: Any) -> BiasStateResult:
    """Fuse ``log`` by ``method`` with a weak prior on the first measurement; ``options`` go to the solver
    (``initial_pose``, ``marginals``)."""
    prior = {"prior_pose": log.measurement[0], "prior_cov": np.diag(np.square(study.prior_sigmas))}
    kind, value = method
    if kind == "independent":
        cov = log.stated.copy()
        cov[:, :2, :2] *= value[0]
        return fuse_independent(
            log.utime, log.measurement, cov, log.delta, log.delta_covariance, **prior, **options
        )
    white, correlated, rho = value
    return fuse_with_bias_state(
        log.utime, log.measurement, log.stated, log.delta, log.delta_covariance, white_variance=white,
        correlated_variance=correlated, rho=rho, **prior, **options,
    )  # fmt: skip


def _long_run_inflation(white: float, correlated: float, rho: float) -> float:
    return (white + correlated * (1.0 + rho) / (1.0 - rho)) / (white + correlated)


def compare_on_log(study: Study, tau_s: float, seed: int) -> dict[str, Any]:
    """Fit trust on the log and fuse it by every method: position RMSE, mean NEES and solve time each."""
    log = make_log(study, tau_s, seed)
    t0 = time.perf_counter()
    fit = estimate_trust(log.utime, log.measurement[:, :2], log.stated, log.delta, log.delta_covariance)
    fit_s = time.perf_counter() - t0
    p, rho = fit.position, float(np.exp(-study.step_s / tau_s))
    w_true, c_true = study.white_sigma_m**2, study.correlated_sigma_m**2
    white_fit = max(p.white_variance, study.white_floor_fraction * p.error_variance)
    methods: dict[str, Method] = {
        "independent": ("independent", (1.0,)),
        "inflate (fit)": ("independent", (p.covariance_scale * p.long_run_inflation,)),
        "inflate (true)": ("independent", (_long_run_inflation(w_true, c_true, rho),)),
        "bias state (fit)": ("bias", (white_fit, p.correlated_variance, p.rho)),
        "bias state (true)": ("bias", (w_true, c_true, rho)),
    }
    rows = {}
    for name, method in methods.items():
        t1 = time.perf_counter()
        result = fuse(study, log, method)
        wall = time.perf_counter() - t1
        # The marginals from a second solve started at the solution (one round), outside the timing.
        rmse, nees = _score(log, fuse(study, log, method, initial_pose=result.pose, marginals=True))
        rows[name] = {"rmse_m": rmse, "nees": nees, "wall_s": wall, "rounds": result.rounds}
        logger.info(
            "τ %g s, seed %d, %s: RMSE %.3f m, NEES %.2f, %.2f s", tau_s, seed, name, rmse, nees, wall
        )
    fit_row = {
        "white": p.white_variance, "correlated": p.correlated_variance, "tau_s": fit.correlation_time_s,
        "inflation": p.long_run_inflation, "floored": white_fit > p.white_variance, "wall_s": fit_s,
    }  # fmt: skip
    return {"tau_s": tau_s, "seed": seed, "frames": int(log.utime.shape[0]), "fit": fit_row, "rows": rows}


def results_markdown(study: Study, logs: list[dict[str, Any]]) -> str:
    """The summary, the per-log table and the fits, as markdown."""
    w_true, c_true = study.white_sigma_m**2, study.correlated_sigma_m**2
    tau_bound = TrustConfig().max_correlation_fraction * TrustConfig().max_baseline_s
    lines = [
        "## Bias state against the trust approximations",
        "",
        f"{study.seeds} seeds per τ, {study.duration_s:.0f} s logs at {1 / study.step_s:.0f} Hz, "
        f"σ_c = {study.correlated_sigma_m} m, σ_w = {study.white_sigma_m} m, "
        f"heading σ = {study.heading_sigma_rad} rad, "
        f"odometry σ per step = {', '.join(f'{s:g}' for s in study.odometry_sigmas)} (x m, y m, θ rad), "
        f"{study.speed_m_s:g} m/s. RMSE: position against truth; NEES: mean over frames, 2 dof (ideal 2); "
        "wall: the solve alone (the trust fit's time in the fits table).",
        "",
        "Mean over seeds:",
        "",
        "| τ (s) | method | position RMSE (m) | RMSE / bias state (true) | mean NEES | wall (s) |",
        "|---:|---|---:|---:|---:|---:|",
    ]
    for tau in study.correlation_times_s:
        group = [g for g in logs if g["tau_s"] == tau]
        best = np.mean([g["rows"]["bias state (true)"]["rmse_m"] for g in group])
        for m in METHODS:
            rmse, nees, wall = (
                float(np.mean([g["rows"][m][k] for g in group])) for k in ("rmse_m", "nees", "wall_s")
            )
            lines.append(f"| {tau:g} | {m} | {rmse:.3f} | {rmse / best:.3f} | {nees:.2f} | {wall:.2f} |")
    lines += ["", "Per log (RMSE m / NEES):", "", "| τ (s) | seed | " + " | ".join(METHODS) + " |"]
    lines.append("|---:|---:|" + "---:|" * len(METHODS))
    for g in logs:
        cells = " | ".join(f"{g['rows'][m]['rmse_m']:.3f} / {g['rows'][m]['nees']:.2f}" for m in METHODS)
        lines.append(f"| {g['tau_s']:g} | {g['seed']} | {cells} |")
    lines += [
        "",
        f"Truth-free fits (true σ²_w = {w_true:.3g} m², σ²_c = {c_true:.3g} m²; the fit searches τ up to "
        f"{tau_bound:g} s, TrustConfig's max_correlation_fraction × max_baseline_s):",
        "",
        "| τ (s) | seed | σ²_w (m²) | σ²_c (m²) | τ fit (s) | long-run inflation fit / true | σ²_w floored "
        "| fit wall (s) |",
        "|---:|---:|---:|---:|---:|---:|---|---:|",
    ]
    for g in logs:
        f = g["fit"]
        floored = "yes" if f["floored"] else "no"
        true_infl = _long_run_inflation(w_true, c_true, float(np.exp(-study.step_s / g["tau_s"])))
        lines.append(
            f"| {g['tau_s']:g} | {g['seed']} | {f['white']:.3g} | {f['correlated']:.3g} | {f['tau_s']:.1f} | "
            f"{f['inflation']:.1f} / {true_infl:.1f} | {floored} | {f['wall_s']:.2f} |"
        )
    return "\n".join(lines)


def run(study: Study) -> Path:
    """Every log and method; the tables in ``OUT/bias_state.md`` (printed too); returns the folder."""
    out = Path(study.out)
    machine = write_run_record(out, to_dict(study))
    t0 = time.perf_counter()
    logs = [
        compare_on_log(study, tau, seed) for tau in study.correlation_times_s for seed in range(study.seeds)
    ]
    text = results_markdown(study, logs)
    text += f"\n\nWall time {time.perf_counter() - t0:.0f} s, one process; {machine_line(machine)}.\n"
    write_text_atomic(out / "bias_state.md", text)
    print(text)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--out", help=f"output folder (default {Study.out})")
    parser.add_argument("--seeds", type=int, help=f"logs per τ (default {Study.seeds})")
    parser.add_argument("--duration-s", type=float, help=f"log length (default {Study.duration_s:g} s)")
    parser.add_argument("--taus", help="comma-separated correlation times, seconds (default 6,30)")
    parser.add_argument("--set", action="append", default=[], dest="overrides", metavar="KEY=VALUE")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    flags: dict[str, Any] = {
        k: v
        for k, v in (("out", args.out), ("seeds", args.seeds), ("duration_s", args.duration_s))
        if v is not None
    }
    if args.taus is not None:
        try:
            flags["correlation_times_s"] = [float(s) for s in args.taus.split(",") if s]
        except ValueError:
            raise ConfigError(f"--taus: expected comma-separated numbers, got {args.taus!r}") from None
    study = from_dict(Study, flags, base=resolve(Study, overrides=args.overrides))
    run(study)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

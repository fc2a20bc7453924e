"""Prior-sensitivity study: PoseNet++'s Table II (bad / medium / good prior) and the full grid beyond it.

    .venv/bin/python pipelines/prior_sweep.py --out out/prior_sweep [--set workers=2 --set root=...]

Steps, top to bottom:

1. ``prepare_root``: the session to replay — an NCLT root given by ``root`` (with ground truth and
   measurements), or else a synthetic one (relocalize.synth, ≈ 2,000 measurement frames, the simulated
   regressor with its aliasing, featureless areas and heavy tails).
2. ``run_table2``: PoseNet++'s three priors (good = truth, medium = 100 m and 90° off, bad = 1 km and
   180° off), each with the replay's default tight prior sigmas (1 m, 0.1 rad), per back-end strategy.
3. ``run_grid``: prior offset × prior sigma × heading offset × strategy; the runs named in ``curve_*``
   also write their online estimates.
4. ``heatmaps``: final error and convergence time over (prior sigma × prior offset), per strategy (the
   worst case over the heading offsets of a cell).
5. ``curves``: online error against time for the chosen runs.
6. ``study``: for which priors each strategy converges to the error a perfect prior gives, and whether
   the default strategy converges from every prior (within ``threshold_m``, staying, within
   ``deadline_s`` of the first measurement).
7. ``markdown``: a results section, ``OUT/prior_sweep.md``, to append to docs/results.md.

Every sweep resumes: run the same command again after an interruption.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import sys
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from relocalize.backend import DEFAULT_STRATEGY, STRATEGIES
from relocalize.config import resolve, to_dict
from relocalize.experiments.results import Cell, number
from relocalize.experiments.runner import make_executor, read_results, run_sweep
from relocalize.experiments.sweep import RunTask, expand, parse_spec
from relocalize.io.atomic import write_text_atomic
from relocalize.io.csvfiles import read_estimates
from relocalize.io.nclt import read_session, write_session
from relocalize.plots import new_figure, plot_error_over_time, plot_heatmap, save_png
from relocalize.provenance import machine_line, write_run_record
from relocalize.synth import SynthConfig, make_session, make_world
from relocalize.synth.config import RouteConfig
from relocalize.types import interpolate_poses

logger = logging.getLogger("prior_sweep")

SYNTH_DATE = "2012-01-08"
#: Strategies compared by default (those the back end has).
STUDY_STRATEGIES = ("none", "robust", "gate", "kernel", "detect")
#: PoseNet++ Table II priors, as (name, dx m, dy m, dθ rad) offsets from the true start pose.
TABLE2_PRIORS: tuple[tuple[str, float, float, float], ...] = (
    ("good", 0.0, 0.0, 0.0),
    ("medium", 100.0 / math.sqrt(2), 100.0 / math.sqrt(2), math.pi / 2),
    ("bad", 1000.0 / math.sqrt(2), 1000.0 / math.sqrt(2), math.pi),
)


@dataclass(frozen=True)
class PriorSweepConfig:
    """Study settings (metres, seconds; degrees only where the name says so).

    Attributes:
        out: output folder.
        root: an NCLT root with ground truth and measurements; empty: a synthetic session.
        session: the session under ``root`` (empty: the only one).
        duration_s: synthetic route duration (≈ 4.9 measurement frames per second).
        seed: synthetic world, route and regressor seed.
        executor: ``local`` or ``ray``.
        workers: worker processes.
        strategies: back-end strategies compared.
        offsets_m: prior position offsets (bearing ``bearing_deg`` in world axes).
        sigmas_m: prior position sigmas; the heading sigma is ``sigma_heading_deg``.
        heading_offsets_deg: prior heading errors.
        bearing_deg: direction of the position offset.
        sigma_heading_deg: prior heading sigma of the grid.
        threshold_m: convergence threshold on the online position error.
        deadline_s: the time within which the default strategy should converge.
        same_error_m: a run "converges to the perfect prior's error" when its final error and smoothed
            ATE RMSE are within this of the offset-0 run with the same sigma and strategy.
        curve_offsets_m: offsets whose online error curves are drawn (σ = the smallest sigma,
            heading offset = the largest).
    """

    out: str = "out/prior_sweep"
    root: str = ""
    session: str = ""
    duration_s: float = 410.0
    seed: int = 0
    executor: str = "local"
    workers: int = 2
    strategies: tuple[str, ...] = tuple(s for s in STUDY_STRATEGIES if s in STRATEGIES)
    offsets_m: tuple[float, ...] = (0.0, 10.0, 30.0, 100.0, 300.0, 1000.0)
    sigmas_m: tuple[float, ...] = (1.0, 10.0, 100.0, 1000.0)
    heading_offsets_deg: tuple[float, ...] = (0.0, 180.0)
    bearing_deg: float = 45.0
    sigma_heading_deg: float = 10.0
    threshold_m: float = 5.0
    deadline_s: float = 30.0
    same_error_m: float = 1.0
    curve_offsets_m: tuple[float, ...] = (0.0, 100.0, 1000.0)


# ------------------------------------------------------------------------------------------------ steps


def prepare_root(cfg: PriorSweepConfig, out: Path) -> tuple[Path, str | None, str]:
    """The root, session name and a one-line description of the data replayed."""
    if cfg.root:
        session = read_session(cfg.root, cfg.session or None)
        n = len(session.measurements) if session.measurements is not None else 0
        return (
            Path(cfg.root).resolve(),
            session.name,
            f"NCLT root {cfg.root}, session {session.name}, {n} frames",
        )
    root = out / "session"
    if not (root / f"groundtruth_{SYNTH_DATE}.csv").exists():
        synth = SynthConfig(route=RouteConfig(duration_s=cfg.duration_s))
        world = make_world(synth.world, cfg.seed)
        s = make_session(world, SYNTH_DATE, synth, cfg.seed)
        write_session(root, dataclasses.replace(s, images={}))
    s = read_session(root)
    n = len(s.measurements) if s.measurements is not None else 0
    what = (
        f"synthetic session {SYNTH_DATE} (seed {cfg.seed}, {cfg.duration_s:g} s route, "
        f"{n} measurement frames, "
        "simulated regressor with aliasing, featureless areas and heavy tails)"
    )
    return root.resolve(), None, what


def _sweep(doc: dict[str, Any], out: Path, cfg: PriorSweepConfig) -> Path:
    spec = parse_spec(doc)
    executor = make_executor(cfg.executor, workers=cfg.workers)
    s = run_sweep(spec, out, executor=executor, resume=True, progress=True)
    logger.info("%s: %d runs (%d failed), %d already done", out, s.ran, s.failed, s.skipped)
    return s.results


def _spec_doc(root: Path, session: str | None, cfg: PriorSweepConfig, axes: dict[str, Any]) -> dict[str, Any]:
    """A sweep spec over ``axes`` from a ground-truth prior (offsets and sigmas come from the axes)."""
    sweep: dict[str, Any] = {"root": str(root), "convergence_threshold_m": cfg.threshold_m}
    if session:  # without the key the sweep uses the one session under the root
        sweep["sessions"] = [session]
    return {
        "sweep": sweep,
        "base": {"prior": {"mode": "truth"}},
        "axes": {"strategy": list(cfg.strategies), **axes},
    }


def table2_doc(root: Path, session: str | None, cfg: PriorSweepConfig) -> dict[str, Any]:
    return _spec_doc(root, session, cfg, {"prior.offset": [[dx, dy, dt] for _, dx, dy, dt in TABLE2_PRIORS]})


def grid_doc(root: Path, session: str | None, cfg: PriorSweepConfig) -> dict[str, Any]:
    return _spec_doc(
        root,
        session,
        cfg,
        {
            "prior_offset_m": list(cfg.offsets_m),
            "prior_bearing_deg": [cfg.bearing_deg],
            "prior_heading_offset_deg": list(cfg.heading_offsets_deg),
            "prior_sigma_m": list(cfg.sigmas_m),
            "prior_sigma_heading_deg": [cfg.sigma_heading_deg],
        },
    )


def curve_tasks(doc: dict[str, Any], cfg: PriorSweepConfig) -> list[RunTask]:
    """The grid runs whose online error curves are drawn."""
    sigma, heading = min(cfg.sigmas_m), max(cfg.heading_offsets_deg)
    strategies = {DEFAULT_STRATEGY, "none", "detect"} & set(cfg.strategies)
    out = []
    for t in expand(parse_spec(doc)):
        v = dict(t.varied)
        if (
            v["strategy"] in strategies
            and v["prior_offset_m"] in cfg.curve_offsets_m
            and v["prior_sigma_m"] == sigma
            and v["prior_heading_offset_deg"] == heading
        ):
            out.append(t)
    return out


def run_table2(root: Path, session: str | None, cfg: PriorSweepConfig, out: Path) -> list[dict[str, Cell]]:
    return list(read_results(_sweep(table2_doc(root, session, cfg), out, cfg)))


def run_grid(
    root: Path, session: str | None, cfg: PriorSweepConfig, out: Path
) -> tuple[list[dict[str, Cell]], list[RunTask]]:
    doc = grid_doc(root, session, cfg)
    chosen = curve_tasks(doc, cfg)
    doc["outputs"] = {"runs": [t.run_id for t in chosen], "kinds": ["estimates"]}
    return list(read_results(_sweep(doc, out, cfg))), chosen


# --------------------------------------------------------------------------------------------- analysis


def _cell_rows(
    rows: Iterable[dict[str, Cell]], strategy: str, sigma: float, offset: float
) -> list[dict[str, Cell]]:
    return [
        r
        for r in rows
        if r["strategy"] == strategy
        and number(r, "prior_sigma_m") == sigma
        and number(r, "prior_offset_m") == offset
    ]


def grid_matrices(rows: list[dict[str, Cell]], cfg: PriorSweepConfig, strategy: str) -> dict[str, np.ndarray]:
    """(sigmas × offsets) worst-case final error and convergence time (NaN: some run did not converge)."""
    shape = (len(cfg.sigmas_m), len(cfg.offsets_m))
    err, conv = np.full(shape, np.nan), np.full(shape, np.nan)
    for i, s in enumerate(cfg.sigmas_m):
        for j, o in enumerate(cfg.offsets_m):
            cell = _cell_rows(rows, strategy, s, o)
            if not cell or any(r["status"] != "ok" for r in cell):
                continue
            err[i, j] = max(number(r, "final_error_m") for r in cell)
            if all(r["converged"] is True for r in cell):
                conv[i, j] = max(number(r, "convergence_time_s") for r in cell)
    return {"final_error_m": err, "convergence_time_s": conv}


def _heatmap(ax: Any, values: np.ndarray, rows: list[str], cols: list[str], **kw: Any) -> None:
    """plots.plot_heatmap, or, when the finite cells all hold one value (no colour range to draw), the
    same grid of numbers without colours."""
    finite = values[np.isfinite(values)]
    if finite.size == 0 or float(np.ptp(finite)) > 1e-6 * max(1.0, float(np.max(np.abs(finite)))):
        plot_heatmap(ax, values, rows, cols, **kw)
        return
    fmt = kw.get("fmt", "{:.2f}")
    for i in range(values.shape[0]):
        for j in range(values.shape[1]):
            v = values[i, j]
            ax.text(
                j, i, fmt.format(v) if np.isfinite(v) else "–", ha="center", va="center", fontsize="small"
            )
    ax.set_xlim(-0.5, len(cols) - 0.5)
    ax.set_ylim(-0.5, len(rows) - 0.5)
    ax.set_xticks(range(len(cols)), labels=cols)
    ax.set_yticks(range(len(rows)), labels=rows)
    ax.set_xlabel(kw.get("col_title", ""))
    ax.set_ylabel(kw.get("row_title", ""))
    ax.set_title(f"{kw.get('title', '')} (one value)")


def heatmaps(rows: list[dict[str, Cell]], cfg: PriorSweepConfig, figures: Path) -> list[Path]:
    """One figure per strategy: final error and convergence time over (prior sigma × prior offset)."""
    paths = []
    cols = [f"{o:g}" for o in cfg.offsets_m]
    rws = [f"{s:g}" for s in cfg.sigmas_m]
    for strategy in cfg.strategies:
        m = grid_matrices(rows, cfg, strategy)
        err = m["final_error_m"]
        # A log colour scale needs a range: cells that are all the same value are drawn linearly.
        spread = bool(np.any(err > 0)) and float(np.nanmax(err)) > 1.5 * float(np.nanmin(err[err > 0]))
        fig, (a, b) = new_figure(12.0, 4.2, ncols=2)
        heading = "/".join(f"{h:g}" for h in cfg.heading_offsets_deg)
        _heatmap(
            a,
            m["final_error_m"],
            rws,
            cols,
            row_title="prior σ [m]",
            col_title="prior offset [m]",
            colorbar_label="final position error [m] (worst case)",
            title=f"{strategy}: final error (heading offsets {heading}°)",
            fmt="{:.1f}",
            log_scale=spread,
        )
        _heatmap(
            b,
            m["convergence_time_s"],
            rws,
            cols,
            row_title="prior σ [m]",
            col_title="prior offset [m]",
            colorbar_label=f"time to stay within {cfg.threshold_m:g} m [s]",
            title=f"{strategy}: convergence time (– = never)",
            fmt="{:.0f}",
            cmap="magma",
        )
        paths.append(save_png(fig, figures / f"prior_sweep_heatmap_{strategy}.png"))
    return paths


def curves(chosen: list[RunTask], root: Path, session: str | None, out: Path, figures: Path) -> Path | None:
    """Online position error against time for the chosen runs (log scale), one panel per strategy."""
    s = read_session(root, session)
    if s.groundtruth is None or not chosen:
        return None
    by_strategy: dict[str, list[RunTask]] = {}
    for t in chosen:
        by_strategy.setdefault(str(dict(t.varied)["strategy"]), []).append(t)
    fig, axes = new_figure(6.0 * len(by_strategy), 4.0, ncols=len(by_strategy))
    for ax, (strategy, tasks) in zip(axes, sorted(by_strategy.items()), strict=True):
        series: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for t in sorted(tasks, key=lambda t: float(dict(t.varied)["prior_offset_m"])):  # type: ignore[arg-type]
            path = out / "runs" / t.run_id / "estimates.csv"
            if not path.exists():
                continue
            est = read_estimates(path)
            valid = est.valid & (est.utime >= s.groundtruth.utime[0]) & (est.utime <= s.groundtruth.utime[-1])
            truth = interpolate_poses(s.groundtruth, est.utime[valid])
            e = np.hypot(*(est.pose[valid, :2] - truth[:, :2]).T)
            ts = (est.utime[valid] - est.utime[0]) / 1e6
            v = dict(t.varied)
            series[
                f"{v['prior_offset_m']:g} m, {v['prior_heading_offset_deg']:g}°, σ {v['prior_sigma_m']:g} m"
            ] = (
                ts,
                np.maximum(e, 1e-2),
            )
        if not series:
            continue
        first, *rest = series.items()
        plot_error_over_time(
            ax,
            first[1][0],
            first[1][1],
            signed=False,
            label=first[0],
            ylabel="online position error [m]",
            title=f"{strategy}: online error after a wrong prior",
            color="#222222",
            others=dict(rest),
        )
        ax.set_yscale("log")
    return save_png(fig, figures / "prior_sweep_curves.png")


def study(rows: list[dict[str, Cell]], cfg: PriorSweepConfig) -> dict[str, Any]:
    """Per strategy: which priors converge to the perfect prior's error; the default strategy's claim."""
    out: dict[str, Any] = {}
    for strategy in cfg.strategies:
        same, total, worst_ok = 0, 0, {}
        for s in cfg.sigmas_m:
            ref = [
                r for r in _cell_rows(rows, strategy, s, 0.0) if number(r, "prior_heading_offset_deg") == 0.0
            ]
            if not ref or ref[0]["status"] != "ok":
                continue
            ref_final, ref_sm = number(ref[0], "final_error_m"), number(ref[0], "smoothed_ate_rmse_m")
            largest, prefix_ok = None, True
            for o in sorted(cfg.offsets_m):
                cell = _cell_rows(rows, strategy, s, o)
                ok = [
                    r["status"] == "ok"
                    and r["converged"] is True
                    and abs(number(r, "final_error_m") - ref_final) <= cfg.same_error_m
                    and abs(number(r, "smoothed_ate_rmse_m") - ref_sm) <= cfg.same_error_m
                    for r in cell
                ]
                same += sum(ok)
                total += len(ok)
                prefix_ok = prefix_ok and bool(ok) and all(ok)
                if prefix_ok:
                    largest = o
            worst_ok[f"{s:g}"] = largest
        out[strategy] = {"same_error": same, "runs": total, "largest_offset_all_headings": worst_ok}
    out["claims"] = {strategy: _claim(rows, cfg, strategy) for strategy in cfg.strategies}
    return out


def _claim(rows: list[dict[str, Cell]], cfg: PriorSweepConfig, strategy: str) -> dict[str, Any]:
    """From every prior of the tightest sigma: converged within ``threshold_m``, staying, within
    ``deadline_s``; the priors that fail, with their convergence time."""
    tight = min(cfg.sigmas_m)
    claim = [r for r in rows if r["strategy"] == strategy and number(r, "prior_sigma_m") == tight]
    met = [
        r["status"] == "ok" and r["converged"] is True and number(r, "convergence_time_s") <= cfg.deadline_s
        for r in claim
    ]
    times = [number(r, "convergence_time_s") for r in claim if r["converged"] is True]
    return {
        "sigma_m": tight,
        "runs": len(claim),
        "met": sum(met),
        "worst_time_s": max(times) if len(times) == len(claim) and times else math.nan,
        "failing": [
            (
                number(r, "prior_offset_m"),
                number(r, "prior_heading_offset_deg"),
                number(r, "convergence_time_s"),
            )
            for r, m in zip(claim, met, strict=True)
            if not m
        ],
    }


# --------------------------------------------------------------------------------------------- markdown


def _num(v: float, fmt: str = "{:.2f}") -> str:
    return "–" if not math.isfinite(v) else fmt.format(v)


def table2_markdown(rows: list[dict[str, Cell]], cfg: PriorSweepConfig) -> list[str]:
    names = {(round(dx, 6), round(dy, 6), round(dt, 6)): n for n, dx, dy, dt in TABLE2_PRIORS}
    lines = [
        "| prior | strategy | online mean ± std [m] | smoothed mean ± std [m] | final error [m] | "
        f"converged (< {cfg.threshold_m:g} m, staying) after [s] |",
        "|---|---|---|---|---|---|",
    ]
    order = {n: i for i, (n, *_) in enumerate(TABLE2_PRIORS)}

    def key(r: dict[str, Cell]) -> tuple[int, int]:
        off = tuple(round(float(x), 6) for x in str(r["prior.offset"]).split(";"))
        return order[names[off]], cfg.strategies.index(str(r["strategy"]))  # type: ignore[index]

    for r in sorted(rows, key=key):
        off = tuple(round(float(x), 6) for x in str(r["prior.offset"]).split(";"))
        name = names[off]  # type: ignore[index]
        if r["status"] != "ok":
            lines.append(f"| {name} | {r['strategy']} | failed: {r['failure']} | | | |")
            continue
        conv = number(r, "convergence_time_s") if r["converged"] is True else None
        lines.append(
            f"| {name} | {r['strategy']} | "
            f"{_num(number(r, 'online_ate_mean_m'))} ± {_num(number(r, 'online_ate_std_m'))} | "
            f"{_num(number(r, 'smoothed_ate_mean_m'))} ± {_num(number(r, 'smoothed_ate_std_m'))} | "
            f"{_num(number(r, 'final_error_m'))} | "
            f"{_num(conv, '{:.1f}') if conv is not None else 'never'} |"
        )
    return lines


def markdown(
    cfg: PriorSweepConfig,
    what: str,
    t2: list[dict[str, Cell]],
    grid: list[dict[str, Cell]],
    st: dict[str, Any],
    figures: Sequence[Path],
    figure_prefix: str,
    machine: Mapping[str, Any],
) -> str:
    date = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    n_failed = sum(r["status"] != "ok" for r in grid)
    lines = [
        "## Prior sensitivity (PoseNet++ Table II and the grid beyond it)",
        "",
        f"Command: `.venv/bin/python pipelines/prior_sweep.py --out {cfg.out}` — {date}, "
        f"machine: {machine_line(machine)}. Data: {what}. Prior = ground truth at the first frame plus the "
        "offset (world axes). Errors are online (causal) and smoothed position errors without alignment; "
        f"convergence = the online error falls below {cfg.threshold_m:g} m and stays there, "
        "timed from the first "
        "measurement.",
        "",
        "### Table II form: bad / medium / good prior",
        "",
        "good = truth; medium = 100 m off (bearing 45°) and 90° wrong; bad = 1 km off and 180° wrong; the "
        "replay's default prior sigmas for a truth prior (1 m, 1 m, 0.1 rad) — a tight, wrong prior.",
        "",
        *table2_markdown(t2, cfg),
        "",
        "PoseNet++ reported 20.41 / 20.42 / 20.43 m mean error for bad / medium / good priors on NCLT "
        "(Table II): "
        "no sensitivity to the prior.",
        "",
        f"### Grid: {len(cfg.offsets_m)} offsets × {len(cfg.sigmas_m)} sigmas × "
        f"{len(cfg.heading_offsets_deg)} "
        f"heading offsets × {len(cfg.strategies)} strategies = {len(grid)} replays ({n_failed} failed)",
        "",
        f"Offsets {', '.join(f'{o:g}' for o in cfg.offsets_m)} m at bearing {cfg.bearing_deg:g}°; position σ "
        f"{', '.join(f'{s:g}' for s in cfg.sigmas_m)} m with heading σ {cfg.sigma_heading_deg:g}°; "
        "heading offsets "
        f"{', '.join(f'{h:g}' for h in cfg.heading_offsets_deg)}°. "
        "Each heatmap cell is the worst case over the "
        "heading offsets.",
        "",
        "| strategy | runs reaching the perfect prior's error (±"
        f"{cfg.same_error_m:g} m final and smoothed) | "
        "largest offset [m] from which every heading offset does, by σ |",
        "|---|---|---|",
    ]
    for strategy in cfg.strategies:
        s = st[strategy]
        largest = ", ".join(
            f"σ {k} m: {_num(v, '{:g}') if v is not None else 'none'}"
            for k, v in s["largest_offset_all_headings"].items()
        )
        lines.append(f"| {strategy} | {s['same_error']} / {s['runs']} | {largest} |")
    lines += [
        "",
        f"From every prior with the tight σ = {min(cfg.sigmas_m):g} m (all offsets up to "
        f"{max(cfg.offsets_m):g} m, heading offsets up to {max(cfg.heading_offsets_deg):g}°): within "
        f"{cfg.threshold_m:g} m of the truth, staying, within {cfg.deadline_s:g} s of the first measurement?",
        "",
        "| strategy | priors that do | worst convergence time [s] | priors that do not (offset m, heading °, "
        "time s) |",
        "|---|---|---|---|",
    ]
    for strategy in cfg.strategies:
        c = st["claims"][strategy]
        failing = "; ".join(f"({o:g}, {h:g}, {_num(t, '{:.1f}')})" for o, h, t in c["failing"]) or "none"
        name = f"{strategy} (default)" if strategy == DEFAULT_STRATEGY else strategy
        lines.append(
            f"| {name} | {c['met']} / {c['runs']} | {_num(c['worst_time_s'], '{:.1f}')} | {failing} |"
        )
    d = st["claims"].get(DEFAULT_STRATEGY)
    if d is not None:
        verdict = "met" if d["runs"] and d["met"] == d["runs"] else "not met"
        lines += ["", f"The target for the default strategy (`{DEFAULT_STRATEGY}`) is **{verdict}**."]
    lines.append("")
    for p in figures:
        lines.append(f"![{p.stem}]({figure_prefix}{p.name})")
    return "\n".join(lines) + "\n"


def run(cfg: PriorSweepConfig) -> Path:
    """All the steps; returns the output folder (the markdown section in ``prior_sweep.md``, the
    resolved config in ``config.toml``, the machine in ``machine.json``)."""
    out = Path(cfg.out)
    machine = write_run_record(out, to_dict(cfg))
    figures = out / "figures"
    root, session, what = prepare_root(cfg, out)
    t2 = run_table2(root, session, cfg, out / "table2")
    grid, chosen = run_grid(root, session, cfg, out / "grid")
    paths = heatmaps(grid, cfg, figures)
    curve = curves(chosen, root, session, out / "grid", figures)
    if curve is not None:
        paths.append(curve)
    st = study(grid, cfg)
    md = out / "prior_sweep.md"
    write_text_atomic(md, markdown(cfg, what, t2, grid, st, paths, "figures/prior_sweep/", machine))
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=None, help="output folder (default out/prior_sweep)")
    parser.add_argument("--config", action="append", default=[], help="a TOML file of settings")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a setting")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    overrides = list(args.set) + ([f'out="{args.out}"'] if args.out else [])
    cfg = resolve(PriorSweepConfig, files=args.config, overrides=overrides)
    print(run(cfg) / "prior_sweep.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())

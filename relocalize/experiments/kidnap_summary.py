"""The kidnap study's summary: per strategy, recovery with its intervals, false declarations per km, ATE.

:func:`summarize` turns the rows of a study's events.csv and runs.csv
(:mod:`relocalize.experiments.kidnap`) into ``summary.json``; :func:`markdown_table` prints it. Both work
on rows as :func:`relocalize.experiments.results.read_table` returns them (typed cells, None for empty)
or as the study makes them in memory.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np
from scipy.stats import beta, chi2

from relocalize.synth.kidnap import TELEPORT_FEATURELESS
from relocalize.synth.world import REGION_NAMES

#: Session sets: teleports (default simulator), kidnap-free (default simulator: gross outliers and
#: look-alike confusions on), kidnap-free with look-alike confusions off (gross outliers only).
SETS: tuple[str, ...] = ("kidnap", "kidnap-long", "free", "free-no-look-alike")
#: The teleport sets: short pieces (many teleports; an event not recovered before the next teleport
#: counts as failed, stricter than the give-up time) and long pieces (the full 120 s give-up).
KIDNAP_SETS: tuple[str, ...] = ("kidnap", "kidnap-long")


class StudyCriteria(Protocol):
    """What a summary needs of the study's config
    (:class:`relocalize.experiments.kidnap.KidnapStudyConfig` has it)."""

    @property
    def strategies(self) -> Sequence[str]: ...
    @property
    def position_tolerance_m(self) -> float: ...
    @property
    def heading_tolerance_deg(self) -> float: ...
    @property
    def hold_s(self) -> float: ...
    @property
    def give_up_s(self) -> float: ...


def _quantiles(values: list[float]) -> dict[str, float | None]:
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=np.float64)
    if v.size == 0:
        return {"median": None, "p95": None}
    return {"median": float(np.median(v)), "p95": float(np.percentile(v, 95))}


def success_interval(k: int, n: int, confidence: float = 0.95) -> tuple[float | None, float | None]:
    """Two-sided Clopper–Pearson interval of a success rate k / n."""
    if n == 0:
        return None, None
    a = 1.0 - confidence
    lo = 0.0 if k == 0 else float(beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1 - a / 2, k + 1, n - k))
    return lo, hi


def rate_upper_bound(count: int, exposure: float, confidence: float = 0.95) -> float | None:
    """One-sided upper bound of a Poisson rate (count per unit of exposure)."""
    if exposure <= 0:
        return None
    return float(chi2.ppf(confidence, 2 * (count + 1)) / 2.0 / exposure)


def _recovery_block(rows: list[dict[str, Any]]) -> dict[str, Any]:
    n = len(rows)
    k = sum(1 for r in rows if r["recovered"])
    lo, hi = success_interval(k, n)
    ok = [r for r in rows if r["recovered"]]
    return {
        "n": n,
        "recovered": k,
        "success_rate": k / n if n else None,
        "success_95": [lo, hi],
        "time_to_recover_s": _quantiles([r["time_to_recover_s"] for r in ok]),
        "distance_to_recover_m": _quantiles([r["distance_to_recover_m"] for r in ok]),
        "frames_to_recover": _quantiles([float(r["frames_to_recover"]) for r in ok]),
        "outcomes": {
            o: sum(1 for r in rows if r["outcome"] == o) for o in ("recovered", "gave up", "interrupted")
        },
    }


def _ate(rows: list[dict[str, Any]]) -> dict[str, float | None]:
    n = sum(int(r["ate_outside_n"]) for r in rows)
    if n == 0:
        return {"mean_m": None, "rmse_m": None, "frames": 0, "ordinary_mean_m": None}
    s = sum(float(r["ate_outside_sum_m"]) for r in rows)
    sq = sum(float(r["ate_outside_sum_sq_m2"]) for r in rows)
    n_o = sum(int(r["ate_ordinary_n"]) for r in rows)
    s_o = sum(float(r["ate_ordinary_sum_m"]) for r in rows)
    ordinary = s_o / n_o if n_o else None
    return {"mean_m": s / n, "rmse_m": math.sqrt(sq / n), "frames": n, "ordinary_mean_m": ordinary}


def _false_block(rows: list[dict[str, Any]]) -> dict[str, Any]:
    km = sum(float(r["km"]) for r in rows)
    count = sum(int(r["false_declarations"]) for r in rows)
    return {
        "km": km,
        "false_declarations": count,
        "per_km": count / km if km else None,
        "per_km_upper_95": rate_upper_bound(count, km),
        "by_region": {
            "ordinary": sum(int(r["false_ordinary"]) for r in rows),
            "featureless": sum(int(r["false_featureless"]) for r in rows),
            "look_alike": sum(int(r["false_look_alike"]) for r in rows),
        },
    }


def summarize(
    events: Sequence[dict[str, Any]], runs: Sequence[dict[str, Any]], c: StudyCriteria
) -> dict[str, Any]:
    """Per strategy: recovery (ordinary and featureless teleports), false declarations per km on the
    kidnap-free sets, ATE outside the recovery windows (kidnap set) and on the kidnap-free sets."""
    out: dict[str, Any] = {"criteria": {
        "position_tolerance_m": c.position_tolerance_m, "heading_tolerance_deg": c.heading_tolerance_deg,
        "hold_s": c.hold_s, "give_up_s": c.give_up_s,
    }, "strategies": {}}  # fmt: skip
    for s in c.strategies:
        block: dict[str, Any] = {}
        for kset in KIDNAP_SETS:
            ev = [r for r in events if r["strategy"] == s and r["set"] == kset]
            rows = [r for r in runs if r["strategy"] == s and r["set"] == kset]
            if not rows:
                continue
            block[kset] = {
                "sessions": len(rows),
                "teleport": _recovery_block([r for r in ev if r["kind"] != TELEPORT_FEATURELESS]),
                "teleport_featureless": _recovery_block([r for r in ev if r["kind"] == TELEPORT_FEATURELESS]),
                # The ordinary teleports by the region they landed in (a look-alike place is ambiguous
                # to the regressor for as long as the robot stays in it).
                "teleport_by_landing_region": {
                    name: _recovery_block(
                        [r for r in ev if r["kind"] != TELEPORT_FEATURELESS and r["landing_region"] == name]
                    )
                    for name in REGION_NAMES
                },
                "ate_outside_recovery": _ate(rows),
                "false_declarations": sum(int(r["false_declarations"]) for r in rows),
            }
        for set_name in ("free", "free-no-look-alike"):
            rows = [r for r in runs if r["strategy"] == s and r["set"] == set_name]
            if rows:
                block[set_name] = {"sessions": len(rows), **_false_block(rows), "ate": _ate(rows)}
        frames = sum(int(r["frames"]) for r in runs if r["strategy"] == s)
        secs = sum(float(r.get("online_s") or 0.0) for r in runs if r["strategy"] == s)
        block["frames_per_s"] = frames / secs if secs > 0 else None
        out["strategies"][s] = block
    return out


def _pct(v: float | None) -> float | None:
    return None if v is None else 100.0 * v


def _fmt(v: Any, pattern: str = "{:.1f}") -> str:
    return "–" if v is None else pattern.format(v)


def markdown_table(summary: dict[str, Any]) -> str:
    """The per-strategy tables of a summary, as Markdown: teleports (per teleport set), kidnap-free."""
    head = (
        "| strategy | teleport set | teleports recovered | 95 % interval | "
        "time to recover median / p95 [s] | frames median / p95 | distance median / p95 [m] | "
        "featureless recovered | ATE outside recovery [m]: all / ordinary areas |\n"
        "|---|---|---|---|---|---|---|---|---|\n"
    )
    lines = []
    for name, b in summary["strategies"].items():
        for kset in KIDNAP_SETS:
            if kset not in b:
                continue
            t, f = b[kset]["teleport"], b[kset]["teleport_featureless"]
            frames, times, dist = t["frames_to_recover"], t["time_to_recover_s"], t["distance_to_recover_m"]
            lo, hi = t["success_95"]
            lines.append(
                f"| {name} | {kset} | {t['recovered']}/{t['n']} ({_fmt(_pct(t['success_rate']))} %) | "
                f"{_fmt(_pct(lo))}–{_fmt(_pct(hi))} % | {_fmt(times['median'])} / {_fmt(times['p95'])} | "
                f"{_fmt(frames['median'], '{:.0f}')} / {_fmt(frames['p95'], '{:.0f}')} | "
                f"{_fmt(dist['median'])} / {_fmt(dist['p95'])} | {f['recovered']}/{f['n']} | "
                f"{_fmt(b[kset]['ate_outside_recovery']['mean_m'], '{:.2f}')} / "
                f"{_fmt(b[kset]['ate_outside_recovery']['ordinary_mean_m'], '{:.2f}')} |"
            )
    free_head = (
        "\n| strategy | kidnap-free set | km | false declarations | per km (95 % upper bound) | "
        "in look-alike / featureless / ordinary areas | ATE mean [m]: all / ordinary areas |\n"
        "|---|---|---|---|---|---|---|\n"
    )
    free_lines = []
    for name, b in summary["strategies"].items():
        for fset in ("free-no-look-alike", "free"):
            if fset not in b:
                continue
            x = b[fset]
            r = x["by_region"]
            free_lines.append(
                f"| {name} | {fset} | {x['km']:.1f} | {x['false_declarations']} | "
                f"{_fmt(x['per_km'], '{:.3f}')} (≤ {_fmt(x['per_km_upper_95'], '{:.3f}')}) | "
                f"{r['look_alike']} / {r['featureless']} / {r['ordinary']} | "
                f"{_fmt(x['ate']['mean_m'], '{:.2f}')} / {_fmt(x['ate']['ordinary_mean_m'], '{:.2f}')} |"
            )
    return head + "\n".join(lines) + "\n" + free_head + "\n".join(free_lines) + "\n"

"""Figures: produced, labelled, and geometrically right (ellipses from known covariances)."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
from matplotlib.collections import PatchCollection

from relocalize import plots


def _png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = struct.unpack(">II", data[16:24])
    return int(width), int(height)


def _circle_route(n: int = 200) -> np.ndarray:
    a = np.linspace(0.0, 2.0 * np.pi, n)
    return np.column_stack([20.0 * np.cos(a), 10.0 * np.sin(a), a + np.pi / 2])


def test_ellipse_semi_axes_and_orientation_from_a_known_covariance() -> None:
    # Semi-axes 3 and 1 (σ), major axis at 30° from the horizontal.
    phi = np.radians(30.0)
    r = np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
    cov = r @ np.diag([9.0, 1.0]) @ r.T
    width, height, angle = plots.ellipse_parameters(cov, n_sigma=2.0)
    assert width == pytest.approx(2 * 2.0 * 3.0)
    assert height == pytest.approx(2 * 2.0 * 1.0)
    assert angle == pytest.approx(30.0)
    e = plots.covariance_ellipse([5.0, -1.0], cov, n_sigma=3.0)
    assert e.center == pytest.approx((5.0, -1.0))
    assert e.width == pytest.approx(18.0) and e.height == pytest.approx(6.0)
    # A point on the drawn ellipse boundary has Mahalanobis distance n_sigma.
    a = np.linspace(0.0, 2.0 * np.pi, 37)
    unit_circle = np.column_stack([np.cos(a), np.sin(a)])
    boundary = e.get_patch_transform().transform(unit_circle) - np.array([5.0, -1.0])
    d2 = np.einsum("ni,ij,nj->n", boundary, np.linalg.inv(cov), boundary)
    assert np.allclose(np.sqrt(d2), 3.0, atol=1e-6)


def test_ellipse_of_a_ned_covariance_is_mirrored_into_the_plan_view() -> None:
    # NED: variance 4 along north (x) and 1 along east (y); north is drawn vertically.
    cov_world = np.diag([4.0, 1.0, 0.1])
    plan = plots.covariance_to_plan(cov_world, "NED")
    width, height, angle = plots.ellipse_parameters(plan, n_sigma=1.0)
    assert (width, height) == pytest.approx((4.0, 2.0))
    assert abs(angle) == pytest.approx(90.0)
    # A north-east correlation shows as an ellipse leaning towards +east/+north in the plan view too.
    lean = plots.covariance_to_plan(np.array([[2.0, 1.5], [1.5, 2.0]]), "NED")
    assert plots.ellipse_parameters(lean, 1.0)[2] == pytest.approx(45.0)
    # A north-heavy ellipse that leans north-east: its major axis is steeper than 45° in the plan view.
    steep = plots.covariance_to_plan(np.array([[4.0, 1.0], [1.0, 1.0]]), "NED")
    assert 45.0 < plots.ellipse_parameters(steep, 1.0)[2] < 90.0
    assert np.allclose(plots.to_plan([[1.0, 2.0]], "NED"), [[2.0, 1.0]])
    assert np.allclose(plots.to_plan([[1.0, 2.0]], "ENU"), [[1.0, 2.0]])


def test_trajectory_plot_labels_axes_and_draws_ellipses(tmp_path: Path) -> None:
    route = _circle_route()
    cov = np.tile(np.diag([0.5, 0.2, 0.01]), (len(route), 1, 1))
    _fig, (ax,) = plots.new_figure()
    plots.plot_trajectories(
        ax,
        {"groundtruth": route, "online": route + 0.3, "smoothed": route + 0.1},
        world_frame="NED",
        covariance=cov,
        ellipse_every=10,
    )
    assert ax.get_xlabel().startswith("east") and ax.get_ylabel().startswith("north")
    assert "NED" in ax.get_title()
    assert ax.get_aspect() == 1.0
    collections = [c for c in ax.collections if isinstance(c, PatchCollection)]
    assert len(collections) == 1 and len(collections[0].get_paths()) == 20
    labels = ax.get_legend_handles_labels()[1]
    assert {"ground truth", "fused, online", "fused, smoothed"} <= set(labels)
    # Ground truth drawn with east horizontal: its first point is (y, x).
    gt_line = next(line for line in ax.get_lines() if line.get_label() == "ground truth")
    assert gt_line.get_xdata()[0] == pytest.approx(route[0, 1])
    assert gt_line.get_ydata()[0] == pytest.approx(route[0, 0])
    legend = ax.get_legend()
    assert legend is not None and any("3σ" in t.get_text() for t in legend.get_texts())
    path = plots.save_png(_fig, tmp_path / "traj.png", dpi=50)
    assert _png_size(path) == (400, 300)
    assert not list(tmp_path.glob(".*.tmp"))


def test_measurement_scatter_counts_each_status_in_the_legend() -> None:
    route = _circle_route(10)
    status = ["used"] * 6 + ["down-weighted"] * 2 + ["rejected", "kidnap"]
    _fig, (ax,) = plots.new_figure()
    plots.plot_measurements(ax, route[:, :2], status, world_frame="ENU", groundtruth=route)
    labels = ax.get_legend_handles_labels()[1]
    assert {"used (6)", "down-weighted (2)", "rejected (1)", "kidnap (1)"} <= set(labels)
    assert ax.get_xlabel().startswith("x (east)")
    with pytest.raises(ValueError, match="status values"):
        plots.plot_measurements(ax, route[:, :2], status[:3])


def test_error_over_time_marks_the_points_outside_the_band() -> None:
    t = np.arange(100, dtype=float)
    err = np.zeros(100)
    err[[10, 50]] = [5.0, -5.0]
    sigma = np.ones(100)
    _fig, (ax,) = plots.new_figure()
    plots.plot_error_over_time(ax, t, err, sigma, n_sigma=3.0, ylabel="north error [m]")
    outside = next(line for line in ax.get_lines() if str(line.get_label()).startswith("outside"))
    assert list(outside.get_xdata()) == [10.0, 50.0]
    assert "2.0 %" in str(outside.get_label())
    assert ax.get_ylabel() == "north error [m]" and ax.get_xlabel() == "time [s]"


def test_error_cdf_reaches_one_and_marks_the_median() -> None:
    _fig, (ax,) = plots.new_figure()
    log = plots.plot_error_cdf(ax, {"online": [1.0, 2.0, 3.0, 4.0], "measurements": [10.0, 20.0, np.nan]})
    labels = ax.get_legend_handles_labels()[1]
    assert "fused, online (median 2.5)" in labels
    assert "measurements only (median 15)" in labels
    step = ax.get_lines()[0]
    assert step.get_ydata()[-1] == pytest.approx(1.0)
    assert not log and ax.get_xscale() == "linear"
    # Gross outliers next to a precise estimate: the error axis turns logarithmic.
    _fig, (ax,) = plots.new_figure()
    assert plots.plot_error_cdf(ax, {"online": [0.1, 0.2, 0.3], "measurements": [1.0, 5.0, 200.0]})
    assert ax.get_xscale() == "log" and "log scale" in ax.get_xlabel()


def test_chi2_bounds_match_known_values_and_shrink_with_the_window() -> None:
    lo, hi = plots.chi2_bounds(3, confidence=0.95)
    assert lo == pytest.approx(0.2158, abs=1e-3) and hi == pytest.approx(9.348, abs=1e-3)
    lo50, hi50 = plots.chi2_bounds(3, confidence=0.95, samples=50)
    assert lo < lo50 < 3.0 < hi50 < hi


def test_consistency_plot_reports_the_fraction_inside() -> None:
    rng = np.random.default_rng(0)
    values = rng.chisquare(3, size=2000)
    _fig, (ax,) = plots.new_figure()
    plots.plot_consistency(ax, np.arange(2000.0), values, 3, label="NEES")
    label = next(str(line.get_label()) for line in ax.get_lines() if "per frame" in str(line.get_label()))
    share = float(label.split("(")[1].split(" %")[0])
    assert 93.0 <= share <= 97.0
    assert ax.get_yscale() == "log"


def test_kidnap_recovery_times() -> None:
    t = np.arange(0.0, 100.0, 0.5)
    err = np.full_like(t, 0.5)
    err[(t >= 20) & (t < 27)] = 40.0  # recovers 7 s after the teleport at 20 s
    err[t >= 60] = 50.0  # never recovers
    _fig, (ax,) = plots.new_figure()
    rec = plots.plot_kidnap_recovery(ax, t, err, [20.0, 60.0], threshold_m=2.0)
    assert rec[0] == pytest.approx(7.0) and rec[1] is None
    assert ax.get_xlabel() == "time [s]"


def test_heatmap_annotates_every_cell() -> None:
    values = np.array([[1.0, 2.0, np.nan], [4.0, 5.0, 6.0]])
    _fig, (ax,) = plots.new_figure()
    plots.plot_heatmap(ax, values, ["0.5", "2"], ["0", "5", "20"], fmt="{:.1f}")
    texts = sorted(t.get_text() for t in ax.texts)
    assert texts == sorted(["1.0", "2.0", "–", "4.0", "5.0", "6.0"])
    assert [t.get_text() for t in ax.get_xticklabels()] == ["0", "5", "20"]
    assert len(_fig.axes) == 2  # the colorbar
    with pytest.raises(ValueError, match="labels"):
        plots.plot_heatmap(ax, values, ["a"], ["0", "5", "20"])


def test_plots_leave_global_matplotlib_state_alone() -> None:
    import matplotlib

    before = dict(matplotlib.rcParams)
    _fig, (ax,) = plots.new_figure()
    plots.plot_trajectories(ax, {"groundtruth": _circle_route()})
    assert dict(matplotlib.rcParams) == before


def test_the_report_and_plots_never_load_pyplot() -> None:
    import subprocess
    import sys

    code = "import sys, relocalize.report; assert 'matplotlib.pyplot' not in sys.modules, 'pyplot loaded'"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_heatmap_log_scale_colours_by_decade() -> None:
    _fig, (ax,) = plots.new_figure()
    plots.plot_heatmap(ax, [[1.0, 10.0, 100.0]], ["a"], ["x", "y", "z"], log_scale=True)
    image = ax.get_images()[0]
    assert float(image.norm(10.0)) == pytest.approx(0.5)


def test_auto_ellipse_scale_magnifies_tiny_ellipses_and_says_so() -> None:
    tiny = np.tile(np.diag([0.01**2, 0.01**2, 1e-6]), (50, 1, 1))  # 3σ ellipse 6 cm across
    assert plots.auto_ellipse_scale(300.0, tiny, 3.0) == 100.0  # 6 m ≥ 1.5 % of 300 m
    assert plots.auto_ellipse_scale(300.0, tiny * 1e4, 3.0) == 1.0
    route = _circle_route()
    _fig, (ax,) = plots.new_figure()
    scale = plots.plot_trajectories(
        ax, {"groundtruth": route, "online": route}, covariance=tiny.repeat(4, axis=0), ellipse_scale=None
    )
    assert scale == 10.0  # the route spans 40 m: 0.06 m × 10 ≥ 1.5 % of it
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any("drawn ×10" in t for t in labels)
    ellipses = next(c for c in ax.collections if isinstance(c, PatchCollection))
    width = np.ptp(ellipses.get_paths()[0].vertices[:, 0])
    assert width == pytest.approx(2 * 3 * 0.01 * 10, rel=0.02)


def test_teleports_are_arrows_and_nan_rows_break_the_line() -> None:
    route = _circle_route()
    broken = np.insert(route, 100, np.nan, axis=0)
    _fig, (ax,) = plots.new_figure()
    plots.plot_trajectories(
        ax, {"groundtruth": broken}, teleports=(route[[99]], route[[100]]), world_frame="NED"
    )
    arrows = [t for t in ax.texts if getattr(t, "arrow_patch", None) is not None]
    assert len(arrows) == 1
    assert arrows[0].xy == pytest.approx((route[100, 1], route[100, 0]))  # east horizontal
    assert "teleport (odometry unaware)" in [t.get_text() for t in ax.get_legend().get_texts()]
    gt_line = ax.get_lines()[0]
    assert np.isnan(np.asarray(gt_line.get_xdata(), dtype=float)[100])


def test_error_axes_follow_the_errors_and_survive_a_switch_to_log() -> None:
    t = np.linspace(0.0, 100.0, 200)
    early_band = 0.1 + 50.0 * np.exp(-t)  # an uninformed start must not set the scale
    _fig, (ax,) = plots.new_figure()
    plots.plot_error_over_time(
        ax, t, np.abs(np.sin(t / 10)), early_band, signed=False, others={"smoothed": (t, np.full(200, 3.0))}
    )
    low, high = ax.get_ylim()
    assert low == 0.0 and 3.0 < high < 5.0  # the compared series is inside, the early band is cut
    ax.set_yscale("log")
    low, high = ax.get_ylim()
    assert 0.0 < low < 0.1 and high > 3.0

"""The robust kernels' names and default thresholds, apart from the gtsam factors that apply them, so that
the configuration (and the command line's help) reads them without importing gtsam."""

from __future__ import annotations

#: Default tuning constant of each kernel, on the whitened error norm (Mahalanobis distance). These are
#: the usual 95 %-efficiency constants for a Gaussian; DCS's Φ = 1 is its authors' default.
DEFAULT_KERNEL_THRESHOLDS: dict[str, float] = {
    "huber": 1.345,
    "cauchy": 2.3849,
    "geman-mcclure": 2.9846,
    "dcs": 1.0,
    # Barron's scale c (relocalize.backend.barron); at c = 1 the adaptive fit's density is Barron's own.
    "barron": 1.0,
    "adaptive-barron": 1.0,
}
KERNELS: tuple[str, ...] = ("none", "huber", "cauchy", "geman-mcclure", "dcs", "barron", "adaptive-barron")
